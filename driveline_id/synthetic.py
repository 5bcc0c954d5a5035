"""Synthetic drives and a synthetic logger: seeded logs that look like the thesis trials.

:func:`synthesize` drives a model from the library with an accelerator profile of
repeated press/release steps (the step-input experiments of thesis section 3.3),
measures the speeds with simulated inductive cog-wheel sensors and samples the
signals at non-equidistant logging instants (section 3.2). Everything random
comes from one seed, so a log can be regenerated exactly; :func:`write_truth`
writes the true parameters in the ``drvid.params/1`` form (docs/file-formats.md)
with a ``synthetic:`` section that records the seed and every setting.

Drive
-----
* **Accelerator profile.** The fuel torque M_m [Nm] starts at the stationary
  value of the initial wheel speed and holds it for ``initial_hold`` s. Then the
  driver alternately presses and releases the pedal; each level lasts a time
  drawn uniformly from ``step_interval`` (1.5-4 s). The driver keeps the wheel
  speed inside a band ``speed_band`` (factors on the initial speed, 0.7-1.4):
  for a press a target speed is drawn uniformly between the initial speed and
  the top of the band, for a release between the bottom of the band and the
  initial speed, and the level is the torque that takes a rigid model of the
  truck (all inertias lumped, the stationary torque balance of the model) to
  the target at the end of the step. Each level differs from the previous one
  by at least ``min_step`` Nm in the direction of the step and stays within
  0 (pedal released, no fuel) and the vehicle's ``limits.u_max``. On a steep
  road the release levels therefore stay high enough to hold the truck
  uphill: the band, not the pedal, decides.
* **Step instants and ramps.** A step happens at an instant drawn in
  continuous time, so it falls between logging instants (which lie on a 1 ms
  clock). After a step M_m ramps linearly to the new level in a ramp time drawn
  uniformly from ``ramp_time`` (0.2-0.4 s): the rate limit of the fuel
  injection control.
* **Friction.** The engine friction torque is a smooth function of the engine
  speed, the polynomial ``M_fr:m = f0 + f1 omega_m + f2 omega_m^2 + ...`` with
  ``friction = (f0, f1, ...)``, by default ``(60.0, 0.25)``: 60 Nm plus
  0.25 Nm s/rad times the engine speed [rad/s] (90 Nm at 120 rad/s, 1150 rpm).
* **Simulation.** The model is driven by ``u = M_m - M_fr:m``. Because M_fr:m
  depends on the simulated engine speed, the input is found as the fixed point
  of ``u = M_m - M_fr:m(omega_m(u))``, each evaluation a
  :func:`~driveline_id.simulate.simulate` run (RK4 on a ``fine_rate`` grid,
  1 kHz), accelerated by Anderson mixing and started from the rigid model's
  speed; it stops when the input changes by less than ``FIXED_POINT_TOL`` Nm.
  The simulation starts at the model's stationary point for the initial wheel
  speed and the load ``Vehicle.load_from_slope(slope_percent)`` (a load ``l`` in
  ``values`` overrides the slope).

Sensors
-------
Each speed is measured by an inductive sensor on a cog wheel with ``cogs``
cogs per revolution (engine flywheel 120, transmission output shaft 40 - fewer
cogs, so a lower bandwidth, thesis section 3.2 -, driven wheel 100). The shaft
angle is the trapezoidal integral of the simulated speed on the fine grid,
interpolated in between by a cubic Hermite polynomial (angle and speed at the
grid points), so a constant speed and a constant acceleration are reproduced
exactly. A cog passes when the angle crosses ``phase + n 2 pi / cogs`` (the
phase drawn at random per sensor); the passage times are found for all cogs
at once (``np.searchsorted`` on the angle and Newton steps on the Hermite
cubic). The measured speed at an instant t is the mean speed over the last
complete cog interval before t::

    omega_meas(t) = (2 pi / cogs) / (T_n - T_{n-1}),   T_n = last passage <= t

It is exact for a constant speed, and for a ramp it equals the true speed at
the middle of the last interval: it lags the last passage by half a cog
interval, and the logging instant, on average, by one interval. Before the
start the shafts are taken to have turned at their initial (stationary) speed.
Shaft speeds must stay positive (a cog sensor sees no direction); a drive that
stops is an error.

The transmission sensor measures the transmission output shaft: theta_m / i_t
in Model 1 (stiff clutch), theta_t in Models 2 and 3. If the model has the
effect ``transmission_sensor_lag``, the transmission signal also passes the
first-order filter 1 / (1 + alpha s) of (3.6). The filter state is simulated
as part of the model (its output y_t is the filtered *true* shaft speed), but
the logged signal is made the way a sensor would make it: the cog measurement
of the *unfiltered* shaft, evaluated at every point of the fine grid, is
filtered there by the exact discretisation of 1 / (1 + alpha s) for a signal
held over each fine step (``y_{n+1} = a y_n + (1 - a) c_n``, ``a =
exp(-h / alpha)``), starting at the stationary speed.

After that each logged speed gets Gaussian noise of ``noise_std`` rad/s and is
rounded to a multiple of ``quantum`` rad/s (no rounding if 0).

Logger
------
Logging instants start at 0 s; the intervals are drawn uniformly from whole
milliseconds in ``log_interval`` (0.05-0.11 s, the "Truck-view" sampling of
section 3.2), the last instant is at most ``duration``. Each row carries the
values current at its instant: the last cog measurement of each speed, the
fuel torque M_m and the friction torque M_fr:m at that instant, and the gear.
Times are written to 1 ms, speeds to 1e-4 rad/s, torques to 0.01 Nm.

Random streams
--------------
``numpy.random.SeedSequence(seed)`` is split into independent streams for the
logging instants, the accelerator profile, the cog phases and the noise of each
speed, so a shorter drive with the same seed has the logging instants, pedal
steps and noise of the start of a longer one.

Examples
--------
>>> log, truth = synthesize(DriveSpec(gear=1, duration=10.0, seed=3))  # doctest: +SKIP
>>> list(log.columns)                                                 # doctest: +SKIP
['time', 'engine_speed', 'transmission_speed', 'wheel_speed', 'engine_torque',
 'friction_torque', 'gear']
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from . import __version__
from .atomic import atomic_write
from .errors import InputError, SolverError
from .models import DrivelineModel, build_model
from .simulate import simulate
from .synthetic_profile import _friction, _profile, _Rigid, _rigid_model, fuel_torque
from .synthetic_sensors import SPEED_DECIMALS as SPEED_DECIMALS
from .synthetic_sensors import (
    TIME_DECIMALS,
    TORQUE_DECIMALS,
    SensorSpec,
    _engine_sensor,
    _log_times,
    _logged,
    _measure,
    _transmission_sensor,
    _wheel_sensor,
    cog_passage_times,
    cog_speed,
    first_order_filter,
    shaft_angle,
)
from .vehicle import Vehicle, load_vehicle

#: engine speed [rad/s] that sets the default initial wheel speed of a gear (~1150 rpm)
DEFAULT_ENGINE_SPEED = 120.0
#: the fixed-point iteration for u = M_m - M_fr:m stops below this change [Nm]
#: (a thousandth of the 0.01 Nm resolution of the logged torques)
FIXED_POINT_TOL = 1e-5
#: at most this many simulations in the fixed-point iteration
FIXED_POINT_MAXIT = 40
#: columns of a synthetic log (docs/log-format.md)
LOG_COLUMNS = ("time", "engine_speed", "transmission_speed", "wheel_speed",
               "engine_torque", "friction_torque", "gear")


@dataclass
class DriveSpec:
    """A synthetic drive: model, gear, road, accelerator profile, sensors, logger.

    Attributes
    ----------
    model
        Model name, ``base+effect+...`` (docs/models.md).
    gear
        Engaged gear of the vehicle.
    slope_percent
        Road slope [%]; the load is ``Vehicle.load_from_slope(slope_percent)``.
    duration
        Length of the log [s].
    seed
        Seed of every random choice.
    values
        True lumped parameter values that differ from the vehicle's defaults,
        e.g. ``{"alpha": 0.12}``; a value for ``l`` [Nm] overrides the slope.
    initial_wheel_speed
        Wheel speed at the start [rad/s]; default ``DEFAULT_ENGINE_SPEED / i``.
    engine_sensor, transmission_sensor, wheel_sensor
        The three speed sensors (defaults 120, 40 and 100 cogs).
    log_interval
        Range of the logging intervals [s], drawn in whole milliseconds.
    step_interval
        Range of the time between accelerator steps [s].
    ramp_time
        Range of the time M_m takes to ramp to a new level [s].
    initial_hold
        Range of the time the initial stationary torque is held [s].
    speed_band
        Band of wheel speeds the driver keeps, as factors on the initial speed.
    min_step
        Smallest change of M_m at a step [Nm].
    friction
        Coefficients (f0, f1, ...) of M_fr:m = f0 + f1 omega_m + ... [Nm, Nm s/rad, ...].
    fine_rate
        Rate of the simulation grid [Hz].
    """

    model: str = "model1"
    gear: int = 1
    slope_percent: float = 0.0
    duration: float = 60.0
    seed: int = 0
    values: dict | None = None
    initial_wheel_speed: float | None = None
    engine_sensor: SensorSpec = field(default_factory=_engine_sensor)
    transmission_sensor: SensorSpec = field(default_factory=_transmission_sensor)
    wheel_sensor: SensorSpec = field(default_factory=_wheel_sensor)
    log_interval: tuple[float, float] = (0.05, 0.11)
    step_interval: tuple[float, float] = (1.5, 4.0)
    ramp_time: tuple[float, float] = (0.2, 0.4)
    initial_hold: tuple[float, float] = (1.0, 2.0)
    speed_band: tuple[float, float] = (0.7, 1.4)
    min_step: float = 100.0
    friction: tuple[float, ...] = (60.0, 0.25)
    fine_rate: float = 1000.0


# --------------------------------------------------------------------------------------
# simulation with speed-dependent friction
# --------------------------------------------------------------------------------------
def _solve_input(model: DrivelineModel, p: np.ndarray, t: np.ndarray, M: np.ndarray,
                 x0: np.ndarray, friction: tuple[float, ...], u_guess: np.ndarray):
    """Fixed point u = M_m - M_fr:m(omega_m(u)) by Anderson-accelerated iteration."""
    im = model.state_names.index("theta_m_dot")

    def G(u):
        tr = simulate(model, p, t, u, x0, method="rk4")
        return M - _friction(friction, tr.x[:, im]), tr

    depth = 5
    u = u_guess
    g, tr = G(u)
    dG: list[np.ndarray] = []
    dF: list[np.ndarray] = []
    f_old = g_old = None
    for _ in range(FIXED_POINT_MAXIT):
        f = g - u
        if np.max(np.abs(f)) < FIXED_POINT_TOL:
            return u, tr
        if f_old is not None:
            dF.append(f - f_old)
            dG.append(g - g_old)
            if len(dF) > depth:
                dF.pop(0)
                dG.pop(0)
        f_old, g_old = f, g
        if dF:
            Fm = np.column_stack(dF)
            gamma = np.linalg.lstsq(Fm, f, rcond=None)[0]
            u = g - np.column_stack(dG) @ gamma
        else:
            u = g
        g, tr = G(u)
    raise SolverError(f"synthetic drive: the engine friction feedback did not converge in "
                      f"{FIXED_POINT_MAXIT} simulations of {model.name}")


# --------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------
def _check_spec(spec: DriveSpec) -> None:
    def rng_ok(name: str, r: tuple[float, float], positive: bool = True) -> None:
        if len(r) != 2 or not (r[0] <= r[1]) or (positive and r[0] <= 0):
            raise InputError(f"synthetic drive: {name} must be a range (low, high) with "
                             f"0 < low <= high, got {r!r}")

    if not (spec.duration > 0 and math.isfinite(spec.duration)):
        raise InputError(f"synthetic drive: duration must be > 0 s, got {spec.duration!r}")
    for name in ("log_interval", "step_interval", "ramp_time", "initial_hold", "speed_band"):
        rng_ok(name, tuple(getattr(spec, name)))
    lo_ms, hi_ms = (round(1000 * v, 9) for v in spec.log_interval)
    if math.floor(hi_ms) < math.ceil(lo_ms):
        raise InputError("synthetic drive: log_interval must contain a whole millisecond")
    if spec.ramp_time[1] >= spec.step_interval[0]:
        raise InputError("synthetic drive: ramp_time must be shorter than step_interval")
    if not spec.speed_band[0] < 1.0 < spec.speed_band[1]:
        raise InputError("synthetic drive: speed_band must contain 1 (the initial speed)")
    for name in ("engine_sensor", "transmission_sensor", "wheel_sensor"):
        s = getattr(spec, name)
        if int(s.cogs) != s.cogs or s.cogs < 1 or s.noise_std < 0 or s.quantum < 0:
            raise InputError(f"synthetic drive: {name} needs cogs >= 1, noise_std >= 0 and "
                             f"quantum >= 0, got {s!r}")
    if spec.fine_rate < 100:
        raise InputError(f"synthetic drive: fine_rate must be >= 100 Hz, got {spec.fine_rate}")
    if not spec.friction:
        raise InputError("synthetic drive: friction needs at least one coefficient")


def simulate_drive(spec: DriveSpec, vehicle: Vehicle | str | None = None) -> _Run:
    """Simulate a drive on the fine grid (the sensors read it later, :class:`_Run`).

    Parameters
    ----------
    spec
        The drive (model, gear, road, profile, sensors, logger, seed).
    vehicle
        Vehicle config, its name or path (default vehicle if None).

    Returns
    -------
    _Run
        The shaft speeds on the fine grid, the sensors, the accelerator profile
        and the truth (``drvid.params/1`` form plus a ``synthetic`` section, see
        :func:`write_truth`); its methods read the sensors at any instants.

    Raises
    ------
    ModelError
        Unknown model, effect or parameter name.
    InputError
        A setting out of range, or a drive that stops.
    SolverError
        The simulation diverged or the friction feedback did not converge.
    """
    _check_spec(spec)
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    gear = veh.check_gear(spec.gear)
    model = build_model(spec.model, gear=gear, vehicle=veh)
    p, load, slope = _true_parameters(spec, model, veh)
    ratio = model.i_t * model.i_f
    w0 = (float(spec.initial_wheel_speed) if spec.initial_wheel_speed is not None
          else DEFAULT_ENGINE_SPEED / ratio)
    if not w0 > 0:
        raise InputError(f"synthetic drive: initial_wheel_speed must be > 0, got {w0}")

    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(int(spec.seed)).spawn(6)]
    rng_log, rng_profile, rng_phase = streams[:3]
    rng_noise = dict(zip(("engine_speed", "transmission_speed", "wheel_speed"), streams[3:],
                         strict=True))

    t_log = _log_times(spec, rng_log)
    if len(t_log) < 2:
        raise InputError(f"synthetic drive: a duration of {spec.duration:g} s is shorter than "
                         f"one logging interval ({spec.log_interval[1]:g} s)")
    duration = float(t_log[-1])
    rigid, x0, M0 = _rigid_model(model, p, w0, load, spec.friction)
    u_max = veh.limits["u_max"]
    if not 0.0 <= M0 <= u_max:
        raise InputError(
            f"synthetic drive: holding {w0:.3g} rad/s wheel speed in gear {gear} on a "
            f"{slope:g} % slope takes a fuel torque of {M0:.0f} Nm, outside 0-{u_max:g} Nm "
            f"(pedal released to the vehicle's limits.u_max); choose another initial speed, "
            f"gear or slope")
    profile = _profile(spec, rigid, w0, M0, u_max, duration, rng_profile)
    t, h, shafts = _shaft_speeds(spec, model, p, x0, rigid, w0, M0, profile, duration)

    sensors = {"engine_speed": spec.engine_sensor,
               "transmission_speed": spec.transmission_sensor,
               "wheel_speed": spec.wheel_sensor}
    phases = {k: float(rng_phase.uniform(0.0, 2.0 * math.pi / s.cogs))
              for k, s in sensors.items()}
    ch = model.chain
    lagged = any(f.output == "transmission_speed" for f in ch.sensors)
    alpha = float(p[model.param_names.index(ch.sensors[0].alpha)]) if lagged else 0.0
    truth = _truth(spec, veh, model, p, load, slope, x0, w0, M0, profile, lagged)
    return _Run(spec, t, h, shafts, sensors, phases, alpha, profile, M0, rng_noise, t_log,
                truth)


def _true_parameters(spec: DriveSpec, model: DrivelineModel, veh: Vehicle
                     ) -> tuple[np.ndarray, float, float]:
    """The model's true parameter vector, its load l [Nm] and the road slope [%].

    A load ``l`` in ``spec.values`` sets the slope; otherwise the slope sets the load.
    """
    values = dict(spec.values or {})
    p = model.parameter_vector(values)
    for name, v in zip(model.param_names, p, strict=True):
        if not math.isfinite(v):
            raise InputError(f"synthetic drive: parameter {name} must be finite, got {v}")
        if model.spec(name).positive and v <= 0 and name not in ("alpha_b",):
            raise InputError(f"synthetic drive: parameter {name} must be > 0, got {v}")
    if "l" in values:
        load = float(values["l"])
        slope = veh.slope_from_load(load)
    else:
        slope = float(spec.slope_percent)
        load = veh.load_from_slope(slope)
    p[-1] = load
    return p, load, slope


def _shaft_speeds(spec: DriveSpec, model: DrivelineModel, p: np.ndarray, x0: np.ndarray,
                  rigid: _Rigid, w0: float, M0: float, profile: dict, duration: float
                  ) -> tuple[np.ndarray, float, dict[str, np.ndarray]]:
    """Simulate the drive on the fine grid: (grid [s], step [s], measured shaft -> speed).

    Raises
    ------
    InputError
        A shaft speed reaches zero (a cog sensor sees no direction).
    """
    h = 1.0 / spec.fine_rate
    n = int(math.ceil(duration / h - 1e-9))
    t = np.arange(n + 1) * h
    M = fuel_torque(profile, M0, t)
    # start the iteration from the rigid model's engine speed
    w_rigid = first_order_filter((M - rigid.m0) / rigid.m1, h, 1.0 / rigid.rate, w0)
    u_guess = M - _friction(spec.friction, rigid.r * w_rigid)
    _, tr = _solve_input(model, p, t, M, x0, spec.friction, u_guess)

    names = model.state_names
    ch = model.chain
    index = {j.key: names.index(j.speed_state) for j in ch.inertias}
    shafts = {o.name: tr.x[:, index[o.inertia]] * o.factor for o in ch.outputs}
    for name, w in shafts.items():
        if np.min(w) <= 0:
            k = int(np.argmax(w <= 0))
            raise InputError(f"synthetic drive: the {name.replace('_', ' ')} reaches zero at "
                             f"t = {t[k]:.2f} s; raise the initial speed or narrow the speed band")
    return t, h, shafts


@dataclass
class _Run:
    """A simulated drive on the fine grid, before it is read by sensors and a logger."""

    spec: DriveSpec
    t: np.ndarray
    h: float
    shafts: dict[str, np.ndarray]
    sensors: dict[str, SensorSpec]
    phases: dict[str, float]
    alpha: float                      # transmission sensor lag [s], 0 for none
    profile: dict
    M0: float
    rng_noise: dict[str, np.random.Generator]
    t_log: np.ndarray
    truth: dict[str, Any]

    def reading(self, name: str, at: np.ndarray) -> np.ndarray:
        """The speed sensor ``name``'s readings at the instants ``at`` (without noise)."""
        s, t, w = self.sensors[name], self.t, self.shafts[name]
        if name == "transmission_speed" and self.alpha > 0:
            c = _measure(t, w, s.cogs, self.phases[name], t, self.h)
            return np.interp(at, t, first_order_filter(c, self.h, self.alpha, w[0]))
        return _measure(t, w, s.cogs, self.phases[name], at, self.h)

    def logged(self, name: str, at: np.ndarray) -> np.ndarray:
        """Readings with the sensor's noise and quantisation."""
        return _logged(self.reading(name, at), self.sensors[name], self.rng_noise[name])

    def engine_torque(self, at: np.ndarray) -> np.ndarray:
        return fuel_torque(self.profile, self.M0, at)

    def friction_torque(self, at: np.ndarray) -> np.ndarray:
        return _friction(self.spec.friction, np.interp(at, self.t, self.shafts["engine_speed"]))


