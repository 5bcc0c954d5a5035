"""The fit pipeline: ingest -> resample -> filter -> split -> fit -> params document.

Shared by ``drvid fit``, ``drvid fit-batch``, ``drvid validate`` and
``drvid diagnose`` so that every command prepares data and writes parameters
the same way.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, plausibility, rates, watchdog
from .errors import InputError, SolverError, UsageError
from .estimate import (
    Dataset,
    FitOptions,
    FitResult,
    cost_32,
    fit,
    fit_percent,
    split_parameter_info,
)
from .logs import Log, RecordingOptions, read_column_map, read_log
from .models import OUTPUT_NAMES, build_model, reads_through_cog_sensors
from .models.library import COG_PARAMETERS
from .params import SCHEMA, value_entry
from .plant import channel_warning
from .preprocess import Prepared, preprocess, split
from .sensors import sensor_timing
from .vehicle import Vehicle, load_vehicle

#: the model ``drvid fit`` fits unless told otherwise: Model 1 with the transmission
#: sensor filter (3.6), read through cog-wheel sensors whose cogs are estimated, so that
#: a vehicle config that does not state the logs' sensors does not bias the fit
DEFAULT_MODEL = "model1+transmission_sensor_lag+cog_wheel_averaging"

_log = logging.getLogger(__name__)


@dataclass
class Settings:
    """What a fit needs besides the logs (the options of ``drvid fit``)."""

    model: str = DEFAULT_MODEL
    gear: int | None = None
    vehicle: str | None = None
    discretisation: str = "rk4"
    substeps: int | None = None
    split: float = 0.5
    split_time: float | None = None
    rate_hz: float | None = rates.TRUCK_RATE_HZ     # None: from the data (driveline_id.rates)
    filter_hz: float | None = rates.TRUCK_FILTER_HZ  # None: no filter, unless auto_filter
    auto_filter: bool = False          # choose the cutoff from the data (driveline_id.rates)
    fix: dict[str, float] = field(default_factory=dict)
    free: Sequence[str] = ()
    init: dict[str, float] = field(default_factory=dict)
    columns: str | None = None
    max_iter: int = 200
    cog_correction: bool = True
    max_duration: float | None = None    # s: fit only the first part of each log
    max_time: float | None = None        # s: stop the solver after this long
    segments: tuple[int, ...] | None = None   # usable stretches of a whole drive (1-based)
    dbc: str | None = None               # DBC file for raw CAN frames of an MDF4 recording
    j1939: bool = False                  # raw CAN frames of an MDF4 recording are J1939


@dataclass
class PreparedLog:
    """One log, ingested and split."""

    path: str
    sha256: str
    gear: int
    full: Prepared
    estimation: Prepared
    validation: Prepared | None
    warnings: list[str]
    segment: tuple[float, float] | None = None   # the stretch of a whole drive [s]

    @property
    def label(self) -> str:
        """The log's name in messages: the file, and the stretch of a whole drive."""
        if self.segment is None:
            return self.path
        return f"{self.path} [{self.segment[0]:.1f}-{self.segment[1]:.1f} s]"


