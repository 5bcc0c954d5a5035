"""Validation and diagnosis from Python: :func:`validate` and :func:`diagnose`.

The same work as ``drvid validate`` (:func:`driveline_id.validate.run_validation`)
and ``drvid diagnose`` (:func:`driveline_id.diagnose.diagnose`), with the results
as DataFrames, Figures and the documents the commands write.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import UsageError
from ..params import ParamsFile, write_yaml_atomic
from .model import SPEEDS, Model

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

    from ..diagnose import Diagnosis as DiagnosisRun
    from ..validate import ValidationResult

#: what :func:`validate` and :func:`diagnose` take as a model
ModelLike = Model | ParamsFile | str | Path


def _params_file(item: ModelLike) -> ParamsFile:
    from ..params import read_params

    if isinstance(item, Model):
        return item.params_file
    if isinstance(item, ParamsFile):
        return item
    return read_params(item)


def _paths(logs: str | Path | Sequence[str | Path] | None) -> list[str]:
    if logs is None:
        return []
    if isinstance(logs, (str, Path)):
        return [str(logs)]
    return [str(p) for p in logs]


class Validation:
    """The outcome of :func:`validate`: every model simulated on the same data.

    Attributes
    ----------
    result : driveline_id.validate.ValidationResult
        Evaluations (simulated speeds, states), readings and tests per model and log.
    """

    def __init__(self, result: ValidationResult) -> None:
        self.result = result

    @property
    def fit_percent(self) -> pd.DataFrame:
        """Fit % of the output-error simulation per model (index: its label, the params
        file's name) and speed (columns), pooled over the logs."""
        import pandas as pd

        return pd.DataFrame({mv.label: mv.fit_percent for mv in self.result.models}).T

    @property
    def prediction_fit_percent(self) -> pd.DataFrame | None:
        """Fit % of the K-step-ahead predictions (``horizon``), as :attr:`fit_percent`;
        None without a horizon."""
        import pandas as pd

        if not self.result.horizon:
            return None
        return pd.DataFrame({mv.label: mv.prediction_fit_percent
                             for mv in self.result.models}).T

    @property
    def rms(self) -> pd.DataFrame:
        """RMS error of the simulation per model and speed [rad/s]."""
        import pandas as pd

        return pd.DataFrame({mv.label: mv.rms for mv in self.result.models}).T

    @property
    def cost_per_sample(self) -> pd.Series:
        """The cost (3.2) per sample of each model's simulation."""
        import pandas as pd

        return pd.Series({mv.label: mv.cost_per_sample for mv in self.result.models},
                         name="cost_per_sample")

    @property
    def verdicts(self) -> pd.DataFrame:
        """``pass``/``fail``/``n/a`` per model and speed (index) and test (columns
        ``whiteness``, ``independence``): a test passes only if it passes on every log."""
        import pandas as pd

        rows = {(mv.label, ch): mv.verdicts[ch] for mv in self.result.models for ch in SPEEDS}
        df = pd.DataFrame.from_dict(rows, orient="index")
        df.index = pd.MultiIndex.from_tuples(df.index, names=["model", "speed"])
        return df

    @property
    def tests(self) -> pd.DataFrame:
        """Every residual test: one row per model, log, speed and test (``whiteness``:
        Ljung-Box at lags 1..L; ``independence``: cross-correlation with the prewhitened
        u at lags -L..L) with verdict, p-value, statistic, dof and samples."""
        import pandas as pd

        rows = []
        for mv in self.result.models:
            for lv in mv.logs:
                for ch, t in lv.tests.items():
                    for kind, test in (("whiteness", t.whiteness),
                                       ("independence", t.independence)):
                        rows.append({"model": mv.label, "log": lv.data.label, "speed": ch,
                                     "test": kind, "verdict": test.verdict,
                                     "p_value": test.p_value, "statistic": test.statistic,
                                     "dof": test.dof, "samples": test.n})
        return pd.DataFrame(rows)

    @property
    def warnings(self) -> list[str]:
        return list(self.result.warnings)

    @property
    def document(self) -> dict:
        """The ``drvid.validation/1`` document (docs/file-formats.md), without plot names."""
        from ..validate import validation_document

        return validation_document(self.result)

    def table(self) -> str:
        """The table ``drvid validate`` prints."""
        from ..validate import format_table

        return format_table(self.result)

    def figures(self, zoom_seconds: float = 5.0) -> dict[str, Figure]:
        """Every plot ``drvid validate`` writes, as matplotlib Figures keyed by file name
        (``TAG_speeds.png``, ``TAG_transmission_zoom.png``, ``TAG_torsion.png``,
        ``TAG_residuals.png``, ``TAG_correlation.png``, ...; :mod:`driveline_id.report`).
        ``zoom_seconds`` [s] is the length of the transmission-speed enlargement."""
        from ..report import validation_figures

        return dict(validation_figures(self.result, zoom_seconds))

    def to_yaml(self, path: str | Path) -> Path:
        """Write the validation document (as ``drvid validate --no-plots``), atomically."""
        names = ", ".join(mv.params.path for mv in self.result.models)
        write_yaml_atomic(path, self.document, header=f"drvid validate: {names} on "
                          + ", ".join(d.path for d in self.result.data))
        return Path(path)


def validate(params: ModelLike | Sequence[ModelLike],
             logs: str | Path | Sequence[str | Path] | None = None, *,
             horizon: int | None = None, vehicle: str | None = None, gear: int | None = None,
             columns: str | None = None, cog_correction: bool | None = None,
             lags: int | None = None, level: float | None = None) -> Validation:
    """Validate models on held-out data, like ``drvid validate``.

    Output-error simulation (parameters fixed, initial state estimated on the
    data): fit %, RMS error and cost (3.2) per sample per speed; residual tests
    on the one-step prediction errors of the model's Kalman predictor at the
    logging instants (docs/statistics.md).

    Parameters
    ----------
    params
        A :class:`Model` (e.g. a :class:`Fit`), a params file path, or a list of
        them to compare on the same data.
    logs
        Logs to validate on (each whole, its load re-estimated); by default the
        validation part of the logs and split recorded in the first model.
    horizon
        Also predict ``horizon`` grid steps ahead from the model's Kalman filter
        (like ``compare(data, sys, K)``).
    vehicle, gear, columns, cog_correction
        Overrides of the vehicle config, the gear, the column map and the cog-sensor
        time correction (default: as recorded in the first model's ``data:``).
    lags, level
        Largest lag L of the residual tests (25) and their significance level (0.05).

    Returns
    -------
    Validation
        Fit %, verdicts and tests as DataFrames, figures, the document.

    Raises
    ------
    InputError
        Data that cannot validate the model (another gear without a physical set,
        a part shorter than the settling time, bad data).
    """
    from ..validate import DEFAULT_LAGS, DEFAULT_LEVEL, run_validation

    items = [params] if isinstance(params, (Model, ParamsFile, str, Path)) else list(params)
    if not items:
        raise UsageError("validate needs at least one model or params file")
    pfs = [_params_file(p) for p in items]
    result = run_validation(pfs, _paths(logs), vehicle=vehicle, gear=gear, columns=columns,
                            cog_correction=cog_correction,
                            lags=DEFAULT_LAGS if lags is None else lags,
                            level=DEFAULT_LEVEL if level is None else level, horizon=horizon)
    return Validation(result)


class Diagnosis:
    """The outcome of :func:`diagnose`.

    Attributes
    ----------
    run : driveline_id.diagnose.Diagnosis
        Every step, candidate and stage of the search.
    document : dict
        The ``drvid.diagnosis/1`` document (docs/file-formats.md).
    final : Model
        The final model, fitted on the estimation parts (its params document is what
        ``drvid diagnose --out-params`` writes).
    """

    def __init__(self, run: DiagnosisRun, document: dict, final: Model) -> None:
        self.run = run
        self.document = document
        self.final = final

    @property
    def findings(self) -> pd.DataFrame:
        """One row per effect added: effect, alternatives, gap before and after
        (validation cost (3.2) per sample), reduction [%] and the test's p-value."""
        import pandas as pd

        cols = ["effect", "alternatives", "gap_before", "gap_after", "reduction_percent",
                "p_value"]
        rows = [{k: f.get(k) for k in cols[:-1]} | {"p_value": (f.get("test") or {}).get(
            "p_value")} for f in self.document["findings"]]
        return pd.DataFrame(rows, columns=cols)

    @property
    def final_model(self) -> str:
        """The final model's name (without the sensor reading model)."""
        return self.run.final_model

    def account(self) -> str:
        """The account ``drvid diagnose`` prints."""
        from ..diagnose import account

        return account(self.run)

    def to_yaml(self, path: str | Path) -> Path:
        """Write the diagnosis document, atomically."""
        write_yaml_atomic(path, self.document, header=f"drvid diagnose: {self.run.start_model}"
                                                      f" -> {self.run.final_model}")
        return Path(path)

    def write_report(self, folder: str | Path) -> list[str]:
        """Write the HTML report with its plots into ``folder``; the files written."""
        from ..diagnose import write_report

        return write_report(self.run, str(folder))


def _start(source: ModelLike | Sequence[str | Path] | None, logs: list[str],
           model: str | None) -> tuple[str, ParamsFile | None, list[str]]:
    """The start model, its params (if any) and the logs."""
    if model is not None:
        if isinstance(source, (Model, ParamsFile)) or (
                isinstance(source, (str, Path)) and Path(source).suffix in (".yaml", ".yml")):
            raise UsageError("with model= every input is a log; drop the params or model=")
        return model, None, _paths(source) + logs
    if source is None:
        raise UsageError("diagnose needs a model, a params file or model= with logs")
    if isinstance(source, (Model, ParamsFile)) or Path(str(source)).suffix in (".yaml", ".yml"):
        from ..diagnose.setup import logs_of

        pf = _params_file(source)
        return pf.model_name, pf, logs_of(pf, logs)
    return "model1", None, _paths(source) + logs


def diagnose(source: ModelLike | Sequence[str | Path] | None,
             logs: str | Path | Sequence[str | Path] | None = None, *,
             model: str | None = None, gear: int | None = None, vehicle: str | None = None,
             split: float | None = None, max_steps: int = 3,
             effects: Sequence[str] | None = None, time_limit: float = 480.0,
             progress: Callable[[str], None] | None = None, **options: Any) -> Diagnosis:
    """Find the physical effect a model is missing, add it, repeat (``drvid diagnose``).

    Parameters
    ----------
    source
        The start: a :class:`Model` or params file (with its logs and split unless
        ``logs`` are given), or logs (then ``model`` is fitted first, Model 1 by
        default).
    logs
        Logs to diagnose on; by default those the params file names.
    model
        Fit this model to the logs first (``source`` and ``logs`` are then logs).
    gear, vehicle
        The gear and vehicle config (default: the params', else the logs' gear and
        the default truck).
    split
        Fraction of each log for estimation (default: the params', else 0.5).
    max_steps
        Most effects added.
    effects
        Effects to test (default: every effect of the model library).
    time_limit
        Time for testing candidates after the first fit [s] (0: none).
    progress
        Called with one line of text per candidate.
    **options
        Further fields of :class:`driveline_id.diagnose.DiagnoseOptions`
        (``min_reduction_percent``, ``alpha_level``, ``sensors``, ``cross_validate``, ...).

    Raises
    ------
    UsageError
        Contradictory inputs or an unknown effect or option.
    InputError, SolverError
        Bad data, or the start model could not be fitted.
    """
    from .diagnosing import run_diagnosis

    start, pf, paths = _start(source, _paths(logs), model)
    return run_diagnosis(start, pf, paths, gear=gear, vehicle=vehicle, split=split,
                         max_steps=max_steps, effects=effects, time_limit=time_limit,
                         progress=progress, options=options)