def synthesize(spec: DriveSpec, vehicle: Vehicle | str | None = None
               ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Simulate a drive and log it like the thesis trials.

    Parameters
    ----------
    spec
        The drive (model, gear, road, profile, sensors, logger, seed).
    vehicle
        The vehicle (default: the bundled default vehicle).

    Returns
    -------
    log : pandas.DataFrame
        Columns ``time`` [s], ``engine_speed``, ``transmission_speed``,
        ``wheel_speed`` [rad/s], ``engine_torque``, ``friction_torque`` [Nm],
        ``gear`` (docs/log-format.md), one row per logging instant.
    truth : dict
        The true model in ``drvid.params/1`` form plus a ``synthetic`` section
        (see :func:`write_truth`).

    Raises
    ------
    ModelError, InputError, SolverError
        As :func:`simulate_drive`.
    """
    run = simulate_drive(spec, vehicle)
    t_log = run.t_log
    log = pd.DataFrame({
        "time": np.round(t_log, TIME_DECIMALS),
        **{name: run.logged(name, t_log) for name in run.sensors},
        "engine_torque": np.round(run.engine_torque(t_log), TORQUE_DECIMALS),
        "friction_torque": np.round(run.friction_torque(t_log), TORQUE_DECIMALS),
        "gear": np.full(len(t_log), spec.gear, dtype=np.int64),
    })
    return log, run.truth


def _truth(spec: DriveSpec, veh: Vehicle, model: DrivelineModel, p: np.ndarray, load: float,
           slope: float, x0: np.ndarray, w0: float, M0: float, profile: dict,
           lagged: bool) -> dict[str, Any]:
    params = {}
    for name, v in zip(model.param_names, p, strict=True):
        if name == "l":
            continue
        s = model.spec(name)
        params[name] = {"value": float(v), "unit": s.unit, "fixed": bool(s.fixed_by_default)}

    def sensor(s: SensorSpec, what: str) -> dict[str, Any]:
        d = {k: (int(v) if k == "cogs" else float(v)) for k, v in asdict(s).items()}
        d["measures"] = what
        return d

    trans_shaft = ("theta_m / i_t (transmission output shaft)" if model.base == "model1"
                   else "theta_t (transmission output shaft)")
    return {
        "schema": "drvid.params/1",
        "model": model.base,
        "effects": list(model.effects),
        "vehicle": veh.source,
        "gear": int(spec.gear),
        "ratios": {"i_t": float(model.i_t), "i_f": float(model.i_f)},
        "parameters": params,
        "load": {"value": float(load), "unit": "Nm"},
        "road_slope_percent": float(slope),
        "initial_state": {"names": list(model.state_names), "values": [float(v) for v in x0]},
        "software": {"drvid": __version__},
        "synthetic": {
            "seed": int(spec.seed),
            "duration_s": float(spec.duration),
            "initial_wheel_speed": float(w0),
            "initial_fuel_torque": float(M0),
            "simulation": {"method": "rk4", "rate_hz": float(spec.fine_rate),
                           "input": "u = engine_torque - friction_torque, fixed point with "
                                    "the simulated engine speed",
                           "start": "stationary point of the initial wheel speed and load"},
            "friction": {"formula": "M_fr:m = sum_k f_k omega_m^k",
                         "coefficients": [float(c) for c in spec.friction],
                         "units": "Nm, Nm s/rad, Nm s^2/rad^2, ..."},
            "sensors": {
                "engine": sensor(spec.engine_sensor, "theta_m (flywheel)"),
                "transmission": sensor(spec.transmission_sensor, trans_shaft),
                "wheel": sensor(spec.wheel_sensor, "theta_w (driven wheel)"),
                "cog_measurement": "mean speed over the last complete cog interval",
                "transmission_filter": ("1/(1 + alpha s) applied to the cog signal at the "
                                        "simulation rate" if lagged else "none"),
                "units": "noise_std and quantum in rad/s",
            },
            "logger": {"interval_s": [float(v) for v in spec.log_interval], "clock_s": 0.001},
            "accelerator": {
                "step_interval_s": [float(v) for v in spec.step_interval],
                "ramp_time_s": [float(v) for v in spec.ramp_time],
                "initial_hold_s": [float(v) for v in spec.initial_hold],
                "speed_band": [float(v) for v in spec.speed_band],
                "min_step_Nm": float(spec.min_step),
                "steps": {"time_s": [float(v) for v in profile["time"]],
                          "level_Nm": [float(v) for v in profile["level"]],
                          "ramp_s": [float(v) for v in profile["ramp"]]},
            },
        },
    }


def truth_yaml(truth: dict[str, Any]) -> str:
    """The YAML text :func:`write_truth` writes."""
    return ("# True parameters of a synthetic drive (drvid simulate); the synthetic: section\n"
            "# holds the seed and the settings that regenerate the log.\n"
            + yaml.safe_dump(truth, sort_keys=False, default_flow_style=None, width=100))


def write_truth(path: str | os.PathLike[str], truth: dict[str, Any]) -> None:
    """Write the truth of a synthetic drive as YAML, atomically.

    The file is a ``drvid.params/1`` parameter file (schema, model, effects,
    vehicle, gear, ratios, parameters ``{name: {value, unit, fixed}}``, load,
    road_slope_percent, initial_state) that the commands consuming params
    files accept, plus a ``synthetic:`` section with the seed and the sensor,
    logger, accelerator and friction settings.
    """
    text = truth_yaml(truth)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def write_log(path: str | os.PathLike[str], log: pd.DataFrame) -> None:
    """Write a log as CSV (``.csv``) or Parquet (``.parquet``), atomically."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        atomic_write(path, lambda tmp: log.to_csv(tmp, index=False, lineterminator="\n"))
    elif suffix == ".parquet":
        atomic_write(path, lambda tmp: log.to_parquet(tmp, index=False))
    else:
        raise InputError(f"{path}: a log is written as .csv or .parquet, "
                         f"not {suffix or 'a name without suffix'!r}")


__all__ = [
    "DriveSpec", "SensorSpec", "synthesize", "write_truth", "write_log", "truth_yaml",
    "atomic_write", "cog_speed", "cog_passage_times", "shaft_angle", "first_order_filter",
    "fuel_torque", "DEFAULT_ENGINE_SPEED", "LOG_COLUMNS",
]