def prepare_logs(paths: Sequence[str], settings: Settings, vehicle: Vehicle,
                 with_validation: bool = True) -> list[PreparedLog]:
    """Read, validate, resample, filter and split each log, then run the pre-fit gate
    (:mod:`driveline_id.plausibility`: size, speed ratios, excitation, distinct logs)."""
    columns = (read_column_map(settings.columns, vehicle.extra_units, not vehicle.is_truck)
               if settings.columns else None)
    if not settings.model:
        settings.model = default_model(vehicle)
    n_states = build_model(settings.model, gear=vehicle.gears[0], vehicle=vehicle).n_states
    # the largest NLP is the estimation part's fit or the validation part's simulation
    share = (max(settings.split, 1.0 - settings.split)
             if with_validation and settings.split_time is None else 1.0)
    out = []
    for path in paths:
        for log, segment in _logs_of(path, settings, vehicle, columns):
            choose_rates(settings, vehicle, log)
            note = rates.downsampling_warning(log.time, settings.rate_hz)
            if note:
                log.warnings.append(note)
            log = plausibility.limit_log(log, settings.rate_hz, n_states,
                                         settings.max_duration, share)
            prep = preprocess(log, rate_hz=settings.rate_hz, filter_hz=settings.filter_hz,
                              cogs=data_cog_shift(settings, vehicle))
            if with_validation and (settings.split_time is not None or settings.split < 1.0):
                split_time = settings.split_time if segment is None else None
                est, val = split(prep, fraction=settings.split, split_time=split_time)
            else:
                est, val = prep, None
            out.append(PreparedLog(str(path), log.sha256, log.gear, prep, est, val,
                                   list(log.warnings), segment))
            note = channel_warning(str(path), prep.y, vehicle)
            if note:
                out[-1].warnings.append(note)
            _log.info("%s: gear %s, %d samples at %g Hz, %.2f-%.2f s%s; estimation %d, "
                      "validation %d samples", path, log.gear, len(prep), prep.rate_hz,
                      prep.t[0], prep.t[-1],
                      f", cog shift {prep.cog_shift}" if prep.cog_shift else "", len(est),
                      len(val) if val is not None else 0)
    names = {s: getattr(c, "column", s) for s, c in (columns or vehicle.columns).items()}
    plausibility.check_logs(out, vehicle, settings.rate_hz, n_states,
                            gear_option=settings.gear is not None, columns=names,
                            filter_hz=settings.filter_hz)
    return out


def choose_rates(settings: Settings, vehicle: Vehicle, log: Log) -> None:
    """Fill in the grid rate and the filter cutoff from the first log if not given
    (:mod:`driveline_id.rates`: 100 Hz and 6 Hz for trucks, from the data otherwise)."""
    if settings.rate_hz is None:
        settings.rate_hz = rates.grid_rate(vehicle, log.time)
        _log.info("%s: grid rate %g Hz (%s)", log.path, settings.rate_hz,
                  rates.rule_text(vehicle))
    if settings.auto_filter:
        settings.filter_hz = rates.filter_cutoff(vehicle, settings.rate_hz)
        settings.auto_filter = False


def command_line_rates(vehicle: Vehicle, rate_hz: float | None, filter_hz: float | None
                       ) -> tuple[float | None, float | None, bool]:
    """``--rate`` and ``--filter-hz`` as given (None: not given; filter 0: none) ->
    (rate_hz, filter_hz, auto_filter) of :class:`Settings`: a truck's defaults are the
    thesis's 100 Hz and 6 Hz, another plant's come from its first log."""
    if vehicle.is_truck:
        return (rate_hz or rates.TRUCK_RATE_HZ,
                rates.TRUCK_FILTER_HZ if filter_hz is None else (filter_hz or None), False)
    return rate_hz, (filter_hz or None), filter_hz is None


def default_model(vehicle: Vehicle) -> str:
    """The model fitted when none is named: the config's, else :data:`DEFAULT_MODEL`."""
    return vehicle.default_model or DEFAULT_MODEL


