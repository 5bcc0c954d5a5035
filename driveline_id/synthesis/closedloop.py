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
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from driveline_id.errors import ConfigError, ModelError, SolverError
from driveline_id.models import build_model, parse_model_name
from driveline_id.vehicle import Vehicle

from .lqg import StationaryMap, as_row, stationary_map

MODEL1_PARAMS = ("J1", "J2", "k", "c", "b1", "b2")
#: clutch data a Model 3 plant takes from the vehicle's physical set
CLUTCH_KEYS = ("k_c1", "k_c2", "theta_c1", "theta_c2", "c_c")
SPLITS = ("assumption", "physical")


class GearError(ConfigError):
    """The requested gear is not one the params file describes: the file cannot serve the
    request (exit 1, as for validate and fit)."""


# --- design model ---------------------------------------------------------------------

def reduce_to_model1(base: str, values: dict, i_t: float, i_f: float) -> dict[str, float]:
    """Model 1 parameters (4.5) of a params set of any base model.

    Model 2/3 become Model 1 with a stiff clutch: ``J1 = J1' + J2'/i_t^2``,
    ``b1 = b2'/i_t^2``, ``J2 = J3'``, ``b2 = b3'``, ``k = k_d``, ``c = c_d`` (primes:
    the Model 2 labels (4.8)). A separate final drive (``J_f``, ``b_f``) is lumped
    into J1, b1 as ``J_f/i^2``, ``b_f/i^2``.

    Raises
    ------
    ConfigError
        If a parameter the reduction needs is missing.
    """
    i = i_t * i_f
    need = MODEL1_PARAMS if base == "model1" else ("J1", "J2", "J3", "k_d", "c_d", "b2", "b3")
    missing = [n for n in need if n not in values]
    if missing:
        raise ConfigError(f"params: missing parameter {missing[0]!r} needed by the {base} "
                          f"controller design model")
    v = {k: float(values[k]) for k in need}
    if base == "model1":
        out = dict(v)
    else:
        out = {"J1": v["J1"] + v["J2"] / i_t**2, "J2": v["J3"], "k": v["k_d"], "c": v["c_d"],
               "b1": v["b2"] / i_t**2, "b2": v["b3"]}
    if "J_f" in values:
        out["J1"] += float(values["J_f"]) / i**2
    if "b_f" in values:
        out["b1"] += float(values["b_f"]) / i**2
    return out


@dataclass
class DesignModel:
    """Linear Model 1 (4.1)-(4.5) the controllers are designed on.

    Attributes
    ----------
    model
        The Model 1 of the model library for the params' ratios.
    values
        Model 1 parameters J1, J2, k, c, b1, b2 [SI units].
    A, B, H, C
        ``x' = A x + B u + H l``, ``y = C x`` (rows engine, transmission, wheel speed),
        from the model library's linearisation.
    """

    model: object
    values: dict[str, float]
    A: np.ndarray
    B: np.ndarray
    H: np.ndarray
    C: np.ndarray
    stationary: StationaryMap = field(init=False)

    def __post_init__(self) -> None:
        self.stationary = stationary_map(self.A, self.B, self.H, self.M_w)

    @property
    def i_t(self) -> float:
        return float(self.model.i_t)

    @property
    def i_f(self) -> float:
        return float(self.model.i_f)

    @property
    def i(self) -> float:
        """Conversion ratio ``i = i_t i_f`` (4.5)."""
        return self.i_t * self.i_f

    @property
    def M_w(self) -> np.ndarray:
        """Wheel-speed row ``C_w`` (4.12): the speed controller's performance output (4.24)."""
        return as_row(self.C[2])

    @property
    def C_m(self) -> np.ndarray:
        """Engine-speed row ``C_m`` (4.11)."""
        return as_row(self.C[0])

    @property
    def n(self) -> int:
        return self.A.shape[0]


def design_model(values: dict, i_t: float, i_f: float, vehicle: Vehicle | None = None,
                 base: str = "model1") -> DesignModel:
    """The Model 1 design model for a params set (reduced from Model 2/3 if need be)."""
    v1 = reduce_to_model1(base, values, i_t, i_f)
    m = build_model("model1", i_t=i_t, i_f=i_f, vehicle=vehicle)
    A, B, H, C = m.linearise({**v1, "l": 0.0})
    return DesignModel(m, v1, A, B, H, C)


# --- transmission torque (6.5), (6.8), (6.22) ------------------------------------------

