"""Design model, simulated plants and the closed-loop simulation of chapters 5-6.

* :class:`DesignModel` is the linear Model 1 the controllers are designed on
  ((4.2)-(4.5), taken from the model library's linearisation). Model 2/3
  parameters are reduced to it with a stiff clutch.
* :class:`Plant` is what the controllers are tried on: a drvid model's
  right-hand side (Model 1 with the params' effects, or the nonlinear Model 3)
  with its transmission torque ((6.5), (6.22)).
* :func:`simulate` runs plant, Kalman filter, control law and actuator saturation
  with fixed-step RK4 (1 ms by default), the whole loop compiled into one CasADi
  map over the time steps.

All speeds are rad/s, torques Nm, time s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from driveline_id.errors import ModelError, SolverError
from driveline_id.models import build_model, parse_model_name
from driveline_id.vehicle import Vehicle

from .design_model import (  # noqa: F401  (re-exported: callers import them from here)
    MODEL1_PARAMS,
    SPLITS,
    DesignModel,
    GearError,
    TransmissionSplit,
    design_model,
    gear_design_models,
    params_for_gear,
    reduce_to_model1,
    transmission_split,
)
from .design_report import round_sig  # noqa: F401  (re-exported)
from .lqg import as_row
from .plots import _pyplot, plot_loops, plot_poles, plot_runs  # noqa: F401  (re-exported)

#: clutch data a Model 3 plant takes from the vehicle's physical set
CLUTCH_KEYS = ("k_c1", "k_c2", "theta_c1", "theta_c2", "c_c")


# --- plants ---------------------------------------------------------------------------

@dataclass
class Plant:
    """A simulated vehicle: a drvid model, its parameters and its transmission torque.

    Attributes
    ----------
    model
        A :class:`~driveline_id.models.DrivelineModel`; ``model.f`` is the right-hand side.
    values
        Its parameter values (the load ``l`` is set per time step by the simulation).
    label
        ``model1`` or ``model3`` (what the figures call it).
    split
        Transmission split for the torque z, or None (no z available).
    """

    model: object
    values: dict[str, float]
    label: str
    split: TransmissionSplit | None = None

    @property
    def p(self) -> np.ndarray:
        return self.model.parameter_vector(self.values)

    def index(self, state: str) -> int:
        return self.model.state_names.index(state)

    def to_design(self, design: DesignModel) -> np.ndarray:
        """Matrix T with ``x_design = T x_plant`` (Model 1 states (4.2) from the plant's)."""
        names = self.model.state_names
        T = np.zeros((3, len(names)))
        T[1, names.index("theta_m_dot")] = 1.0
        T[2, names.index("theta_w_dot")] = 1.0
        # theta_m/i - theta_w = (theta_m - theta_t i_t)/i + (theta_t/i_f - theta_w), and the
        # propeller torsion (theta_t - theta_p) adds /i_f
        for n, s in enumerate(names):
            if s == "drive_shaft_torsion":
                T[0, n] = 1.0
            elif s == "clutch_torsion":
                T[0, n] = 1.0 / design.i
            elif s == "propeller_torsion":
                T[0, n] = 1.0 / self.model.i_f
        return T

    def torque_expr(self, x, u, xdot):
        """Transmission torque z [Nm] between the cogwheels ((6.5) or (6.22)) as an expression
        of the state, the torque u and the state derivative."""
        if self.split is None:
            return ca.DM(math.nan) if isinstance(x, ca.DM) else 0 * x[0] + math.nan
        names = self.model.state_names
        im = names.index("theta_m_dot")
        s = self.split
        if self.model.base == "model1":
            # (6.5): (J_m + J_t1) theta_m'' = u - b_t1 theta_m' - z
            return u - s.b_t1 * x[im] - s.J_in * xdot[im]
        it = names.index("theta_t_dot")
        J1 = self.values["J1"]
        i_t = self.model.i_t
        # (6.22) with M_c = u - J1 theta_m'': z = M_c - b_t1 i_t theta_t' - J_t1 i_t theta_t''
        return u - J1 * xdot[im] - i_t * (s.b_t1 * x[it] + s.J_in * xdot[it])

    def stationary_point(self, wheel_speed: float, load: float) -> tuple[np.ndarray, float]:
        vals = dict(self.values)
        vals["l"] = load
        return self.model.stationary_point(vals, wheel_speed, load)


def transmission_torque_matrices(plant: Plant) -> tuple[np.ndarray, float, float]:
    """``z = M x + D u + H_z l`` of a linear plant: (6.8) for Model 1, (6.25) for Model 2.

    Returns M (1 x n), D and H_z, from the same expression the simulation uses.
    """
    m = plant.model
    x = ca.SX.sym("x", m.n_states)
    u = ca.SX.sym("u")
    l = ca.SX.sym("l")
    p = ca.vertcat(*[ca.DM(v) for v in plant.p[:-1]], l)
    z = plant.torque_expr(x, u, m.f(x, u, p))
    jac = ca.Function("jz", [x, u, l], [ca.jacobian(z, x), ca.jacobian(z, u), ca.jacobian(z, l)])
    Mz, Dz, Hz = jac(np.zeros(m.n_states), 0.0, 0.0)
    return np.asarray(Mz), float(Dz), float(Hz)


def model1_plant(base_model_name: str, values: dict, design: DesignModel,
                 vehicle: Vehicle | None, split_method: str = "assumption") -> Plant:
    """The Model 1 plant: the params' own model when it is Model 1 (with its effects), else
    the Model 1 reduction of the params."""
    mn = parse_model_name(base_model_name)
    if mn.base == "model1":
        m = build_model(mn.canonical, i_t=design.i_t, i_f=design.i_f, vehicle=vehicle)
        vals = {k: float(v) for k, v in values.items() if k in m.param_names}
    else:
        m = design.model
        vals = dict(design.values)
    vals.setdefault("l", 0.0)
    split = transmission_split("model1", {**design.values, **vals}, design.i_t, split_method,
                               vehicle)
    return Plant(m, vals, "model1", split)


def model3_plant(base_model_name: str, values: dict, design: DesignModel,
                 vehicle: Vehicle | None, split_method: str = "assumption") -> Plant | None:
    """A nonlinear Model 3 plant (2.47)-(2.51), (5.10)/(6.10) of the thesis, or None.

    * Model 3 params: the params' model itself.
    * Model 1 or 2 params with a vehicle whose physical set has the clutch data: the
      params' driveline with a clutch added, ``J1 = J_m``, the rest of the Model 1
      inertia and friction on the transmission (``J2 = (J1 - J_m) i_t^2``,
      ``b2 = b1 i_t^2``), and the clutch spring and damper of the physical set, so
      that with a stiff clutch it is exactly the design model.
    """
    mn = parse_model_name(base_model_name)
    keep = tuple(e for e in mn.effects if e != "propeller_shaft_flexibility")
    name = "+".join(("model3", *keep))
    m = build_model(name, i_t=design.i_t, i_f=design.i_f, vehicle=vehicle)
    if mn.base == "model3":
        vals = {k: float(v) for k, v in values.items() if k in m.param_names}
    else:
        if vehicle is None:
            return None
        ph = vehicle.physical
        if any(k not in ph for k in (*CLUTCH_KEYS, "J_m")):
            return None
        d = design.values
        J_m = float(ph["J_m"])
        if not J_m < d["J1"]:
            return None
        it2 = design.i_t**2
        vals = {"J1": J_m, "J2": (d["J1"] - J_m) * it2, "J3": d["J2"], "k_d": d["k"],
                "c_d": d["c"], "b2": d["b1"] * it2, "b3": d["b2"]}
        if mn.base == "model2":
            vals.update({k: float(values[k]) for k in ("c_c",) if k in values})
        for k in CLUTCH_KEYS:
            vals.setdefault(k, float(ph[k]))
        for k in m.param_names:
            if k not in vals and k in values:
                vals[k] = float(values[k])
    vals.setdefault("l", 0.0)
    split = transmission_split("model3", vals, design.i_t, split_method, vehicle)
    return Plant(m, vals, "model3", split)


# --- control law and simulation -------------------------------------------------------

@dataclass
class Law:
    """Control law ``u = c(t) - s(t) (K_hat x_hat + K_x T x + K_y y)``, then saturation.

    ``c(t)`` and ``s(t)`` are given per time step by the scenario (feed-forward such as
    ``K_0 x30 + K_r r + K_l l``, and 0/1 to switch the feedback on, e.g. at the shift
    command). ``K_hat`` acts on the observer state, ``K_x`` on the true plant state
    mapped to Model 1 states (full-state laws, (5.23), (6.34)), ``K_y`` on the measured
    speeds (engine, transmission, wheel), e.g. the RQV law (5.1).
    """

    name: str
    K_hat: np.ndarray | None = None
    K_x: np.ndarray | None = None
    K_y: np.ndarray | None = None
    saturate: bool = True


@dataclass
class Trajectory:
    """A simulated run; arrays over time ``t`` [s]."""

    name: str
    plant: str
    t: np.ndarray
    x: np.ndarray            # plant states, (N, n)
    x_hat: np.ndarray        # observer states, (N, n_o)
    u: np.ndarray            # torque after saturation, the controller's output [Nm]
    u_cmd: np.ndarray        # before saturation
    y: np.ndarray            # engine, transmission, wheel speed as measured (N, 3)
    z: np.ndarray            # transmission torque [Nm]
    load: np.ndarray
    state_names: list[str]

    @property
    def wheel_speed(self) -> np.ndarray:
        return self.x[:, self.state_names.index("theta_w_dot")]

    @property
    def engine_speed(self) -> np.ndarray:
        return self.x[:, self.state_names.index("theta_m_dot")]

    def state(self, name: str) -> np.ndarray:
        return self.x[:, self.state_names.index(name)]


@dataclass
class Inputs:
    """Per-step inputs of a run: feed-forward c [Nm], feedback switch s, load l [Nm],
    disturbance d on the plant's torque input [Nm]."""

    c: np.ndarray
    s: np.ndarray
    load: np.ndarray
    d: np.ndarray

    def stacked(self) -> np.ndarray:
        return np.vstack([self.c, self.s, self.load, self.d])


def _closed_loop(plant: Plant, observer, law: Law, design: DesignModel, l_obs: float,
                 limits: tuple[float, float]):
    """CasADi closed-loop rhs and outputs; state ``(x_plant, x_hat)``, inputs (c, s, l, d)."""
    m = plant.model
    n_p = m.n_states
    n_o = observer.n if observer is not None else 0
    xs = ca.SX.sym("xs", n_p + n_o)
    w = ca.SX.sym("w", 4)
    xp, xh = xs[:n_p], xs[n_p:]
    c, s, l, d = w[0], w[1], w[2], w[3]
    p = ca.vertcat(*[ca.DM(v) for v in plant.p[:-1]], l)
    y = m.g(xp, p)
    fb = 0
    if law.K_hat is not None and n_o:
        fb = fb + ca.mtimes(ca.DM(as_row(law.K_hat)), xh)
    if law.K_x is not None:
        T = plant.to_design(design)
        fb = fb + ca.mtimes(ca.DM(as_row(law.K_x) @ T), xp)
    if law.K_y is not None:
        fb = fb + ca.mtimes(ca.DM(as_row(law.K_y)), y)
    u_cmd = c - s * fb
    u = ca.fmin(ca.fmax(u_cmd, limits[0]), limits[1]) if law.saturate else u_cmd
    u_p = u + d
    dxp = m.f(xp, u_p, p)
    parts = [dxp]
    if n_o:
        ys = y[0] if observer.sensor == "engine" else y[2]
        e_o = 0 if observer.with_load else ca.DM(design.H * l_obs)
        dxh = (ca.mtimes(ca.DM(observer.A), xh) + ca.DM(observer.B) * u + e_o
               + ca.DM(observer.Kf) * (ys - ca.mtimes(ca.DM(observer.C), xh)))
        parts.append(dxh)
    rhs = ca.vertcat(*parts)
    z = plant.torque_expr(xp, u_p, dxp) if plant.split is not None else ca.SX(math.nan)
    f = ca.Function("cl", [xs, w], [rhs])
    out = ca.Function("cl_out", [xs, w], [ca.vertcat(u, u_cmd, y, z)])
    return f, out


def _rk4_step(f: ca.Function, n: int, dt: float) -> ca.Function:
    x = ca.SX.sym("x", n)
    w = ca.SX.sym("w", 4)
    k1 = f(x, w)
    k2 = f(x + dt / 2 * k1, w)
    k3 = f(x + dt / 2 * k2, w)
    k4 = f(x + dt * k3, w)
    return ca.Function("rk4", [x, w], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


def equilibrium(f: ca.Function, w0: np.ndarray, guess: np.ndarray, what: str = "") -> np.ndarray:
    """Newton solve of ``f(x, w0) = 0`` from ``guess`` (closed-loop stationary state)."""
    n = guess.size
    xs = ca.SX.sym("x", n)
    F = ca.Function("F", [xs], [f(xs, ca.DM(w0)), ca.jacobian(f(xs, ca.DM(w0)), xs)])
    x = np.asarray(guess, dtype=float).copy()
    scale = 1.0 + np.abs(x)
    for _ in range(80):
        r, J = F(x)
        r = np.asarray(r).ravel()
        try:
            step = np.linalg.solve(np.asarray(J), -r)
        except np.linalg.LinAlgError:
            break
        x = x + step
        if np.max(np.abs(step) / scale) < 1e-12:
            break
    r = np.asarray(F(x)[0]).ravel()
    if not np.all(np.isfinite(x)) or np.max(np.abs(r)) > 1e-6 * (1.0 + np.max(np.abs(x))):
        raise SolverError(f"no closed-loop stationary point found{what}")
    return x


def simulate(plant: Plant, observer, law: Law, design: DesignModel, inputs: Inputs, dt: float,
             *, l_obs: float, limits: tuple[float, float], x_init: np.ndarray | None = None,
             guess: tuple[np.ndarray, np.ndarray] | None = None) -> Trajectory:
    """Simulate plant + observer + control law with fixed-step RK4.

    Parameters
    ----------
    plant, observer, law, design
        What to simulate; ``observer`` may be None for laws without ``K_hat``.
    inputs
        Per-step inputs (length N); the run has N steps of ``dt`` from t = 0.
    dt
        Step [s], e.g. 1e-3.
    l_obs
        Load [Nm] the observer's model assumes (known load; ignored by the load estimator).
    limits
        Actuator saturation ``(u_min, u_max)`` [Nm] (section 5.2.1: -300, 2300).
    x_init
        Initial closed-loop state ``(x_plant, x_hat)``; default: the closed-loop
        stationary point for the first step's inputs, found from ``guess``
        ``(x_plant, x_hat)`` by Newton.
    """
    f, out = _closed_loop(plant, observer, law, design, l_obs, limits)
    n_p = plant.model.n_states
    n_o = observer.n if observer is not None else 0
    W = inputs.stacked()
    N = W.shape[1]
    if x_init is None:
        if guess is None:
            raise ValueError("simulate needs x_init or a guess")
        g = np.concatenate([np.asarray(guess[0], float).ravel(),
                            np.asarray(guess[1], float).ravel()[:n_o]])
        x_init = equilibrium(f, W[:, 0], g, f" for {law.name} on {plant.label}")
    step = _rk4_step(f, n_p + n_o, dt)
    traj = step.mapaccum("traj", N - 1)
    X = np.hstack([x_init.reshape(-1, 1), np.asarray(traj(x_init, W[:, :-1]))])
    if not np.all(np.isfinite(X)):
        raise SolverError(f"simulation of {law.name} on {plant.label} diverged")
    O = np.asarray(out.map(N)(X, W))
    t = np.arange(N) * dt
    return Trajectory(law.name, plant.label, t, X[:n_p].T, X[n_p:].T, O[0], O[1], O[2:5].T,
                      O[5], W[2].copy(), list(plant.model.state_names))


def observer_guess(observer, design: DesignModel, u: float, y: float, l_obs: float) -> np.ndarray:
    """Observer state that is stationary for a constant torque ``u`` and measurement ``y``.

    Solves ``(A_o - K_f C_o) x + B_o u + e_o + K_f y = 0`` (a good start for Newton when the
    plant is not the design model).
    """
    if observer is None:
        return np.zeros(0)
    e_o = np.zeros(observer.n) if observer.with_load else (design.H * l_obs).ravel()
    Acl = observer.A - observer.Kf @ observer.C
    rhs = observer.B.ravel() * u + e_o + observer.Kf.ravel() * y
    try:
        return np.linalg.solve(Acl, -rhs)
    except np.linalg.LinAlgError:
        raise ModelError("observer has a pole at zero") from None


def stationary_state(plant: Plant, observer, law: Law, design: DesignModel, w: np.ndarray,
                     guess: np.ndarray, *, l_obs: float, limits: tuple[float, float]
                     ) -> np.ndarray:
    """Closed-loop stationary state ``(x_plant, x_hat)`` for constant inputs ``w = (c, s, l,
    d)``, by Newton from ``guess``."""
    f, _ = _closed_loop(plant, observer, law, design, l_obs, limits)
    return equilibrium(f, np.asarray(w, dtype=float), np.asarray(guess, dtype=float),
                       f" for {law.name} on {plant.label}")

