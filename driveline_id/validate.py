"""Validation of fitted models: simulation on held-out data, fit figures, residual tests.

A fitted model is *validated* by simulating it on data it was not fitted to
(output error, thesis section 3.4.5): the parameters stay fixed, only the
initial state is estimated on the validation data (and the load too when the
data is another log, whose road slope is unknown). The figures per channel
(engine, transmission, wheel speed) are

* the fit % ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)``,
* the RMS error [rad/s],
* the cost (3.2) per sample,

and the residual tests of MATLAB's ``resid``, on the residuals where the noise
is: the one-step prediction errors of the model's Kalman predictor at the
logging instants (:mod:`driveline_id.innovations`: each reading compared with
the model at the instant it describes, its time stamp minus its cog delay, the
model driven by the logged input; a torque disturbance, a load disturbance and
the measurement noise fitted by maximum likelihood), each divided by its
predicted standard deviation: the whiteness (Ljung-Box) and independence (input
cross-correlation) tests of :mod:`driveline_id.resid`.

A test fails when its p-value is below ``level`` (5 %): a model that explains
the data passes each at that rate. The residual of the fitted 100 Hz grid is
not used for the tests: the linear interpolation of samples logged every
0.05-0.11 s and the 6 Hz filter correlate it whatever the model, and the
torque between logging instants, which the interpolation only guesses, leaves
the simulation a slow random drift (a gear-8 log: Ljung-Box p = 1e-295 for the
true model's simulation residual, p = 0.09 for its one-step prediction errors).

Settling time
-------------
A log too short for the model's dynamics validates nothing: with the initial
state estimated, the initial transient alone can absorb the data. Data shorter
than ``max(5 s, 3 tau)`` is refused, tau the time constant ``1/|Re(p)|`` of the
slowest pole p of the linearisation, leaving out the rigid-body pole (the
real eigenvalue of smallest magnitude: the vehicle speed, driven by the road
load and the torque throughout, with a time constant of tens of seconds set by
the vehicle mass and the road's speed-dependent resistance, not a transient of
the driveline).

Another gear
------------
A params file of gear g validates a log of another gear only when it holds the
gear-independent ``physical:`` set of a fit over several gears; the lumped
parameters are then rebuilt for the log's ratio i_t: for the Model 1 family
``J1 = J_in + J_out / i_t^2`` and ``b1 = b_in + b_out / i_t^2``, for Models 2
and 3 ``J2 = J_out + J_t1 i_t^2`` and ``b2 = b_out + b_t1 i_t^2``; every other
parameter is shared between the gears.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputError
from .innovations import Readings, predict_readings
from .logs import LOG_SUFFIXES
from .models import OUTPUT_NAMES, build_model
from .params import ParamsFile
from .pipeline import Evaluation, dataset, evaluate
from .prediction import Prediction, pooled_fit_percent, validation_prediction
from .preprocess import Prepared
from .rates import residual_lags

# the tests, the data and the document have modules of their own; their names are
# imported from here too
from .resid import (  # noqa: F401
    DEFAULT_LAGS,
    DEFAULT_LEVEL,
    PREWHITEN_MAX_ORDER,
    Z_95,
    ChannelTests,
    CorrelationTest,
    autocorrelation,
    cross_correlation,
    independence_test,
    prewhiten,
    residual_tests,
    whiteness_test,
)
from .validation_data import (  # noqa: F401
    MIN_SECONDS,
    PLANT_MIN_SECONDS,
    SETTLING_TIME_CONSTANTS,
    Settling,
    ValidationData,
    _fitted_load,
    other_logs,
    recorded_data,
    settling,
    values_for_gear,
)
from .validation_document import (  # noqa: F401
    CHANNEL_LABELS,
    RESIDUALS_USED,
    SCHEMA,
    format_table,
    validation_document,
    verdict_rule,
)
from .vehicle import Vehicle, load_vehicle
from .yamlio import load_yaml

_log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# the validation run
# --------------------------------------------------------------------------------------
@dataclass
class LogValidation:
    """A model validated on one log's data."""

    data: ValidationData
    evaluation: Evaluation
    values: dict[str, float]
    ratios: dict[str, float]
    load_estimated: bool
    tests: dict[str, ChannelTests]
    lags: int
    settling: Settling
    readings: Readings | None = None
    prediction: Prediction | None = None

    @property
    def fit_percent(self) -> dict[str, float]:
        return self.evaluation.fit_percent

    @property
    def prediction_fit_percent(self) -> dict[str, float] | None:
        """Fit % of the K-step-ahead predictions (None without ``--horizon``)."""
        if self.prediction is None:
            return None
        return self.prediction.fit_percent(self.evaluation.y)

    @property
    def rms(self) -> dict[str, float]:
        return self.evaluation.rms

    @property
    def cost_per_sample(self) -> float:
        return self.evaluation.cost_per_sample

    @property
    def residual(self) -> np.ndarray:
        return self.evaluation.y - self.evaluation.y_hat

    @property
    def verdicts(self) -> dict[str, dict[str, str]]:
        return {ch: t.verdicts() for ch, t in self.tests.items()}

    @property
    def test_samples(self) -> dict[str, int]:
        """Readings each channel's tests used."""
        return {ch: t.whiteness.n for ch, t in self.tests.items()}