@dataclass(frozen=True)
class TransmissionSplit:
    """Parameters of the transmission input side (Figure 6.1) for the torque z.

    Attributes
    ----------
    J_in
        Inertia turning with the engine up to the cogwheels [kg m^2]: ``J_m + J_t1`` for
        Model 1 (6.5), ``J_t1`` for Model 2/3 (6.22) (where the engine inertia is J1).
    b_t1
        Viscous friction of the transmission input shaft [Nm s/rad].
    method
        ``assumption`` (Assumption 6.1 with (6.19)-(6.20), (6.30)-(6.31)) or ``physical``
        (J_m, J_t1, b_t1 of the vehicle's physical set).
    """

    J_in: float
    b_t1: float
    method: str


def transmission_split(base: str, values: dict, i_t: float, method: str = "assumption",
                       vehicle: Vehicle | None = None) -> TransmissionSplit:
    """``J_m + J_t1`` and ``b_t1`` (Model 1) or ``J_t1``, ``b_t1`` (Model 2/3).

    With ``assumption`` (the thesis): Model 1 uses (6.19)-(6.20),
    ``J_m + J_t1 = J1 i_t^2/(1 + i_t^2)``, ``b_t1 = b1 i_t^2/(1 + i_t^2)``; Model 2/3 use
    (6.13)-(6.14) on the transmission inertia, ``J_t1 = J2/(1 + i_t^2)``,
    ``b_t1 = b2/(1 + i_t^2)`` (the factor ``i_t^2/(1 + i_t^2)`` printed in (6.28)-(6.31)
    contradicts (6.13)-(6.14) and would make ``J_t1 i_t^2 > J2``).
    With ``physical``: ``J_m + J_t1`` and ``b_t1`` from the vehicle config.
    """
    if method not in SPLITS:
        raise ConfigError(f"transmission split must be one of {', '.join(SPLITS)}, "
                          f"got {method!r}")
    f = i_t**2 / (1.0 + i_t**2)
    if method == "physical":
        if vehicle is None:
            raise ConfigError("the physical transmission split needs a vehicle config")
        ph = vehicle.physical
        j_in = ph["J_m"] + ph["J_t1"] if base == "model1" else ph["J_t1"]
        return TransmissionSplit(float(j_in), float(ph["b_t1"]), method)
    if base == "model1":
        return TransmissionSplit(float(values["J1"]) * f, float(values["b1"]) * f, method)
    return TransmissionSplit(float(values["J2"]) / (1 + i_t**2),
                             float(values["b2"]) / (1 + i_t**2), method)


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


# --- params, gears, output helpers -------------------------------------------------------

def params_for_gear(pf, gear: int | None, vehicle: Vehicle) -> tuple[int, dict, float, float]:
    """Parameters and ratios of a params file for a gear.

    The gear the file was fitted for gives its own parameters and ratios (they take
    precedence over the vehicle config). Another gear works only through a physical
    parameter set (the file's ``physical`` section over the vehicle's): then the
    lumped parameters are computed for that gear's ratio of the vehicle (4.5)/(4.8).

    Returns
    -------
    gear, values, i_t, i_f

    Raises
    ------
    ConfigError
        If the gear is neither the file's nor derivable from a physical set in the file.
    """
    if gear is None or gear == pf.gear:
        return pf.gear, dict(pf.values), float(pf.ratios["i_t"]), float(pf.ratios["i_f"])
    if not pf.physical:
        raise GearError(
            f"params file {pf.path} describes gear {pf.gear}, not gear {gear}; fit a log of "
            f"gear {gear}, or give a params file with a 'physical' section, or use --gear "
            f"{pf.gear}")
    gear = vehicle.check_gear(gear)
    i_t = vehicle.transmission_ratio(gear)
    i_f = float(pf.ratios["i_f"])
    m = build_model(pf.model_name, i_t=i_t, i_f=i_f, vehicle=vehicle)
    physical = {**vehicle.physical, **pf.physical}
    values = {k: float(v) for k, v in m.lumped_from_physical(physical).items()}
    if "l" in pf.values:
        values["l"] = float(pf.values["l"])
    return gear, values, i_t, i_f


def gear_design_models(vehicle: Vehicle, gears: list[int], physical: dict | None = None,
                       i_f: float | None = None) -> dict[int, DesignModel]:
    """Model 1 design models of several gears from the vehicle's physical set (fig. 5.8)."""
    out: dict[int, DesignModel] = {}
    ph = {**vehicle.physical, **(physical or {})}
    for g in gears:
        if g not in vehicle.gears:
            continue
        i_t = vehicle.transmission_ratio(g)
        f = vehicle.i_f if i_f is None else i_f
        m = build_model("model1", i_t=i_t, i_f=f, vehicle=vehicle)
        out[g] = design_model(m.lumped_from_physical(ph), i_t, f, vehicle)
    return out


