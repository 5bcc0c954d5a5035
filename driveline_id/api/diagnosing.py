"""The settings and the run behind :func:`driveline_id.api.diagnose`.

The data are prepared as for the start model's params file (its split, grid,
filter, column map, recording decoder and cog correction), as ``drvid diagnose``
prepares them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ..errors import InputError, UsageError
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
    from ..diagnose import diagnose as search
    from ..diagnose import diagnosis_document
    from ..diagnose.setup import data_settings
    from ..pipeline import dataset, params_document, prepare_logs
    from .checks import Diagnosis

    opts = dict(options)
    disc = str(opts.pop("discretisation", "rk4"))
    settings, veh = data_settings(start, pf, gear=gear, vehicle=vehicle, split=split,
                                  split_time=opts.pop("split_time", None),
                                  discretisation=disc,
                                  cog_correction=opts.pop("cog_correction", None))
    prepared = prepare_logs(list(logs), settings, veh)
    if any(lg.validation is None for lg in prepared):
        raise InputError("diagnose needs a validation part: use a split below 1 or split_time")
    dopts = _options(opts, effects=effects, max_steps=max_steps, discretisation=disc,
                     time_budget_s=time_limit, filter_hz=settings.filter_hz, progress=progress)
    init = {k: v for k, v in pf.values.items() if k != "l"} if pf else {}
    fixed = {k: pf.values[k] for k, f in pf.fixed.items() if f and k in pf.values} if pf else {}
    est = [dataset(lg.estimation) for lg in prepared]
    val = [dataset(lg.validation) for lg in prepared]
    run = search(est, val, start, veh, init=init, options=dopts,
                 ratios=[pf.ratios] * len(est) if pf else None, fix=fixed)
    sources = {"params_file": pf.path if pf else None, "files": [lg.path for lg in prepared],
               "sha256": [lg.sha256 for lg in prepared], "split": settings.split,
               "split_time": settings.split_time, "resample_hz": settings.rate_hz,
               "filter_hz": settings.filter_hz}
    doc = diagnosis_document(run, sources)
    settings.model = run.final.model_name
    pdoc = params_document(run.final.fit, prepared, run.final.evaluations, veh, settings)
    final = Model(pdoc, vehicle=veh, header=f"drvid diagnose: final model {run.final_model}")
    return Diagnosis(run, doc, final)