def _logs_of(path: str, settings: Settings, vehicle: Vehicle, columns: dict | None
             ) -> list[tuple[Log, tuple[float, float] | None]]:
    """The log of ``path``, or, for a whole drive whose gear changes (and no --gear), the
    usable segments of it (:mod:`driveline_id.segments`), each with its stretch."""
    recording = RecordingOptions(settings.dbc, settings.j1939)
    try:
        return [(read_log(path, vehicle=vehicle, columns=columns, gear=settings.gear,
                          recording=recording), None)]
    except InputError as exc:
        if settings.gear is not None or "the gear changes" not in str(exc):
            raise
    from .drive import read_drive
    from .segments import find_segments

    drive = read_drive(str(path), vehicle, _complete_map(columns, vehicle), recording)
    segs = find_segments(drive, vehicle)
    usable = [s for s in segs if s.usable]
    if usable and settings.segments:
        bad = [k for k in settings.segments if k > len(usable)]
        if bad:
            raise UsageError(f"--segments {bad[0]}: {path} has {len(usable)} usable segment(s) "
                             f"(`drvid segments {path}` numbers them)")
        usable = [usable[k - 1] for k in settings.segments]
    if not usable:
        why = "; ".join(sorted({s.reason for s in segs})) or "no speeds to scan"
        raise InputError(f"{path}: the gear changes and no stretch of the drive is usable for "
                         f"a fit ({why}); `drvid segments {path}` lists the stretches and why "
                         f"each was dropped.")
    return [(drive.to_log(vehicle, t0=s.fit_start, t1=s.fit_end, gear=s.gear),
             (s.fit_start, s.fit_end)) for s in usable]


def _complete_map(columns: dict | None, vehicle: Vehicle) -> dict:
    from .logs import _complete_columns

    return (_complete_columns(columns, "column map") if columns is not None
            else _complete_columns(vehicle.columns, f"vehicle {vehicle.name}"))


def data_cog_shift(settings: Settings, vehicle: Vehicle) -> dict[str, float] | None:
    """Cogs per revolution the speed samples are moved back with before the resampling.

    A model with the cog-wheel reading model (``cog_wheel_averaging``) estimates the
    cogs; its data start from the config's counts (or those given by ``--fix`` or
    ``--init``) and the fit moves them on (:func:`driveline_id.estimate.fit`).
    Otherwise the config's counts, unless ``cog_correction`` is off.
    """
    if reads_through_cog_sensors(settings.model):
        cogs = {k: float(v) for k, v in vehicle.sensor_cogs.items()}
        given = {**settings.init, **settings.fix}
        for out, name in COG_PARAMETERS.items():
            if given.get(name):
                cogs[out] = float(given[name])
        return cogs or None
    return dict(vehicle.sensor_cogs) if settings.cog_correction and vehicle.sensor_cogs \
        else None


def dataset(prep: Prepared) -> Dataset:
    return Dataset.from_prepared(prep)


@dataclass
class Evaluation:
    """A model simulated on data with its parameters fixed (output error)."""

    t: np.ndarray
    y: np.ndarray
    y_hat: np.ndarray
    states: np.ndarray
    state_names: list[str]
    u: np.ndarray
    cost: float
    x0: np.ndarray
    load: float
    i_t: float
    i_f: float

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def cost_per_sample(self) -> float:
        return self.cost / max(1, self.n)

    @property
    def fit_percent(self) -> dict[str, float]:
        return dict(zip(OUTPUT_NAMES, map(float, fit_percent(self.y, self.y_hat)), strict=True))

    @property
    def rms(self) -> dict[str, float]:
        e = self.y - self.y_hat
        return dict(zip(OUTPUT_NAMES, map(float, np.sqrt(np.mean(e * e, axis=0))), strict=True))


def evaluate(model_name: str, values: dict[str, float], ds: Dataset, *, vehicle: Vehicle,
             ratios: dict[str, float] | None = None, estimate_load: bool = False,
             discretisation: str = "rk4") -> Evaluation:
    """Simulate a model with fixed parameters on ``ds``: the initial state (and,
    if ``estimate_load``, the load) re-estimated there, everything else fixed."""
    m = build_model(model_name, gear=ds.gear, vehicle=vehicle,
                    i_t=ratios["i_t"] if ratios else None, i_f=ratios["i_f"] if ratios else None)
    fix = {k: float(v) for k, v in values.items() if k != "l" and k in m.param_names}
    load = float(values.get("l", vehicle.load_from_slope(0.0)))
    opts = FitOptions(discretisation=discretisation, fix=fix, estimate_load=estimate_load,
                      fixed_loads=None if estimate_load else [load], covariance=False)
    try:
        res = fit(model_name, [ds], vehicle=vehicle, options=opts,
                  ratios=[ratios] if ratios else None)
    except SolverError as exc:
        # the fit's advice (--fix, --init) is no help when every parameter is given
        status = str(exc).split(";")[0].removeprefix("estimation failed: ")
        raise SolverError(f"{ds.name}: {model_name} with the given parameter values cannot "
                          f"be simulated on this log ({status}); the values do not describe "
                          f"it: check them, the gear and the vehicle") from None
    d = res.datasets[0]
    return Evaluation(d.t, d.y, res.y_hat[0], res.states[0], m.state_names, d.u,
                      res.cost_per_log[0], res.states[0][0], res.loads[0], m.i_t, m.i_f)