@dataclass
class ModelValidation:
    """One params file validated on one or more logs."""

    params: ParamsFile
    label: str
    logs: list[LogValidation]

    @property
    def model_name(self) -> str:
        return self.params.model_name

    @property
    def fit_percent(self) -> dict[str, float]:
        """Fit % over all logs: residual norms over all samples, each log about its own mean."""
        return pooled_fit_percent([(lv.evaluation.y, lv.evaluation.y_hat) for lv in self.logs])

    @property
    def prediction_fit_percent(self) -> dict[str, float] | None:
        """Fit % of the K-step-ahead predictions over all logs (as :attr:`fit_percent`)."""
        if any(lv.prediction is None for lv in self.logs):
            return None
        return pooled_fit_percent([(lv.evaluation.y, lv.prediction.y_hat) for lv in self.logs])

    @property
    def rms(self) -> dict[str, float]:
        n = sum(lv.evaluation.n for lv in self.logs)
        ss = sum(np.sum(lv.residual ** 2, axis=0) for lv in self.logs)
        return dict(zip(OUTPUT_NAMES, map(float, np.sqrt(ss / n)), strict=True))

    @property
    def cost_per_sample(self) -> float:
        return (sum(lv.evaluation.cost for lv in self.logs)
                / max(1, sum(lv.evaluation.n for lv in self.logs)))

    @property
    def verdicts(self) -> dict[str, dict[str, str]]:
        """Per channel: a test passes only if it passes on every log that has the channel
        ("n/a" where no log has it)."""
        out = {}
        for ch in OUTPUT_NAMES:
            out[ch] = {}
            for k in ("whiteness", "independence"):
                v = [lv.verdicts[ch][k] for lv in self.logs if lv.verdicts[ch][k] != "n/a"]
                out[ch][k] = "n/a" if not v else "pass" if all(x == "pass" for x in v) \
                    else "fail"
        return out


@dataclass
class ValidationResult:
    """Every params file validated on the same data."""

    models: list[ModelValidation]
    data: list[ValidationData]
    lags: int
    level: float = DEFAULT_LEVEL
    warnings: list[str] = field(default_factory=list)
    horizon: int | None = None

    @property
    def part(self) -> str:
        parts = {d.part for d in self.data}
        return parts.pop() if len(parts) == 1 else "mixed"


def _labels(params: Sequence[ParamsFile]) -> list[str]:
    stems = [Path(p.path).stem for p in params]
    out = []
    for i, s in enumerate(stems):
        out.append(s if stems.count(s) == 1 else f"{s}{i + 1}")
    return out


def _vehicle_for(pf: ParamsFile, vehicle: str | None) -> Vehicle:
    name = vehicle or pf.vehicle
    try:
        return load_vehicle(name)
    except ConfigError as exc:
        if vehicle is None and pf.vehicle:
            raise ConfigError(f"{pf.path}: vehicle {pf.vehicle!r}: {exc} (pass --vehicle)"
                              ) from None
        raise


