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
predicted standard deviation:

* **whiteness**: the Ljung-Box test of the normalised autocorrelation
  ``r_ee(k) = sum e(t) e(t-k) / sum e(t)^2`` at lags k = 1..L,
  ``Q = N (N + 2) sum r(k)^2 / (N - k)``, chi-square with L degrees of freedom;
* **independence**: the cross-correlation with the input prewhitened by an
  autoregressive model (Box and Jenkins), ``r_eu(k)`` for k = -L..L (positive
  k: the residual after the input, i.e. input effects the model missed;
  negative k: before it, e.g. feedback), ``Q = N sum r(k)^2``, chi-square with
  2L + 1 degrees of freedom.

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
import math
import warnings as _warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputError, ModelError
from .innovations import Readings, predict_readings
from .logs import LOG_SUFFIXES, RecordingOptions, read_column_map, read_log
from .models import OUTPUT_NAMES, build_model
from .models.gears import GEAR_SPLITS, family, gear_scale
from .models.library import COG_PARAMETERS
from .params import ParamsFile, log_beside
from .pipeline import Evaluation, dataset, evaluate
from .prediction import Prediction, pooled_fit_percent, validation_prediction
from .preprocess import Prepared, preprocess, split
from .rates import residual_lags
from .vehicle import Vehicle, load_vehicle

SCHEMA = "drvid.validation/1"
#: default number of lags of the residual tests
DEFAULT_LAGS = 25
#: default significance level of each residual test
DEFAULT_LEVEL = 0.05
#: two-sided 95 % quantile of the normal distribution (the bound drawn in the plots)
Z_95 = 1.96
#: highest order of the autoregressive model that prewhitens u
PREWHITEN_MAX_ORDER = 10
#: shortest data validated on [s]; a plant that is no truck (a bench, with resonances of
#: tens of Hz) only needs its settling time, at least a second
MIN_SECONDS = 5.0
PLANT_MIN_SECONDS = 1.0
#: data must also cover this many time constants of the slowest driveline pole
SETTLING_TIME_CONSTANTS = 3.0

CHANNEL_LABELS = {"engine_speed": "engine", "transmission_speed": "transmission",
                  "wheel_speed": "wheel"}
_log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# residual correlation tests
# --------------------------------------------------------------------------------------
@dataclass
class CorrelationTest:
    """A portmanteau test of a residual's correlations.

    Attributes
    ----------
    kind
        ``autocorrelation`` (whiteness) or ``cross_correlation`` (independence of u).
    lags, values
        The lags tested and the normalised correlation at each.
    bound
        The 95 % bound ``1.96 / sqrt(N)`` of one correlation of a white residual
        (for the plots).
    n
        Samples the correlation was computed from.
    statistic, dof, p_value
        The portmanteau statistic, its chi-square degrees of freedom, its p-value.
    level
        Significance level: the test fails when ``p_value < level``.
    """

    kind: str
    lags: np.ndarray
    values: np.ndarray
    bound: float
    n: int
    statistic: float = float("nan")
    dof: int = 0
    p_value: float = float("nan")
    level: float = 0.05

    @property
    def outside(self) -> int:
        """Lags whose correlation lies outside the 95 % bound."""
        return int(np.sum(np.abs(self.values) > self.bound))

    @property
    def tested(self) -> int:
        return int(self.lags.size)

    @property
    def max_over_bound(self) -> float:
        """Largest |correlation| divided by the 95 % bound."""
        return float(np.max(np.abs(self.values)) / self.bound) if self.values.size else 0.0

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.p_value) and self.p_value >= self.level)

    @property
    def verdict(self) -> str:
        if self.n == 0:
            return "n/a"             # a speed the log lacks
        return "pass" if self.passed else "fail"

    def as_dict(self) -> dict:
        return {"verdict": self.verdict, "statistic": round(float(self.statistic), 3),
                "dof": int(self.dof), "p_value": float(f"{self.p_value:.4g}"),
                "samples": int(self.n), "lags_tested": self.tested,
                "outside_95_percent_bound": self.outside,
                "max_over_bound": round(self.max_over_bound, 3)}


