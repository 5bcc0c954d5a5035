"""The settings and the run behind :func:`driveline_id.api.diagnose`.

The data are prepared as for the start model's params file (its split, grid,
filter, column map, recording decoder and cog correction), as ``drvid diagnose``
prepares them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ..errors import UsageError
from ..params import ParamsFile
from .model import Model


def _options(options: Mapping[str, Any], **given: Any):
    from ..diagnose import DiagnoseOptions
    from ..models import EFFECTS

    fields = {f.name for f in dataclasses.fields(DiagnoseOptions)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise UsageError(f"diagnose has no option {unknown[0]!r}; the options are "
                         f"{', '.join(sorted(fields))}")
    effects = given.pop("effects")
    # no effects named: the plant's rule (diagnose.candidates), as drvid diagnose
    cands = tuple(effects) if effects else None
    bad = [e for e in cands or () if e not in EFFECTS]
    if bad:
        raise UsageError(f"unknown effect {bad[0]!r}; known: {', '.join(EFFECTS)}")
    return DiagnoseOptions(candidates=cands, **given, **options)


def run_diagnosis(start: str, pf: ParamsFile | None, logs: Sequence[str], *,
                  gear: int | None, vehicle: str | None, split: float | None,
                  max_steps: int, effects: Sequence[str] | None, time_limit: float,
                  progress: Callable[[str], None] | None, options: Mapping[str, Any]):
    """Prepare the logs, run the search, build the documents (see
    :func:`driveline_id.api.diagnose`)."""
    from ..diagnose.run import diagnose_logs, final_params
    from ..diagnose.setup import data_settings, prepare_parts
    from .checks import Diagnosis

    opts = dict(options)
    disc = str(opts.pop("discretisation", "rk4"))
    settings, veh = data_settings(start, pf, gear=gear, vehicle=vehicle, split=split,
                                  split_time=opts.pop("split_time", None),
                                  discretisation=disc,
                                  cog_correction=opts.pop("cog_correction", None))
    prepared = prepare_parts(logs, settings, veh, "use a split below 1 or split_time")
    dopts = _options(opts, effects=effects, max_steps=max_steps, discretisation=disc,
                     time_budget_s=time_limit, filter_hz=settings.filter_hz, progress=progress)
    run, doc = diagnose_logs(start, pf, prepared, settings, veh, dopts)
    pdoc = final_params(run, prepared, veh, settings)
    final = Model(pdoc, vehicle=veh, header=f"drvid diagnose: final model {run.final_model}")
    return Diagnosis(run, doc, final)