def run_validation(params: Sequence[ParamsFile], logs: Sequence[str] = (), *,
                   vehicle: str | None = None, gear: int | None = None,
                   columns: str | None = None, cog_correction: bool | None = None,
                   lags: int | None = DEFAULT_LAGS,
                   level: float = DEFAULT_LEVEL,
                   horizon: int | None = None) -> ValidationResult:
    """Validate each params file on the same data.

    Parameters
    ----------
    params
        Parsed params files (:func:`driveline_id.params.read_params`); the first
        one's data settings are used for all.
    logs
        Logs to validate on (all of each); if empty, the validation parts of the
        logs and split recorded in the first params file.
    vehicle, gear, columns, cog_correction
        Overrides of the vehicle, the gear, the column map and the cog-sensor
        time correction (default: as recorded in the first params file's
        ``data:``, else on, like ``drvid fit``).
    lags, level
        Largest lag (None: by the plant, :func:`driveline_id.rates.residual_lags`) and
        significance level of the residual tests.
    horizon
        K of the K-step-ahead predictions, in grid steps (:mod:`driveline_id.prediction`);
        None: simulation only.

    Raises
    ------
    InputError
        Data that cannot validate a model: a log of another gear without a
        physical set, data shorter than the settling time, ... (all checked before
        any simulation).
    """
    _check_settings(params, lags, level, horizon)
    first = params[0]
    veh0 = _vehicle_for(first, vehicle)
    if logs:
        data = other_logs(list(logs), first, veh0, gear=gear, columns=columns,
                          cog_correction=cog_correction)
    else:
        data = recorded_data(first, veh0, gear=gear, columns=columns,
                             cog_correction=cog_correction)
    warns = [w for d in data for w in d.warnings]
    if not logs:
        warns += _other_data_warnings(params)
    plans = _plan(params, data, vehicle, veh0)
    labels = _labels(params)
    models: dict[int, ModelValidation] = {}
    for plan in plans:
        lv = _validate_on(plan, lags=lags, level=level, horizon=horizon, warns=warns)
        k = params.index(plan.pf)
        models.setdefault(k, ModelValidation(plan.pf, labels[k], [])).logs.append(lv)
    result_models = [models[k] for k in range(len(params))]
    lv0 = result_models[0].logs[0]
    return ValidationResult(result_models, data, lv0.lags, level, warns, horizon)


def _check_settings(params: Sequence[ParamsFile], lags: int | None, level: float,
                    horizon: int | None) -> None:
    """Refuse settings no validation can use (named as the command's options)."""
    if not params:
        raise InputError("no params file to validate")
    if lags is not None and lags < 1:
        raise InputError(f"--lags must be at least 1, got {lags}")
    if not 0.0 < level < 1.0:
        raise InputError(f"--level must be between 0 and 1, got {level}")
    if horizon is not None and horizon < 1:
        raise InputError(f"--horizon must be at least 1 sample, got {horizon}")


def _other_data_warnings(params: Sequence[ParamsFile]) -> list[str]:
    """A warning for each params file fitted on other logs or another split than the first
    (all are validated on the first's validation part)."""
    first = params[0]
    warns = []
    for pf in params[1:]:
        if [str(f) for f in (pf.data or {}).get("files") or []] != \
                [str(f) for f in first.data.get("files") or []] or \
                (pf.data or {}).get("split") != first.data.get("split") or \
                (pf.data or {}).get("split_time") != first.data.get("split_time"):
            warns.append(f"{pf.path} was fitted on other data or another split than "
                         f"{first.path}; all models are validated on the validation part "
                         f"recorded in {first.path}")
    return warns


@dataclass
class _Plan:
    """One params file on one log's data, checked before any simulation."""

    pf: ParamsFile
    vehicle: Vehicle
    data: ValidationData
    values: dict[str, float]
    ratios: dict[str, float]
    settling: Settling
    load: float | None          # the fitted load [Nm]; None: estimated on the data


def _plan(params: Sequence[ParamsFile], data: list[ValidationData], vehicle: str | None,
          veh0: Vehicle) -> list[_Plan]:
    """Parameters for each log's gear, settling time and load of every params file on
    every log: all checked before the first simulation, so that a bad pair fails fast."""
    first = params[0]
    plans = []
    for pf in params:
        veh = _vehicle_for(pf, vehicle) if pf is not first else veh0
        for d in data:
            values, ratios = values_for_gear(pf, d.gear, veh, d.path)
            st = settling(pf.model_name, values, ratios, veh)
            _check_duration(pf, d, st)
            plans.append(_Plan(pf, veh, d, values, ratios, st, _fitted_load(pf, d)))
    return plans


def _check_duration(pf: ParamsFile, d: ValidationData, st: Settling) -> None:
    """Refuse data shorter than the model's settling time (see the module docstring)."""
    dur = d.prepared.duration
    if dur >= st.required_s:
        return
    what = ("the validation part of " if d.part == "validation" else "") + d.path
    why = (f"3 time constants of its slowest driveline pole "
           f"({st.slowest_time_constant_s:.2f} s each)"
           if st.slowest_time_constant_s and st.required_s > 3.0 *
           st.slowest_time_constant_s - 1e-9 else
           f"the minimum of {st.required_s:g} s")
    raise InputError(
        f"{what} is {dur:.2f} s long, shorter than the settling time "
        f"{st.required_s:.2f} s of {pf.model_name} ({why}); validate on a longer "
        f"log" + (" or fit with a smaller --split" if d.part == "validation"
                  else ""))