def run_fit(paths: Sequence[str], settings: Settings,
            progress: Callable[[int, float, float], None] | None = None
            ) -> tuple[FitResult, list[PreparedLog], list[Evaluation | None], Vehicle]:
    """Ingest and fit ``paths`` jointly, then evaluate on each log's validation part."""
    veh = load_vehicle(settings.vehicle)
    logs = prepare_logs(paths, settings, veh)
    init = dict(settings.init)
    dog = watchdog.Watchdog(max_time=settings.max_time, progress=progress)
    fix = {**_unseen_parameters(settings.model, logs, veh), **settings.fix}
    opts = FitOptions(discretisation=settings.discretisation, substeps=settings.substeps,
                      fix=fix, free=tuple(settings.free), init=init,
                      max_iter=settings.max_iter, progress=dog, ipopt=dog.ipopt_options())
    vals: list[Evaluation | None] = []
    with dog.guard():                 # Ctrl-C: stop at the next iteration, exit 130
        try:
            res = dog.run(lambda: fit(settings.model, [dataset(lg.estimation) for lg in logs],
                                      vehicle=veh, options=opts))
        except SolverError as exc:
            hint = rates.grid_hint(veh, [lg.full for lg in logs], settings.rate_hz,
                                   settings.filter_hz)
            if hint is None:
                raise
            raise SolverError(f"{str(exc).rstrip('.')}; {hint}") from None
        for d, lg in enumerate(logs):
            if lg.validation is None:
                vals.append(None)
                continue
            vals.append(evaluate(res.model_name, res.values[d], dataset(lg.validation),
                                 vehicle=veh, ratios=res.models[d].ratios,
                                 discretisation=settings.discretisation))
    return res, logs, vals, veh


def _unseen_parameters(model: str, logs: Sequence[PreparedLog], vehicle: Vehicle
                       ) -> dict[str, float]:
    """Parameters of the transmission speed's reading (its sensor lag, its cogs) that no
    log can determine because none has a transmission speed: held at the vehicle's
    values, with a warning on each log."""
    if any(np.isfinite(lg.full.y[:, 1]).any() for lg in logs):
        return {}
    m = build_model(model, gear=logs[0].gear, vehicle=vehicle)
    held = {}
    if "alpha" in m.param_names:
        held["alpha"] = float(vehicle.physical.get("alpha", 0.1))
    cogs = COG_PARAMETERS.get("transmission_speed")
    if cogs in m.param_names and vehicle.sensor_cogs.get("transmission_speed"):
        held[cogs] = float(vehicle.sensor_cogs["transmission_speed"])
    if held:
        note = ("no log has a transmission speed: " + ", ".join(
            f"{k} held at {v:g}" for k, v in held.items()) + " (the vehicle's), as the data "
            "cannot tell them")
        for lg in logs:
            lg.warnings.append(note)
    return held


#: relative standard deviation above which a parameter is poorly determined (thesis 3.4.5)
POORLY_DETERMINED_TEXT = "poorly determined (relative std > 20 %)"


