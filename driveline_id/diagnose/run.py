"""A diagnosis of prepared logs and its documents, for ``drvid diagnose`` and
:func:`driveline_id.api.diagnose` alike.

The search runs on the estimation and validation parts of every log from the
start model, warm-started from the params file's values and holding those it
marks fixed, with its gear ratios (:func:`.setup.start_values`).
"""

from __future__ import annotations

from collections.abc import Sequence

from ..params import ParamsFile
from ..pipeline import PreparedLog, Settings, dataset, params_document
from ..vehicle import Vehicle
from .document import diagnosis_document
from .options import DiagnoseOptions
from .search import Diagnosis, diagnose
from .setup import data_sources, start_values


def diagnose_logs(start_model: str, pf: ParamsFile | None, prepared: Sequence[PreparedLog],
                  settings: Settings, vehicle: Vehicle,
                  options: DiagnoseOptions) -> tuple[Diagnosis, dict]:
    """The search on the prepared logs and its ``drvid.diagnosis/1`` document."""
    init, fixed = start_values(pf)
    est = [dataset(lg.estimation) for lg in prepared]
    val = [dataset(lg.validation) for lg in prepared]
    run = diagnose(est, val, start_model, vehicle, init=init, options=options,
                   ratios=[pf.ratios] * len(est) if pf else None, fix=fixed)
    return run, diagnosis_document(run, data_sources(pf, prepared, settings))


def final_params(run: Diagnosis, prepared: Sequence[PreparedLog], vehicle: Vehicle,
                 settings: Settings) -> dict:
    """The ``drvid.params/1`` document of the final model (``settings.model`` becomes it)."""
    settings.model = run.final.model_name
    return params_document(run.final.fit, prepared, run.final.evaluations, vehicle, settings)
