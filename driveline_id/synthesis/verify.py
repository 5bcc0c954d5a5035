"""Sampled controllers in closed loop with a (diagnosed) plant: sample and hold.

The plant is a drvid model's own right-hand side (``Plant.model.f``, with the
effects of its params file: backlash, nonlinear clutch, air drag, ...),
integrated with fixed-step RK4 between the samples. Each sample the controller
reads the measured speed (through the sensor filter (3.6) when the plant has a
sensor lag), computes the torque request, saturates it to the vehicle's limits,
rounds it to the torque resolution and holds it over the next interval
(:class:`~.discrete.DiscreteController`).

The figures are those of the continuous design (:func:`.speed.step_figures`,
:func:`.gearshift.shift_figures`), computed the same way for every run, so that
the nominal design (continuous controller on the nominal plant), the sampled
controller on the nominal plant and the sampled controller on the diagnosed plant
are compared like with like. All speeds rad/s, torques Nm, time s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from driveline_id.errors import SolverError

from .closedloop import Plant, Trajectory, params_for_gear, transmission_split
from .discrete import DiscreteController

#: seconds the speed loop runs at the initial reference before t = 0, so that every run
#: starts from its own closed-loop stationary state (or limit cycle)
SETTLE_S = 3.0
#: window [s] before the load impulse over which the residual oscillation is taken
RESIDUAL_WINDOW_S = 2.0


@dataclass
class SampledRun:
    """One closed-loop run and its figures."""

    trajectory: Trajectory
    figures: dict
    description: str


def _interval_map(plant: Plant, m: int, h: float) -> ca.Function:
    """CasADi map of ``m`` RK4 substeps of ``h`` [s]: ``(x, W) -> X`` with ``W`` rows
    (u, l) per substep and ``X`` the state after each substep."""
    mod = plant.model
    x = ca.SX.sym("x", mod.n_states)
    w = ca.SX.sym("w", 2)
    p = ca.vertcat(*[ca.DM(v) for v in plant.p[:-1]], w[1])

    def f(xx):
        return mod.f(xx, w[0], p)

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    step = ca.Function("step", [x, w], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return step.mapaccum("interval", m)


def _outputs(plant: Plant) -> ca.Function:
    """``(x, u, l) -> (y (3), z)``: measured speeds and transmission torque."""
    mod = plant.model
    x = ca.SX.sym("x", mod.n_states)
    u = ca.SX.sym("u")
    l = ca.SX.sym("l")
    p = ca.vertcat(*[ca.DM(v) for v in plant.p[:-1]], l)
    z = plant.torque_expr(x, u, mod.f(x, u, p)) if plant.split is not None else ca.SX(math.nan)
    return ca.Function("out", [x, u, l], [ca.vertcat(mod.g(x, p), z)])


def substeps(Ts: float, dt: float) -> int:
    """RK4 substeps per sample: the smallest count with a step of at most ``dt``."""
    return max(1, int(math.ceil(Ts / dt - 1e-9)))


def sampled_simulation(plant: Plant, ctrl: DiscreteController, *, t_end: float, dt: float,
                       reference, load, x0: np.ndarray, xp0: np.ndarray,
                       hold_before: tuple[float, float] | None = None,
                       name: str = "discrete") -> tuple[Trajectory, np.ndarray]:
    """Closed loop of a sampled controller and a plant, from ``t = 0`` to ``t_end``.

    Parameters
    ----------
    plant, ctrl
        Plant (model rhs with its effects) and sampled controller.
    t_end, dt
        Duration [s] and largest RK4 substep [s] (``Ts`` is split evenly).
    reference, load
        Functions of time [s] -> reference speed [rad/s] (sampled) and load [Nm]
        (per substep).
    x0, xp0
        Initial plant state and controller state (predicted estimate).
    hold_before
        ``(t_on, u)``: before ``t_on`` the plant gets the torque ``u`` instead of the
        controller's (the gear-shift command); the observer is fed what is applied.

    Returns
    -------
    trajectory, xp
        The run (held torque and estimate per substep) and the controller state at
        ``t_end``.
    """
    m = substeps(ctrl.Ts, dt)
    h = ctrl.Ts / m
    K = int(round(t_end / ctrl.Ts))
    run = _interval_map(plant, m, h)
    out = _outputs(plant)
    s_idx = 0 if ctrl.sensor == "engine" else 2
    X = np.empty((K * m + 1, plant.model.n_states))
    X[0] = x0
    t = np.arange(K * m + 1) * h
    U = np.empty(K * m + 1)
    Uc = np.empty(K * m + 1)
    XH = np.empty((K * m + 1, ctrl.n))
    xp, x = np.asarray(xp0, dtype=float).copy(), np.asarray(x0, dtype=float)
    for k in range(K):
        tk = k * ctrl.Ts
        y = float(out(x, 0.0, load(tk))[s_idx])
        u_cmd, xh = ctrl.command(xp, float(reference(tk)), y)
        u = ctrl.actuate(u_cmd)
        if hold_before is not None and tk < hold_before[0] - 1e-12:
            u = float(hold_before[1])
        xp = ctrl.predict(xh, u)
        W = np.vstack([np.full(m, u), [load(tk + j * h) for j in range(m)]])
        Xi = np.asarray(run(x, W)).T
        sl = slice(k * m + 1, (k + 1) * m + 1)
        X[sl], U[k * m:(k + 1) * m], Uc[k * m:(k + 1) * m] = Xi, u, u_cmd
        XH[k * m:(k + 1) * m] = xh
        x = Xi[-1]
    if not np.all(np.isfinite(X)):
        raise SolverError(f"sampled simulation {name} on {plant.label} diverged")
    U[-1], Uc[-1], XH[-1] = U[-2], Uc[-2], XH[-2]
    L = np.array([load(tk) for tk in t])
    O = np.asarray(out.map(t.size)(X.T, U.reshape(1, -1), L.reshape(1, -1)))
    return Trajectory(name, plant.label, t, X, XH, U, Uc, O[:3].T, O[3], L,
                      list(plant.model.state_names)), xp


# --- plants ----------------------------------------------------------------------------

def resolve_sensor_lag(option, pf) -> float:
    """Sensor lag [s] on the controller's sensor: ``option`` if a number, else (``auto``)
    the lag ``alpha`` fitted with ``transmission_sensor_lag`` in params ``pf``, else 0."""
    if option not in (None, "auto"):
        lag = float(option)
        if not (math.isfinite(lag) and lag >= 0):
            raise ValueError(f"sensor lag must be >= 0 s, got {option!r}")
        return lag
    if pf is not None and "transmission_sensor_lag" in pf.effects:
        return float(pf.values["alpha"])
    return 0.0


def nominal_plant(design, vehicle, split_method: str = "assumption") -> Plant:
    """The design model itself (linear Model 1) as a plant: the nominal case."""
    dm = design.dm
    vals = {**dm.values, "l": 0.0}
    split = transmission_split("model1", dm.values, dm.i_t, split_method, vehicle)
    return Plant(dm.model, vals, "nominal", split)


def verification_plant(pf, gear: int, vehicle, sensor: str, lag: float,
                       split_method: str = "assumption") -> Plant:
    """The plant of params ``pf`` (its model and effects) for ``gear``, with the sensor
    lag ``lag`` [s] on the controller's ``sensor`` (none if 0).

    The lag fitted with ``transmission_sensor_lag`` describes the transmission-speed
    sensor (3.6); the check puts a filter of that time constant on the speed the
    controller reads, the case of a controller fed by such a sensor or filtered signal.
    """
    from driveline_id.models import build_model

    gear, values, i_t, i_f = params_for_gear(pf, gear, vehicle)
    name = pf.model_name
    if lag > 0 and "transmission_sensor_lag" not in pf.effects:
        name += "+transmission_sensor_lag"
    m = build_model(name, i_t=i_t, i_f=i_f, vehicle=vehicle)
    vals = {k: float(v) for k, v in values.items() if k in m.param_names}
    if lag > 0:
        m = m.with_sensor_filter_on(f"{sensor}_speed")
        vals["alpha"] = lag
    vals.setdefault("l", 0.0)
    base = "model1" if m.base == "model1" else "model3"
    split = transmission_split(base, vals, i_t, split_method, vehicle)
    return Plant(m, vals, "verify", split)


# --- scenarios and figures ---------------------------------------------------------------

def _speed_load(sc):
    def load(t: float) -> float:
        on = sc.t_impulse - 1e-12 <= t < sc.t_impulse + sc.impulse_width - 1e-12
        return sc.load + (sc.impulse_height if on else 0.0)
    return load


def speed_run_figures(tr: Trajectory, sc) -> dict:
    """Step figures of a speed run (:func:`.speed.step_figures`) with the final speed the
    mean over the second before the impulse, and ``residual_oscillation_rad_s``: half the
    peak-to-peak wheel speed over the window before the impulse."""
    from .speed import step_figures

    t, w = tr.t, tr.wheel_speed
    fin = (t >= sc.t_impulse - 1.0) & (t < sc.t_impulse)
    w_final = float(np.mean(w[fin]))
    figs = step_figures(tr, sc.t_step, sc.t_impulse, float(w[0]), w_final, sc.r)
    win = (t >= sc.t_impulse - RESIDUAL_WINDOW_S) & (t < sc.t_impulse)
    figs["residual_oscillation_rad_s"] = float(0.5 * np.ptp(w[win]))
    figs["initial_wheel_speed_rad_s"] = float(w[0])
    return figs


def speed_sampled_run(plant: Plant, ctrl: DiscreteController, sc, dt: float,
                      description: str) -> SampledRun:
    """Example 5.1 with the sampled speed controller: settle at ``w0``, then the step."""
    x0, u0 = plant.stationary_point(sc.w0, sc.load)
    y0 = plant.model.output(x0, _p(plant, sc.load))[0 if ctrl.sensor == "engine" else 2]
    xp0 = ctrl.initial_state(u0, y0)
    kw = dict(dt=dt, load=lambda t: sc.load, name="settle")
    pre, xp = sampled_simulation(plant, ctrl, t_end=SETTLE_S, reference=lambda t: sc.w0,
                                 x0=x0, xp0=xp0, **kw)
    kw.update(load=_speed_load(sc), name=description)
    tr, _ = sampled_simulation(
        plant, ctrl, t_end=sc.t_end, x0=pre.x[-1], xp0=xp,
        reference=lambda t: sc.r if t >= sc.t_step - 1e-12 else sc.w0, **kw)
    return SampledRun(tr, speed_run_figures(tr, sc), description)


def shift_sampled_run(plant: Plant, ctrl: DiscreteController, sc, threshold: float,
                      dt: float, description: str) -> SampledRun:
    """Example 6.1 (plain) with the sampled gear-shift controller: stationary torque until
    the shift command, then the controller."""
    from .gearshift import shift_figures

    x0, u0 = plant.stationary_point(sc.w0, sc.load)
    y0 = plant.model.output(x0, _p(plant, sc.load))[0 if ctrl.sensor == "engine" else 2]
    xp0 = ctrl.initial_state(u0, y0)
    lp = sc.load_profile()

    def load(t: float) -> float:
        return float(lp[min(int(round(t / sc.dt)), lp.size - 1)])

    tr, _ = sampled_simulation(plant, ctrl, t_end=sc.t_end, dt=dt, reference=lambda t: 0.0,
                               load=load, x0=x0, xp0=xp0, hold_before=(sc.t_shift, u0),
                               name=description)
    return SampledRun(tr, shift_figures(tr, sc.t_shift, threshold), description)


def _p(plant: Plant, load: float) -> np.ndarray:
    p = plant.p.copy()
    p[-1] = load
    return p