def _flags(value: float, std: float, fixed: bool, at_bound: bool) -> str:
    """The notes of one parameter row: at a bound of the search, poorly determined."""
    if fixed:
        return ""
    out = []
    if at_bound:
        out.append("at bound")
    if not (abs(value) > 0 and np.isfinite(std) and std <= 0.2 * abs(value)):
        out.append(POORLY_DETERMINED_TEXT)
    return "; ".join(out)


def _figures(y, y_hat, i_t, i_f) -> dict:
    c = cost_32(y, y_hat, i_t, i_f)
    fp = fit_percent(y, y_hat)
    return {"cost": c, "cost_per_sample": c / max(1, len(y)),
            "nrmse_fit_percent": dict(zip(OUTPUT_NAMES, map(float, fp), strict=True))}


def params_document(res: FitResult, logs: Sequence[PreparedLog], vals: Sequence[Evaluation | None],
                    vehicle: Vehicle, settings: Settings) -> dict:
    """The params YAML (docs/file-formats.md) as a dict."""
    import casadi

    m0 = res.models[0]
    at_bound = set(res.at_bound())
    trials = [_trial_entry(res, logs[d], vals[d], vehicle, d) for d in range(len(logs))]
    names = [n for n in m0.param_names if n != "l"]
    doc = {
        "schema": SCHEMA,
        "model": m0.base,
        "effects": list(m0.effects),
        "vehicle": vehicle.source if Path(vehicle.source).suffix else vehicle.name,
        "gear": logs[0].gear,
        "ratios": m0.ratios,
        "parameters": {n: _parameter_entry(res, at_bound, 0, n) for n in names},
        "load": trials[0]["load"],
        **({"road_slope_percent": trials[0]["road_slope_percent"]} if vehicle.is_truck
           else {"plant": _plant_entry(vehicle)}),
        "initial_state": trials[0]["initial_state"],
        "fit": trials[0]["fit"],
    }
    if res.split_names:
        doc["physical"] = _physical_entries(res, at_bound)
    if len(logs) > 1:
        doc["trials"] = trials
        est = [t["fit"]["estimation"]["cost"] for t in trials]
        doc["fit_total"] = {"estimation_cost": float(sum(est))}
    free = [n for n in res.free_names]
    doc["correlation"] = {"names": free, "matrix": np.round(res.correlation, 4)}
    doc["flagged"] = sorted(res.flagged())
    doc["data"] = _data_entry(res, logs, settings)
    doc["solver"] = _solver_entry(res)
    timing = sensor_timing(res, vehicle)
    if timing:
        doc["sensors"] = timing
    doc["software"] = {"drvid": __version__, "casadi": casadi.__version__}
    return doc


def _parameter_entry(res: FitResult, at_bound: set[str], d: int, name: str) -> dict:
    """The ``parameters:`` row of lumped parameter ``name`` of log ``d``: value, std, flags."""
    spec = res.models[0].spec(name)
    v = res.values[d][name]
    s = res.std[d].get(name, 0.0)
    fixed = name in res.fixed_names
    # each row's flags from its own figures (a lumped value of well-determined parts
    # is not flagged for a poorly determined split of it)
    flags = _flags(v, s, fixed, name in at_bound)
    return value_entry(v, s, unit=spec.unit, description=spec.description, fixed=fixed,
                       **({"flag": flags} if flags else {}))