def _validate_on(plan: _Plan, *, lags: int | None, level: float, horizon: int | None,
                 warns: list[str]) -> LogValidation:
    """Simulate (output error), test the residuals and, with a horizon, predict one params
    file on one log's data; a warning (once) when the data cap the lags."""
    pf, veh, d, ratios = plan.pf, plan.vehicle, plan.data, plan.ratios
    vals = dict(plan.values)
    if plan.load is not None:
        vals["l"] = plan.load
    disc = str((pf.raw.get("solver") or {}).get("discretisation") or "rk4")
    if disc not in ("rk4", "euler"):
        disc = "rk4"
    ev = evaluate(pf.model_name, vals, dataset(d.prepared), vehicle=veh, ratios=ratios,
                  estimate_load=plan.load is None, discretisation=disc)
    rd = logged_readings(pf.model_name, {**vals, "l": ev.load}, d.prepared, ev.x0, veh,
                         ratios)
    want = lags if lags is not None else residual_lags(veh, d.prepared.rate_hz)
    tests, lags_used = residual_tests(rd, lags=want, level=level)
    _log.info("%s on %s: fit %% %s; Kalman predictor noise %s", pf.path, d.label,
              ", ".join(f"{v:.1f}" for v in ev.fit_percent.values()),
              rd.noise.as_dict() if rd.noise is not None else None)
    if lags_used < want:
        n_test = min(t.whiteness.n for t in tests.values())
        msg = (f"{d.path}: only {n_test} readings of a speed; the residual tests use "
               f"lags up to {lags_used} instead of {want}")
        if msg not in warns:
            warns.append(msg)
    pred = (validation_prediction(pf.model_name, {**vals, "l": ev.load}, ev, veh, ratios,
                                  rd.noise, horizon) if horizon else None)
    return LogValidation(d, ev, vals, ratios, plan.load is None, tests, lags_used,
                         plan.settling, rd, pred)


def logged_readings(model_name: str, values: dict[str, float], prepared: Prepared,
                    x0: np.ndarray, vehicle: Vehicle, ratios: dict[str, float]) -> Readings:
    """One-step predictions of the logged readings of ``prepared``'s time range by the
    model with ``values`` started at ``x0`` (:mod:`driveline_id.innovations`).

    Raises
    ------
    InputError
        The prepared data do not hold the logged samples.
    """
    raw = prepared.raw
    if raw is None:
        raise InputError(f"{prepared.source}: the logged samples are not at hand for the "
                         f"residual tests")
    m = build_model(model_name, vehicle=vehicle, i_t=ratios["i_t"], i_f=ratios["i_f"])
    vals = {k: v for k, v in values.items() if k in m.param_names}
    return predict_readings(m, vals, raw, x0, float(prepared.t[0]), float(prepared.t[-1]),
                            prepared.cog_shift)


# --------------------------------------------------------------------------------------
# command-line arguments: params files and logs
# --------------------------------------------------------------------------------------
PARAMS_SUFFIXES = (".yaml", ".yml")


def classify_paths(paths: Sequence[str]) -> tuple[list[str], list[str]]:
    """Tell params files from logs: ``.yaml``/``.yml`` is a params file, a name of
    :data:`driveline_id.logs.LOG_SUFFIXES` (CSV/TSV, Parquet, MDF4) a log; another name
    is a params file if it holds a YAML mapping with a ``schema:`` key, else a log.

    Raises
    ------
    InputError
        A path that does not exist.
    """
    import yaml

    params, logs = [], []
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise InputError(f"{p}: file not found")
        if path.is_dir():
            raise InputError(f"{p} is a folder; name a params file (.yaml) or a log "
                             f"(.csv/.parquet)")
        suffix = path.suffix.lower()
        if suffix in PARAMS_SUFFIXES:
            params.append(str(p))
            continue
        if suffix in LOG_SUFFIXES:
            logs.append(str(p))
            continue
        with open(path, "rb") as fh:
            head = fh.read(65536)
        is_params = False
        if not head.startswith(b"PAR1"):
            try:
                doc = load_yaml(head.decode("utf-8"))
                is_params = isinstance(doc, dict) and "schema" in doc
            except (UnicodeDecodeError, yaml.YAMLError):
                is_params = False
        (params if is_params else logs).append(str(p))
    return params, logs