def round_sig(v, digits: int = 6):
    """Round floats (also inside lists/dicts) to ``digits`` significant digits."""
    if isinstance(v, dict):
        return {k: round_sig(x, digits) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [round_sig(x, digits) for x in v]
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v == 0 or not math.isfinite(v):
            return v
        return float(f"{v:.{digits}g}")
    if isinstance(v, np.ndarray):
        return round_sig(v.tolist(), digits)
    return v


# --- plots ---------------------------------------------------------------------------------

def _pyplot():
    from ..plotting import pyplot

    return pyplot()


def plot_poles(path, title: str, closed_loop, open_loop, zeros: dict[str, np.ndarray]) -> str:
    """Pole-zero map: open-loop poles, open-loop zeros, closed-loop poles [1/s]."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    cl = np.asarray(closed_loop, dtype=complex)
    ol = np.asarray(open_loop, dtype=complex)
    ax.plot(ol.real, ol.imag, "kx", ms=9, label="open-loop poles eig(A)")
    marks = iter(("o", "s", "^"))
    for name, z in zeros.items():
        z = np.asarray(z, dtype=complex)
        if z.size:
            ax.plot(z.real, z.imag, next(marks), mfc="none", ms=9, label=f"zeros of {name}")
    ax.plot(cl.real, cl.imag, "r+", ms=10, mew=2, label="closed-loop poles (LQ + observer)")
    zz = np.concatenate([np.asarray(z, dtype=complex).ravel() for z in zeros.values()]
                        or [np.zeros(0, dtype=complex)])
    slow = np.concatenate([ol, cl[np.abs(cl) < 30], zz[np.abs(zz) < 30]])
    lim = 1.3 * max(1.0, float(np.max(np.abs(slow))))
    ax.set_xlim(-lim, 0.25 * lim)
    ax.set_ylim(-lim, lim)
    ax.axvline(0, color="0.6", lw=0.8)
    ax.axhline(0, color="0.6", lw=0.8)
    far = cl[np.abs(cl) >= 30]
    if far.size:
        ax.text(0.02, 0.02, "off scale: " + ", ".join(f"{p:.4g}" for p in far),
                transform=ax.transAxes, fontsize=7)
    ax.set_xlabel("Re [1/s]")
    ax.set_ylabel("Im [1/s]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_loops(path, title: str, loops: dict[str, object], margins: dict[str, object]) -> str:
    """Bode plot of loop transfers (python-control systems) with their margins."""
    import control

    plt = _pyplot()
    w = np.logspace(-2, 3, 600)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, L in loops.items():
        resp = control.frequency_response(L, w)
        mag = np.abs(np.asarray(resp.complex).ravel())
        ph = np.unwrap(np.angle(np.asarray(resp.complex).ravel())) * 180 / np.pi
        mg = margins.get(name)
        lab = name
        if mg is not None:
            lab += f"  (PM {mg.phase_margin_deg:.1f} deg, GM {mg.gain_margin:.3g})"
        a1.loglog(w, mag, label=lab)
        a2.semilogx(w, ph, label=name)
    a1.axhline(1.0, color="0.5", lw=0.8)
    a2.axhline(-180.0, color="0.5", lw=0.8)
    a1.set_ylabel("|L(jw)|")
    a2.set_ylabel("phase [deg]")
    a2.set_xlabel("frequency [rad/s]")
    a1.set_title(title)
    a1.legend(fontsize=8)
    a1.grid(True, which="both", alpha=0.3)
    a2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_runs(path, title: str, runs: dict[str, Trajectory], panels: list[tuple[str, str]],
              styles: dict[str, str] | None = None) -> str:
    """Time plots of several runs; ``panels`` lists (signal, y label) with signal one of
    ``wheel_speed``, ``engine_speed``, ``u``, ``z``, ``clutch_torsion``, ``load``."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.3 * len(panels) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    styles = styles or {}
    for ax, (sig, ylabel) in zip(axes, panels, strict=True):
        for name, tr in runs.items():
            if sig in ("wheel_speed", "engine_speed"):
                v = getattr(tr, sig)
            elif sig in ("u", "z", "load"):
                v = getattr(tr, sig)
            elif sig in tr.state_names:
                v = tr.state(sig)
            else:
                continue
            ax.plot(tr.t, v, styles.get(name, "-"), lw=1.2, label=name)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize=8, ncol=2)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