def _trial_entry(res: FitResult, lg: PreparedLog, val: Evaluation | None, vehicle: Vehicle,
                 d: int) -> dict:
    """One log's part of the document: file, gear, load (and slope), state, fit figures."""
    m = res.models[d]
    load = res.loads[d]
    tr = {
        "file": lg.path, "gear": lg.gear, "ratios": m.ratios,
        "load": value_entry(load, res.load_std[d], unit="Nm"),
        **({"road_slope_percent": vehicle.slope_from_load(load),
            "road_slope_std_percent": vehicle.slope_std_from_load_std(load,
                                                                      res.load_std[d])}
           if vehicle.is_truck else {}),
        "initial_state": {"names": m.state_names, "values": res.states[d][0]},
        "fit": {"estimation": _figures(res.datasets[d].y, res.y_hat[d], m.i_t, m.i_f)},
    }
    if lg.segment is not None:
        # a stretch of a whole drive: where it is and its gear's lumped parameters
        tr["segment"] = [float(lg.segment[0]), float(lg.segment[1])]
        tr["lumped"] = {n: float(res.values[d][n]) for n in m.param_names if n != "l"}
    if val is not None:
        tr["fit"]["validation"] = _figures(val.y, val.y_hat, val.i_t, val.i_f)
        tr["validation_initial_state"] = val.x0
    return tr


def _physical_entries(res: FitResult, at_bound: set[str]) -> dict:
    """The ``physical:`` rows: the free physical parameters a lumped one was split into."""
    phys = {}
    for n in res.free_names:
        if any(n in parts for parts in res.split_names.values()):
            unit, desc = split_parameter_info(n)
            flags = _flags(res.theta[n], res.theta_std[n], False, n in at_bound)
            phys[n] = value_entry(res.theta[n], res.theta_std[n], unit=unit,
                                  description=desc, **({"flag": flags} if flags else {}))
    return phys


def _data_entry(res: FitResult, logs: Sequence[PreparedLog], settings: Settings) -> dict:
    """The ``data:`` section: the logs (files, hashes, stretches) and how they were prepared."""
    return {
        "files": [lg.path for lg in logs], "sha256": [lg.sha256 for lg in logs],
        **({"segments": [list(lg.segment) if lg.segment else None for lg in logs]}
           if any(lg.segment for lg in logs) else {}),
        "split": settings.split, "split_time": settings.split_time,
        "resample_hz": settings.rate_hz, "filter_hz": settings.filter_hz,
        "columns": settings.columns,
        "cog_correction": bool(res.datasets[0].cog_shift),
        "cog_shift": _cog_shift_entry(res.datasets[0].cog_shift),
        # the speeds each log has (a recording may lack one; (3.2) drops its term)
        "speeds_used": [[n for n, ok in zip(OUTPUT_NAMES, np.isfinite(lg.full.y).any(axis=0),
                                           strict=True) if ok] for lg in logs],
        **({"dbc": settings.dbc} if settings.dbc else {}),
        **({"j1939": True} if settings.j1939 else {}),
    }


def _solver_entry(res: FitResult) -> dict:
    """The ``solver:`` section: method, status, iterations and timings [s] of the fit."""
    return {
        "method": "multiple_shooting", "discretisation": res.discretisation,
        "substeps": res.substeps, "status": res.status, "iterations": res.iterations,
        "build_s": round(res.build_s, 3), "solve_s": round(res.solve_s, 3),
        "wall_s": round(res.wall_s, 3), "uncertainty": "gauss_newton",
        "autocorrelation_factor": round(res.autocorrelation_factor, 2),
    }


def _plant_entry(vehicle: Vehicle) -> dict:
    """What a params file of a plant that is no truck says about it (kind, input scale)."""
    return {"kind": vehicle.kind, "torque_scale": vehicle.torque_scale,
            "torque_scale_unit": f"Nm/{vehicle.torque_input_unit}",
            "input_unit": vehicle.torque_input_unit}


def _cog_shift_entry(cogs: dict[str, float] | None) -> dict[str, float] | None:
    return {k: round(float(v), 4) for k, v in cogs.items()} if cogs else None


def parse_assignments(items: Sequence[str], option: str) -> dict[str, float]:
    """``NAME=VALUE`` strings -> dict, with a clear error naming the bad item."""
    out = {}
    for it in items:
        if "=" not in it:
            raise UsageError(f"{option} {it!r}: expected NAME=VALUE, e.g. {option} k_c=15000")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise UsageError(f"{option} {it!r}: {v!r} is not a number") from None
    return out