def autocorrelation(e: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation ``r(k), k = 0..max_lag`` of ``e`` (mean removed); r(0) = 1."""
    e = np.asarray(e, dtype=float) - np.mean(e)
    n = e.size
    den = float(np.dot(e, e))
    if den <= 0:
        return np.zeros(max_lag + 1)
    return np.array([np.dot(e[k:], e[:n - k]) / den for k in range(max_lag + 1)])


def cross_correlation(e: np.ndarray, u: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised ``r_eu(k) = sum e(t) u(t-k) / sqrt(sum e^2 sum u^2)``, k = -max_lag..max_lag."""
    e = np.asarray(e, dtype=float) - np.mean(e)
    u = np.asarray(u, dtype=float) - np.mean(u)
    n = e.size
    den = math.sqrt(float(np.dot(e, e)) * float(np.dot(u, u)))
    out = np.zeros(2 * max_lag + 1)
    if den <= 0:
        return out
    for j, k in enumerate(range(-max_lag, max_lag + 1)):
        out[j] = (np.dot(e[k:], u[:n - k]) if k >= 0 else np.dot(e[:n + k], u[-k:])) / den
    return out


def prewhiten(u: np.ndarray, max_order: int = PREWHITEN_MAX_ORDER) -> np.ndarray:
    """The innovations of an autoregressive model of ``u`` (Yule-Walker, order by AIC up
    to ``max_order``): ``u`` made white, so that its cross-correlations with a white
    residual are independent across lags (Box and Jenkins' prewhitening)."""
    u = np.asarray(u, dtype=float) - np.mean(u)
    n = u.size
    r = autocorrelation(u, max_order) if n > max_order + 2 else np.zeros(1)
    best, best_aic = np.zeros(0), math.inf
    for order in range(0, min(max_order, n // 4) + 1):
        if order == 0:
            a, s2 = np.zeros(0), 1.0
        else:
            R = np.array([[r[abs(i - j)] for j in range(order)] for i in range(order)])
            try:
                a = np.linalg.solve(R, r[1:order + 1])
            except np.linalg.LinAlgError:
                break
            s2 = 1.0 - float(np.dot(a, r[1:order + 1]))
            if s2 <= 1e-12:
                break
        aic = n * math.log(s2) + 2 * order
        if aic < best_aic:
            best, best_aic = a, aic
    out = u.copy()
    for k, ak in enumerate(best, start=1):
        out[k:] -= ak * u[:-k]
    return out[len(best):] if len(best) else out


def whiteness_test(e: np.ndarray, lags: int, level: float = DEFAULT_LEVEL) -> CorrelationTest:
    """Ljung-Box test of ``e`` at lags 1..``lags``:
    ``Q = N (N + 2) sum_k r(k)^2 / (N - k)``, chi-square with ``lags`` degrees of freedom
    for a white residual."""
    e = np.asarray(e, dtype=float)
    n = e.size
    r = autocorrelation(e, lags)[1:]
    k = np.arange(1, lags + 1)
    q = float(n * (n + 2) * np.sum(r * r / (n - k)))
    return CorrelationTest("autocorrelation", k, r, Z_95 / math.sqrt(n), n, q, lags,
                           float(_chi2_sf(q, lags)), level)


def independence_test(e: np.ndarray, u: np.ndarray, lags: int,
                      level: float = DEFAULT_LEVEL) -> CorrelationTest:
    """Cross-correlation test of ``e`` with the prewhitened input (:func:`prewhiten`) at
    lags -``lags``..``lags``: ``Q = N sum_k r(k)^2``, chi-square with ``2 lags + 1`` degrees
    of freedom for a white residual independent of u."""
    e = np.asarray(e, dtype=float)
    a = prewhiten(u)
    e = e[e.size - a.size:]
    n = e.size
    r = cross_correlation(e, a, lags)
    q = float(n * np.sum(r * r))
    dof = 2 * lags + 1
    return CorrelationTest("cross_correlation", np.arange(-lags, lags + 1), r,
                           Z_95 / math.sqrt(n), n, q, dof, float(_chi2_sf(q, dof)), level)


def _chi2_sf(q: float, dof: int) -> float:
    from scipy.stats import chi2
    return float(chi2.sf(q, dof))


@dataclass
class ChannelTests:
    """Whiteness and independence of one channel's residual."""

    whiteness: CorrelationTest
    independence: CorrelationTest

    def verdicts(self) -> dict[str, str]:
        return {"whiteness": self.whiteness.verdict, "independence": self.independence.verdict}


def residual_tests(readings: Readings, *, lags: int = DEFAULT_LAGS,
                   level: float = DEFAULT_LEVEL) -> tuple[dict[str, ChannelTests], int]:
    """Residual tests of each speed on the one-step prediction errors at the logging
    instants (:func:`driveline_id.innovations.predict_readings`), each divided by its
    predicted standard deviation.

    Parameters
    ----------
    readings
        The model's predicted readings.
    lags
        Largest lag tested, in readings of the channel; capped at a quarter of them.
    level
        Significance level of each test.

    Returns
    -------
    tests, lags_used
    """
    series = [readings.channel(c) for c in range(3)]
    # a speed the log lacks has no readings and no tests
    n_min = min((len(e) for _, e, _ in series if len(e)), default=0)
    if n_min < 20:
        raise InputError(f"only {n_min} logged readings of a speed to test; validate on "
                         f"longer data")
    lags_used = max(1, min(int(lags), n_min // 4))
    none = np.zeros(0)
    tests = {name: (ChannelTests(whiteness_test(e, lags_used, level),
                                 independence_test(e, u, lags_used, level)) if len(e) else
                    ChannelTests(CorrelationTest("autocorrelation", none, none, math.nan, 0),
                                 CorrelationTest("cross_correlation", none, none, math.nan, 0)))
             for name, (_, e, u) in zip(OUTPUT_NAMES, series, strict=True)}
    return tests, lags_used


# --------------------------------------------------------------------------------------
# parameters for the data's gear, settling time
# --------------------------------------------------------------------------------------
def values_for_gear(pf: ParamsFile, gear: int, vehicle: Vehicle, source: str
                    ) -> tuple[dict[str, float], dict[str, float]]:
    """Lumped parameter values and ratios of ``pf``'s model for ``gear``.

    The params file's own gear keeps its values and ratios; another gear needs
    the gear-independent ``physical:`` set (see the module docstring).

    Raises
    ------
    InputError
        Another gear and no physical set, or a gear the vehicle lacks.
    """
    if gear == pf.gear:
        return dict(pf.values), dict(pf.ratios)
    splits = GEAR_SPLITS[family(pf.model)]
    have = {k: parts for k, parts in splits.items()
            if k in pf.values and all(p in pf.physical for p in parts)}
    if not have:
        raise InputError(
            f"{source} is a log of gear {gear}, but {pf.path} holds the lumped parameters of "
            f"gear {pf.gear} and no gear-independent physical: set to rebuild them for gear "
            f"{gear}. Validate on a log of gear {pf.gear}, or fit logs of several gears "
            f"together (drvid fit LOG_GEAR_{pf.gear} LOG_GEAR_{gear}) to get the physical set."
        )
    try:
        ratios = vehicle.ratios(gear)
    except ConfigError as exc:
        raise InputError(f"{source}: {exc}") from None
    i_t = ratios["i_t"]
    s = gear_scale(family(pf.model), i_t)
    values = dict(pf.values)
    for k, (a, b) in have.items():
        values[k] = pf.physical[a] + pf.physical[b] * s
    values.pop("l", None)
    return values, ratios


@dataclass
class Settling:
    """How long data must be to validate a model."""

    required_s: float
    slowest_time_constant_s: float | None
    poles: list[complex] = field(default_factory=list)


def settling(model_name: str, values: dict[str, float], ratios: dict[str, float],
             vehicle: Vehicle) -> Settling:
    """``max(5 s, 3 tau)`` of the slowest driveline pole (rigid-body pole left out)."""
    m = build_model(model_name, vehicle=vehicle, i_t=ratios["i_t"], i_f=ratios["i_f"])
    vals = {k: v for k, v in values.items() if k in m.param_names}
    floor = MIN_SECONDS if vehicle.is_truck else PLANT_MIN_SECONDS
    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            A = m.linearise(vals)[0]
            poles = np.linalg.eigvals(A)
    except (ModelError, np.linalg.LinAlgError, RuntimeError):
        return Settling(floor, None)
    if not np.all(np.isfinite(poles)):
        return Settling(floor, None)
    real = [k for k, p in enumerate(poles) if abs(p.imag) <= 1e-9 * max(1.0, abs(p))]
    rest = list(range(len(poles)))
    if real:
        rest.remove(min(real, key=lambda k: abs(poles[k])))
    rates = [abs(poles[k].real) for k in rest]
    if not rates:
        return Settling(floor, None, list(poles))
    slowest = min(rates)
    tau = math.inf if slowest <= 0 else 1.0 / slowest
    return Settling(max(floor, SETTLING_TIME_CONSTANTS * tau), tau, list(poles))


# --------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------
@dataclass
class ValidationData:
    """One log's data to validate on."""

    path: str
    sha256: str
    part: str                  # "validation" (of a fitted log) or "all" (another log)
    prepared: Prepared
    warnings: list[str] = field(default_factory=list)
    index: int | None = None   # position in the params file's data.files
    segment: tuple[float, float] | None = None   # the stretch of a whole drive [s]

    @property
    def gear(self) -> int:
        return self.prepared.gear

    @property
    def label(self) -> str:
        """The log's name in tables and plot names (with the stretch of a whole drive)."""
        if self.segment is None:
            return self.path
        return f"{self.path} [{self.segment[0]:.1f}-{self.segment[1]:.1f} s]"

    @property
    def tag(self) -> str:
        """The log's part of plot file names."""
        stem = Path(self.path).stem
        return stem if self.segment is None else f"{stem}_{self.segment[0]:.0f}s"



def _data_settings(pf: ParamsFile) -> tuple[float, float | None, str | None, bool]:
    """Grid rate, filter cutoff, column map and cog correction of ``pf``'s fit."""
    d = pf.data or {}
    rate = d.get("resample_hz") or 100.0
    filt = d.get("filter_hz", 6.0)
    cols = d.get("columns")
    cog = d.get("cog_correction", True)
    return float(rate), (float(filt) if filt else None), cols, cog is not False


def _recording(pf: ParamsFile) -> RecordingOptions:
    """How the fit decoded raw CAN recordings (``data.dbc``, ``data.j1939``)."""
    d = pf.data or {}
    return RecordingOptions(d.get("dbc") or None, bool(d.get("j1939", False)))


def _data_cogs(pf: ParamsFile, vehicle: Vehicle, cog_correction: bool | None
               ) -> dict[str, float] | None:
    """The cogs the speed samples are moved back with: the params file's own cogs for a
    model with ``cog_wheel_averaging``; else, if the fit moved them
    (``data.cog_correction``, overridden by ``cog_correction``), the counts it used
    (``data.cog_shift``) or the vehicle's."""
    cog_params = {out: name for out, name in COG_PARAMETERS.items() if name in pf.values}
    if cog_params:
        return {out: float(pf.values[name]) for out, name in cog_params.items()}
    cog = _data_settings(pf)[3] if cog_correction is None else cog_correction
    if not cog:
        return None
    recorded = (pf.data or {}).get("cog_shift")
    if isinstance(recorded, dict) and recorded:
        return {str(k): float(v) for k, v in recorded.items()}
    return dict(vehicle.sensor_cogs) if vehicle.sensor_cogs else None


def _prepare(log, pf: ParamsFile, vehicle: Vehicle, cog_correction: bool | None) -> Prepared:
    rate, filt, _, _ = _data_settings(pf)
    return preprocess(log, rate_hz=rate, filter_hz=filt,
                      cogs=_data_cogs(pf, vehicle, cog_correction))


def recorded_data(pf: ParamsFile, vehicle: Vehicle, *, gear: int | None = None,
                  columns: str | None = None, cog_correction: bool | None = None
                  ) -> list[ValidationData]:
    """The validation parts of the logs and split recorded in ``pf`` (``data:``)."""
    d = pf.data or {}
    files = d.get("files") or []
    if not files:
        raise InputError(f"{pf.path} records no logs (data.files); name a log to validate "
                         f"on: drvid validate {pf.path} LOG")
    frac = d.get("split", 0.5)
    split_time = d.get("split_time")
    if split_time is None and (frac is None or float(frac) >= 1.0):
        raise InputError(f"{pf.path} was fitted on all of its logs (split {frac}), so they "
                         f"hold no validation part; name another log: drvid validate "
                         f"{pf.path} LOG")
    cols = _data_settings(pf)[2]
    cmap = read_column_map(columns or cols) if (columns or cols) else None
    shas = d.get("sha256") or []
    stretches = d.get("segments") or []
    out = []
    for i, f in enumerate(files):
        path = log_beside(str(f), pf.path)
        if not Path(path).exists():
            raise InputError(f"{pf.path} was fitted on {f}, which is not found; run from the "
                             f"folder of the fit or name the log: drvid validate {pf.path} LOG")
        stretch = stretches[i] if i < len(stretches) and stretches[i] else None
        log = read_log(path, vehicle=vehicle, columns=cmap, gear=gear, min_duration=0.0,
                       recording=_recording(pf),
                       segment=tuple(stretch) if stretch else None)
        prep = _prepare(log, pf, vehicle, cog_correction)
        _, val = split(prep, fraction=float(frac) if frac is not None else 0.5,
                       split_time=split_time)
        warns = list(log.warnings)
        if i < len(shas) and shas[i] and shas[i] != log.sha256:
            warns.append(f"{path} has changed since the fit (its SHA-256 differs from the one "
                         f"recorded in {pf.path})")
        out.append(ValidationData(path, log.sha256, "validation", val, warns, index=i,
                                  segment=tuple(stretch) if stretch else None))
    return out


def other_logs(paths: Sequence[str], pf: ParamsFile, vehicle: Vehicle, *,
               gear: int | None = None, columns: str | None = None,
               cog_correction: bool | None = None) -> list[ValidationData]:
    """Whole logs to validate on, prepared with the resampling and filter of ``pf``'s fit."""
    cols = _data_settings(pf)[2]
    cmap = read_column_map(columns or cols) if (columns or cols) else None
    out = []
    for path in paths:
        log = read_log(path, vehicle=vehicle, columns=cmap, gear=gear, min_duration=0.0,
                       recording=_recording(pf))
        prep = _prepare(log, pf, vehicle, cog_correction)
        out.append(ValidationData(str(path), log.sha256, "all", prep, list(log.warnings)))
    return out


def _fitted_load(pf: ParamsFile, data: ValidationData) -> float | None:
    """The load fitted on ``data``'s log, if ``data`` is the validation part of one of
    ``pf``'s logs; else None (the load is then estimated)."""
    if data.part != "validation":
        return None
    d = pf.data or {}
    files = [str(f) for f in d.get("files") or []]
    shas = list(d.get("sha256") or [])
    idx = data.index
    for i, f in enumerate(files if idx is None else ()):
        if (i < len(shas) and shas[i] == data.sha256) or \
                Path(log_beside(f, pf.path)).resolve() == Path(data.path).resolve():
            idx = i
            break
    if idx is None:
        return None
    trials = pf.trials
    if trials and idx < len(trials):
        ld = trials[idx].get("load")
        v = ld.get("value") if isinstance(ld, dict) else ld
        if isinstance(v, (int, float)):
            return float(v)
    if idx == 0 and "l" in pf.values:
        return float(pf.values["l"])
    return None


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
    if not params:
        raise InputError("no params file to validate")
    if lags is not None and lags < 1:
        raise InputError(f"--lags must be at least 1, got {lags}")
    if not 0.0 < level < 1.0:
        raise InputError(f"--level must be between 0 and 1, got {level}")
    if horizon is not None and horizon < 1:
        raise InputError(f"--horizon must be at least 1 sample, got {horizon}")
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
        for pf in params[1:]:
            if [str(f) for f in (pf.data or {}).get("files") or []] != \
                    [str(f) for f in first.data.get("files") or []] or \
                    (pf.data or {}).get("split") != first.data.get("split") or \
                    (pf.data or {}).get("split_time") != first.data.get("split_time"):
                warns.append(f"{pf.path} was fitted on other data or another split than "
                             f"{first.path}; all models are validated on the validation part "
                             f"recorded in {first.path}")
    # plan and check everything before the first simulation
    plans = []
    for pf in params:
        veh = _vehicle_for(pf, vehicle) if pf is not first else veh0
        for d in data:
            values, ratios = values_for_gear(pf, d.gear, veh, d.path)
            st = settling(pf.model_name, values, ratios, veh)
            dur = d.prepared.duration
            if dur < st.required_s:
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
            load = _fitted_load(pf, d)
            plans.append((pf, veh, d, values, ratios, st, load))
    labels = _labels(params)
    models: dict[int, ModelValidation] = {}
    for pf, veh, d, values, ratios, st, load in plans:
        vals = dict(values)
        if load is not None:
            vals["l"] = load
        disc = str((pf.raw.get("solver") or {}).get("discretisation") or "rk4")
        if disc not in ("rk4", "euler"):
            disc = "rk4"
        ev = evaluate(pf.model_name, vals, dataset(d.prepared), vehicle=veh, ratios=ratios,
                      estimate_load=load is None, discretisation=disc)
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
        lv = LogValidation(d, ev, vals, ratios, load is None, tests, lags_used, st, rd, pred)
        k = params.index(pf)
        models.setdefault(k, ModelValidation(pf, labels[k], [])).logs.append(lv)
    result_models = [models[k] for k in range(len(params))]
    lv0 = result_models[0].logs[0]
    return ValidationResult(result_models, data, lv0.lags, level, warns, horizon)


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
# YAML document
# --------------------------------------------------------------------------------------
RESIDUALS_USED = ("one-step prediction errors of the model's Kalman predictor at the logging "
                  "instants (each reading at its time stamp minus its cog delay, the input "
                  "as logged; noise model fitted by maximum likelihood), each divided by its "
                  "predicted standard deviation")


def verdict_rule(level: float) -> str:
    """The residual tests' verdict rule, in words."""
    return (f"fail if p < {level:g}: Ljung-Box Q of the autocorrelation at lags 1..L "
            f"(chi-square, L dof); cross-correlation with the prewhitened u at lags -L..L, "
            f"Q = N sum r^2 (chi-square, 2L+1 dof)")


def _tests_dict(tests: dict[str, ChannelTests]) -> dict:
    return {ch: {"whiteness": t.whiteness.verdict, "independence": t.independence.verdict,
                 "autocorrelation": t.whiteness.as_dict(),
                 "cross_correlation": t.independence.as_dict()}
            for ch, t in tests.items()}


def _round(d: dict[str, float], nd: int = 4) -> dict[str, float]:
    return {k: float(f"{v:.{nd + 2}g}") if math.isfinite(v) else v for k, v in d.items()}


def _prediction_entry(pred: Prediction | None, fp: dict[str, float] | None) -> dict:
    if pred is None or fp is None:
        return {}
    return {"prediction": {"horizon_samples": pred.horizon,
                           "horizon_s": round(pred.horizon_s, 6),
                           "nrmse_fit_percent": _round(fp)}}


def _log_entry(lv: LogValidation) -> dict:
    ev = lv.evaluation
    return {
        "file": lv.data.path, "part": lv.data.part, "gear": lv.data.gear,
        **({"segment": [round(x, 3) for x in lv.data.segment]} if lv.data.segment else {}),
        "ratios": lv.ratios,
        "time_s": [round(float(ev.t[0]), 4), round(float(ev.t[-1]), 4)],
        "samples": ev.n,
        "nrmse_fit_percent": _round(lv.fit_percent),
        **_prediction_entry(lv.prediction, lv.prediction_fit_percent),
        "rms": _round(lv.rms),
        "cost": float(ev.cost),
        "cost_per_sample": float(ev.cost_per_sample),
        "residual_tests": _tests_dict(lv.tests),
        "load": {"value": float(ev.load), "unit": "Nm",
                 "source": "estimated on this data" if lv.load_estimated else "fitted"},
        "initial_state": {"names": list(ev.state_names), "values": [float(v) for v in ev.x0]},
        "settling_time_s": round(lv.settling.required_s, 3),
    }


def _model_entry(mv: ModelValidation, plots: dict[str, str] | None) -> dict:
    fp = mv.fit_percent
    ver = mv.verdicts
    entry = {
        "params_file": mv.params.path,
        "model": mv.model_name,
        "nrmse_fit_percent": _round(fp),
        **_prediction_entry(mv.logs[0].prediction, mv.prediction_fit_percent),
        "rms": _round(mv.rms),
        "cost_per_sample": float(mv.cost_per_sample),
        "residual_tests": ver if len(mv.logs) > 1 else _tests_dict(mv.logs[0].tests),
        "logs": [_log_entry(lv) for lv in mv.logs],
    }
    if plots:
        entry["plots"] = dict(plots)
    return entry


def validation_document(result: ValidationResult,
                        plots: dict[str, dict[str, str]] | None = None,
                        extra_plots: dict[str, str] | None = None) -> dict:
    """The ``drvid.validation/1`` document (docs/file-formats.md) as a dict.

    One params file: its figures at the top level. Several: a ``models:`` list
    with one entry per params file, in the order given.
    """
    plots = plots or {}
    d0 = result.data[0].prepared
    doc: dict = {"schema": SCHEMA}
    data = {
        "files": [d.path for d in result.data],
        "part": result.part,
        "resample_hz": d0.rate_hz, "filter_hz": d0.filter_hz,
    }
    settings = {
        "residuals": RESIDUALS_USED,
        "samples": [lv.test_samples for lv in result.models[0].logs],
        "lags": result.lags, "level": result.level,
        "whiteness": "Ljung-Box test of the autocorrelation, lags 1..L",
        "independence": "cross-correlation with the prewhitened u, lags -L..L",
        "rule": verdict_rule(result.level),
        "noise_model": [lv.readings.noise.as_dict() for lv in result.models[0].logs
                        if lv.readings is not None and lv.readings.noise is not None],
    }
    entries = [_model_entry(mv, plots.get(mv.label)) for mv in result.models]
    if len(entries) == 1:
        e = entries[0]
        doc["params_file"] = e.pop("params_file")
        doc["model"] = e.pop("model")
        doc["data"] = data
        doc.update(e)
    else:
        doc["data"] = data
        doc["models"] = entries
    doc["residual_test_settings"] = settings
    if extra_plots:
        doc["comparison_plots"] = dict(extra_plots)
    if result.warnings:
        doc["warnings"] = list(result.warnings)
    return doc


# --------------------------------------------------------------------------------------
# text table
# --------------------------------------------------------------------------------------
def format_table(result: ValidationResult) -> str:
    """Figures of every model side by side: one column per params file."""
    ms = result.models
    labels = [mv.label for mv in ms]
    w = max(12, *(len(s) for s in labels), *(len(mv.model_name) for mv in ms)) + 2
    head = 24 + (len(f"{result.horizon}-step ") if result.horizon else 0)
    lines = []
    for d in result.data:
        p = d.prepared
        what = "validation part" if d.part == "validation" else "whole log"
        lines.append(f"data: {d.path} ({what}, {p.t[0]:.2f}-{p.t[-1]:.2f} s, gear {d.gear}, "
                     f"{len(p)} samples at {p.rate_hz:g} Hz)")
    n_tested = [min((v for v in lv.test_samples.values() if v), default=0) for lv in ms[0].logs]
    lines.append(f"residual tests on one-step prediction errors at the logging instants "
                 f"(N = {', '.join(map(str, n_tested))}"
                 f" readings per speed), lags up to {result.lags}, level {result.level:g}")
    lines.append("")

    def row(name: str, cells: Sequence[str]) -> str:
        return f"{name:<{head}}" + "".join(f"{c:>{w}}" for c in cells)

    lines.append(row("", labels))
    lines.append(row("model", [mv.model_name for mv in ms]))
    lines.append("-" * (head + w * len(ms)))
    for ch in OUTPUT_NAMES:
        lines.append(row(f"fit % {CHANNEL_LABELS[ch]}", [f"{mv.fit_percent[ch]:.1f}"
                                                          for mv in ms]))
    if result.horizon:
        for ch in OUTPUT_NAMES:
            lines.append(row(f"{result.horizon}-step fit % {CHANNEL_LABELS[ch]}",
                             [f"{mv.prediction_fit_percent[ch]:.1f}" for mv in ms]))
    for ch in OUTPUT_NAMES:
        lines.append(row(f"RMS {CHANNEL_LABELS[ch]} [rad/s]", [f"{mv.rms[ch]:.4g}"
                                                                for mv in ms]))
    lines.append(row("cost (3.2) / sample", [f"{mv.cost_per_sample:.4g}" for mv in ms]))
    for kind in ("whiteness", "independence"):
        for ch in OUTPUT_NAMES:
            cells = []
            for mv in ms:
                v = mv.verdicts[ch][kind]
                if len(mv.logs) == 1 and v != "n/a":
                    t = getattr(mv.logs[0].tests[ch], kind)
                    v = f"{v} (p = {t.p_value:.2g})"
                cells.append(v)
            lines.append(row(f"{kind} {CHANNEL_LABELS[ch]}", cells))
    loads = []
    for mv in ms:
        loads.append(", ".join(f"{lv.evaluation.load:.0f}" for lv in mv.logs)
                     + (" (est.)" if mv.logs[0].load_estimated else " (fitted)"))
    lines.append(row("load [Nm]", loads))
    lines.append("")
    if result.horizon:
        lv0 = ms[0].logs[0]
        lines.append(f"{result.horizon}-step fit %: predictions {lv0.prediction.horizon_s:g} s "
                     f"ahead from the model's Kalman filter of the measured speeds (fit %: "
                     f"simulation from the initial state alone)")
    lines.append(f"verdicts: {verdict_rule(result.level)}")
    return "\n".join(lines)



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
                doc = yaml.safe_load(head.decode("utf-8"))
                is_params = isinstance(doc, dict) and "schema" in doc
            except (UnicodeDecodeError, yaml.YAMLError):
                is_params = False
        (params if is_params else logs).append(str(p))
    return params, logs
