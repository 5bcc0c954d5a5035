"""Parameter estimation by multiple shooting on cost (3.2), with CasADi and IPOPT.

The NLP
-------
For each log d on its uniform grid t_0..t_{N-1} (step h):

* decision variables: the free parameters (scaled to order one by their
  typical size, bounded to their physical range), the state x_k at every grid
  point (scaled by typical state magnitudes), and the load l_d;
* equality constraints (continuity): x_{k+1} = F(x_k, u_k, u_{k+1}, p) with F
  one Euler (3.1) or RK4 step (``--discretisation``) of the model, optionally
  with sub-steps; u is taken linear between grid points;
* cost (3.2): sum_k (y_m - theta_m dot)^2 + i_t^2 (y_t - theta_t dot)^2
  + i_t^2 i_f^2 (y_w - theta_w dot)^2, with the model outputs after sensor
  dynamics.

The interval constraints are built once as a CasADi function and ``map``-ped
over the grid, so the NLP is built in a fraction of a second whatever the log
length. IPOPT gets a Gauss-Newton Hessian (J_r^T J_r of the weighted output
residuals), which ignores the constraints' curvature: it builds in well under a
second, where the exact Hessian takes tens of seconds, and converges in about
as many iterations on this small-residual least-squares problem.

Input on the grid
-----------------
The torque steps of a real log fall between logging instants. The resampling
interpolates linearly between logged samples and the integrator takes u linear
between grid points: unbiased on average. Holding the last logged value would
delay every step by half a logging interval on average and bias the sensor
lag and the stiffness.

Uncertainty
-----------
Standard deviations come from the Gauss-Newton approximation at the optimum:
the residual Jacobian with respect to the free parameters, the initial states
and the loads (from the single-shooting sensitivities of the fitted
trajectory), cov = s^2 (J^T J)^-1 with s^2 the residual variance, inflated by
the residuals' integrated autocorrelation time, since the 6 Hz filtered, finely
resampled residuals are far from independent.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np

from ..errors import InputError, ModelError, SolverError
from ..models import DrivelineModel, build_model
from ..models.gears import GEAR_SPLITS, SPLIT_INFO, gear_scale
from ..models.gears import family as gear_family
from ..simulate import discrete_step, stable_substeps
from ..vehicle import Vehicle, load_vehicle

#: relative standard deviation above which a parameter is flagged
POORLY_DETERMINED = 0.2

#: how the shooting intervals are evaluated (CasADi map): threads use both cores
#: smallest sensor lag alpha of a free fit, in RK4 sub-steps (RK4 is stable for a
#: first-order mode up to h / alpha = 2.78)
ALPHA_MIN_STEPS_RK4 = 0.5
MAP_PARALLELIZATION = "serial"
MAP_THREADS = 2

_log = logging.getLogger(__package__)  # the name the estimator logged under as one module


@dataclass
class Dataset:
    """One log's data on a uniform grid, as the estimator takes it."""

    t: np.ndarray            # (N,) s
    y: np.ndarray            # (N, 3) engine, transmission, wheel speed [rad/s]
    u: np.ndarray            # (N,) M_m - M_fr:m [Nm]
    gear: int
    name: str = "log"
    #: the prepared data it came from (the log as logged, the sensor timing used), if any
    prepared: Any = None

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def cog_shift(self) -> dict[str, float] | None:
        """Cogs per revolution the speed samples were moved back with, or None."""
        return getattr(self.prepared, "cog_shift", None)

    @property
    def can_reshift(self) -> bool:
        """Whether the data can be prepared again with other sensor timing."""
        return getattr(self.prepared, "raw", None) is not None

    @property
    def present(self) -> np.ndarray:
        """Which of the three speeds the log has (a recording may lack the transmission
        speed): a missing one is NaN and drops out of cost (3.2)."""
        return np.isfinite(self.y).any(axis=0)

    @classmethod
    def from_prepared(cls, prep) -> Dataset:
        """From a :class:`driveline_id.preprocess.Prepared`."""
        return cls(np.asarray(prep.t), np.asarray(prep.y), np.asarray(prep.u), int(prep.gear),
                   str(getattr(prep, "source", "log")), prep)

    def reshifted(self, cogs: dict[str, float] | None) -> Dataset:
        """The same samples prepared again with the speed readings moved back by the cog
        intervals of ``cogs`` (:meth:`driveline_id.preprocess.Prepared.reshifted`)."""
        d = Dataset.from_prepared(self.prepared.reshifted(cogs))
        n = len(self.t)
        return Dataset(d.t[:n], d.y[:n], d.u[:n], d.gear, self.name, d.prepared)

    def head(self, n: int) -> Dataset:
        """The first ``n`` samples."""
        return Dataset(self.t[:n], self.y[:n], self.u[:n], self.gear, self.name, self.prepared)


@dataclass
class FitOptions:
    """Settings of a fit."""

    discretisation: str = "rk4"
    substeps: int | None = None          # None: enough for stability
    fix: dict[str, float] = field(default_factory=dict)   # NAME=VALUE, fixed
    free: Sequence[str] = ()             # names freed although fixed by default
    init: dict[str, float] = field(default_factory=dict)  # starting values
    max_iter: int = 200
    tol: float = 1e-8
    progress: Callable[[int, float, float], None] | None = None
    estimate_load: bool = True
    fixed_loads: Sequence[float] | None = None
    initial_states: Sequence[np.ndarray] | None = None
    samples_per_node: int | None = None  # grid steps per shooting interval; None: 0.05 s
    state_curvature: bool | None = None  # exact constraint curvature in the states; None:
    #                                      for nonlinear models only
    ipopt: dict = field(default_factory=dict)  # extra IPOPT options
    derivatives: str = "blocks"          # "blocks": assembled from per-interval SX
    #                                      derivatives; "ad": CasADi AD of the whole NLP
    cog_passes: int = 4                  # most fits of the sensor-timing alternation


@dataclass
class FitResult:
    """Outcome of a fit; values are lumped model parameters per log."""

    model_name: str
    models: list[DrivelineModel]
    datasets: list[Dataset]
    free_names: list[str]                # decision parameters (lumped or physical)
    theta: dict[str, float]              # decision parameter values
    theta_std: dict[str, float]
    correlation: np.ndarray              # between free_names
    values: list[dict[str, float]]       # per log: every lumped parameter, l included
    std: list[dict[str, float]]          # per log: std of the lumped parameters
    fixed_names: list[str]
    loads: list[float]
    load_std: list[float]
    states: list[np.ndarray]             # per log: (N, n) fitted trajectory
    y_hat: list[np.ndarray]              # per log: (N, 3) fitted outputs
    cost: float                          # (3.2), sum over logs
    cost_per_log: list[float]
    status: str
    iterations: int
    build_s: float
    solve_s: float
    discretisation: str
    substeps: int
    split_names: dict[str, tuple[str, str]] = field(default_factory=dict)
    autocorrelation_factor: float = 1.0
    cog_passes: int = 1                  # fits of the sensor-timing alternation
    #: free parameter -> (lower, upper, scale) of the search, in the parameter's units
    bounds: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def at_bound(self) -> list[str]:
        """Free parameters that ended on a bound of the search (within 0.1 % of their
        scale, the size of the start value)."""
        out = []
        for n, (lo, hi, scale) in self.bounds.items():
            v = self.theta.get(n)
            if v is None:
                continue
            tol = 1e-3 * abs(scale)
            if abs(v - lo) <= tol or (np.isfinite(hi) and abs(hi - v) <= tol):
                out.append(n)
        return out

    @property
    def wall_s(self) -> float:
        return self.build_s + self.solve_s

    @property
    def success(self) -> bool:
        return self.status in SUCCESS_STATUSES

    def flagged(self) -> list[str]:
        """Free parameters whose relative standard deviation exceeds POORLY_DETERMINED."""
        out = []
        for n in self.free_names:
            v, s = self.theta[n], self.theta_std.get(n, np.nan)
            if not np.isfinite(s) or abs(s) > POORLY_DETERMINED * max(abs(v), 1e-12):
                out.append(n)
        return out


def cost_weights(i_t: float, i_f: float) -> np.ndarray:
    """Weights of (3.2): 1, i_t^2, i_t^2 i_f^2 on engine, transmission, wheel speed."""
    return np.array([1.0, i_t**2, (i_t * i_f) ** 2])


def cost_32(y: np.ndarray, y_hat: np.ndarray, i_t: float, i_f: float) -> float:
    """Cost (3.2) of outputs ``y_hat`` against measurements ``y``, both (N, 3); a speed
    the log lacks (NaN) has no term."""
    e = np.asarray(y) - np.asarray(y_hat)
    e = np.where(np.isfinite(e), e, 0.0)
    return float(np.sum(e * e * cost_weights(i_t, i_f)))


def channel_weights(i_t: float, i_f: float, present: np.ndarray) -> np.ndarray:
    """The weights of (3.2) on the speeds a log has (0 on a missing one)."""
    return cost_weights(i_t, i_f) * np.asarray(present, dtype=float)


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
    """Fit % per channel, 100 (1 - ||y - y_hat|| / ||y - mean(y)||) (docs/file-formats.md)."""
    y = np.asarray(y)
    num = np.linalg.norm(y - y_hat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return 100.0 * (1.0 - num / np.where(den > 0, den, np.nan))


#: solver outcomes that count as a fit; "Solved_To_Flat_Cost": see _FlatCost
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Solved_To_Flat_Cost")
#: iterations of met constraints and a cost constant to FLAT_COST_CHANGE (relative) after
#: which the fit has reached its cost floor along a direction the data leave flat (a
#: cost difference that matters statistically is of the order 1/N, N ~ 10^3-10^4)
FLAT_COST_ITERATIONS = 30
FLAT_COST_CHANGE = 1e-6
FLAT_COST_FEASIBLE = 1e-6


class _FlatCost:
    """Per-iteration check that stops a fit at its cost floor.

    Where the data leave a direction of the parameters flat (b1 i^2 + b2 in the top
    gears), IPOPT's dual infeasibility stays near 1e-5 while it walks along that
    direction and the cost no longer changes: the point reached is a least-squares
    optimum whose undetermined combination the covariance shows; the walk is not.
    """

    def __init__(self, report: Callable[[int, float, float], bool | None] | None) -> None:
        self.report = report
        self.history: list[tuple[float, float]] = []
        self.reached = False

    def __call__(self, it: int, cost: float, viol: float) -> bool:
        stop = bool(self.report(it, cost, viol)) if self.report is not None else False
        if it == 0:
            self.history = []
        self.history.append((float(cost), float(viol)))
        window = self.history[-FLAT_COST_ITERATIONS - 1:]
        if not stop and len(window) > FLAT_COST_ITERATIONS:
            costs = [c for c, _ in window]
            if (max(v for _, v in window) < FLAT_COST_FEASIBLE and np.all(np.isfinite(costs))
                    and max(costs) - min(costs) <= FLAT_COST_CHANGE * max(abs(cost), 1e-300)):
                self.reached = True
                return True
        return stop


class _Progress(ca.Callback):
    """IPOPT iteration callback: reports (iteration, objective, constraint violation)."""

    def __init__(self, nx: int, ng: int, report: Callable[[int, float, float], None]):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.report, self.it = nx, ng, report, 0
        self.construct("progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n in ("f",):
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel() if self.ng else np.zeros(1)
        f = float(arg[ca.nlpsol_out().index("f")])
        stop = self.report(self.it, f, float(np.max(np.abs(g))) if g.size else 0.0)
        self.it += 1
        return [1 if stop else 0]   # a true report stops IPOPT (a watchdog)


def stderr_progress(after_s: float = 2.0) -> Callable[[int, float, float], None]:
    """A progress reporter that prints to stderr once a fit has run ``after_s`` seconds."""
    t0 = time.perf_counter()

    def report(it: int, cost: float, viol: float) -> None:
        if time.perf_counter() - t0 >= after_s:
            print(f"  iter {it:3d}  cost/sample {cost:11.5g}  constraint violation "
                  f"{viol:9.2e}", file=sys.stderr, flush=True)

    return report


def initial_states_from_data(model: DrivelineModel, ds: Dataset, p: np.ndarray) -> np.ndarray:
    """Node-state guess (N, n): speeds from the measurements, torsions quasi-static."""
    names = model.state_names
    N = len(ds.t)
    X = np.zeros((N, model.n_states))
    ym, yt, yw = ds.y[:, 0], ds.y[:, 1], ds.y[:, 2]
    if not np.isfinite(yt).any():
        yt = ym / model.i_t                  # a log without transmission speed
    # the transmission shaft from the engine speed: the transmission sensor lags (3.6)
    # and a lagged guess would start the clutch far from continuity
    speeds = {"theta_m_dot": ym, "theta_t_dot": ym / model.i_t, "theta_p_dot": ym / model.i_t,
              "theta_w_dot": yw, "transmission_sensor": yt}
    for k, n in enumerate(names):
        if n in speeds:
            X[:, k] = speeds[n]
    # torsions quasi-static: each shaft's torque from the torque balance of the
    # inertias between it and the road, inverted through its spring
    vals = model.values_from_vector(p)
    chain = model.chain
    n_s = len(chain.shafts)
    inertia_speed = {j.key: X[:, n_s + q] for q, j in enumerate(chain.inertias)}
    torque_out = np.full(N, vals["l"])        # torque the last inertia passes to the road
    for q in range(len(chain.inertias) - 1, 0, -1):
        j = chain.inertias[q]
        w = inertia_speed[j.key]
        acc = np.gradient(w, ds.t) if N > 2 else np.zeros(N)
        b = vals[j.b] * j.scale if j.b else 0.0
        shaft_in = chain.shafts[q - 1]       # the shaft that drives inertia q
        m_in = (vals[j.J] * j.scale * acc + b * w + torque_out) / shaft_in.ratio_right
        X[:, q - 1] = _invert_spring(shaft_in, m_in, vals)
        torque_out = m_in / shaft_in.ratio_left
    return X


def _invert_spring(shaft, torque: np.ndarray, vals: dict) -> np.ndarray:
    """Torsion [rad] at which ``shaft`` carries ``torque`` [Nm] statically."""
    from ..models.components import clutch_spring_torque
    if shaft.clutch_spring is not None:
        k1, k2, t1, t2 = (vals[n] for n in shaft.clutch_spring)
        x = np.linspace(-1.2 * t2, 1.2 * t2, 4001)
        m = np.asarray(clutch_spring_torque(x, k1, k2, t1, t2), dtype=float).ravel()
        return np.interp(torque, m, x)
    phi = torque / vals[shaft.k]
    if shaft.backlash is not None:
        phi = phi + vals[shaft.backlash] * np.tanh(torque / 20.0)
    return phi


def _state_scales(X0: np.ndarray) -> np.ndarray:
    s = np.maximum(np.max(np.abs(X0), axis=0), 1e-2)
    return s


def _estimate_load_guess(model: DrivelineModel, ds: Dataset, p: np.ndarray) -> float:
    """Load from the rigid driveline (6.36): (J1 i + J2/i) w' = u - (b1 i + b2/i) w - l/i,
    averaged over the log (an initial guess only)."""
    i = model.i_t * model.i_f
    w = ds.y[:, 2]
    dw = np.gradient(w, ds.t)
    vals = model.values_from_vector(p)
    J1 = vals.get("J1", 4.0) + (vals.get("J2", 0.0) / model.i_t**2 if model.structure["clutch"]
                                 else 0.0)
    J2 = vals.get("J3", vals.get("J2", 7000.0)) if model.structure["clutch"] else vals["J2"]
    b1 = vals.get("b1", vals.get("b2", 0.0) / model.i_t**2 if model.structure["clutch"] else 0.4)
    b2 = vals.get("b3", vals.get("b2", 200.0)) if model.structure["clutch"] else vals["b2"]
    lhs = ds.u - (J1 * i + J2 / i) * dw - (b1 * i + b2 / i) * w
    return float(np.mean(lhs) * i)


def fit(model_name: str, datasets: Sequence[Dataset], *, vehicle: Vehicle | None = None,
        options: FitOptions | None = None, ratios: Sequence[dict] | None = None) -> FitResult:
    """Fit a model to one or several logs by multiple shooting on cost (3.2).

    With the cog-wheel reading model (``cog_wheel_averaging``) the cogs of the
    speed sensors are estimated too. The model's first-order reading
    ``y - T dy/dt`` is accurate only for delays T short against the driveline's
    periods, while moving each logged sample back by its cog interval before the
    resampling is exact for a delay whatever its length; so the fit alternates:
    data prepared with the current cogs, fit with the reading model taking only the
    remaining difference (:meth:`~driveline_id.models.DrivelineModel.reading_function`),
    until the cogs change by less than ``COG_SETTLE_STD`` of their standard deviation
    (at most ``FitOptions.cog_passes`` passes, each warm-started from the last).
    On a gear-1 log with an 8-cog transmission sensor the reading model alone biased
    the sensor lag alpha by +38 %, the alternation by +1 %.

    Parameters
    ----------
    model_name
        ``model1``, ``model1+transmission_sensor_lag``, ...
    datasets
        Preprocessed estimation data, one per log. Logs of the same gear share
        the lumped parameters; logs of different gears share the gear-independent
        physical ones (gear-dependent J and b are split into a constant part and a
        part scaled by the ratio).
    vehicle
        Vehicle config (ratios, starting values, road-load constants).
    options
        :class:`FitOptions`.
    ratios
        Per log ``{"i_t", "i_f"}`` overriding the vehicle's.

    Raises
    ------
    SolverError
        IPOPT failed (status named, with advice); no result is returned.
    """
    opts = options or FitOptions()
    res = _fit_pass(model_name, datasets, vehicle=vehicle, options=opts, ratios=ratios)
    if not res.models[0].has_cog_sensors or not all(d.can_reshift for d in res.datasets):
        return res
    build_s, solve_s, iters = res.build_s, res.solve_s, res.iterations
    for _ in range(max(0, opts.cog_passes - 1)):
        cogs = {out: res.values[0][name] for out, name in res.models[0].cog_parameters.items()}
        if _cog_timing_settled(res, cogs):
            break
        shifted = [d.reshifted(cogs) for d in res.datasets]
        # a warm start sits near the optimum: a small barrier keeps it there
        warm = replace(opts, init={**opts.init, **res.theta}, initial_states=res.states,
                       ipopt={"mu_init": WARM_MU_INIT, **opts.ipopt})
        res = _fit_pass(model_name, shifted, vehicle=vehicle, options=warm, ratios=ratios)
        build_s, solve_s, iters = build_s + res.build_s, solve_s + res.solve_s, \
            iters + res.iterations
        res.cog_passes += 1
    res.build_s, res.solve_s, res.iterations = build_s, solve_s, iters
    return res


#: the sensor timing of a fit with cog-wheel sensors is settled when no sensor's
#: reciprocal cogs (the delay per unit of 1/speed) moved by more than this many of its
#: standard deviations from the timing the data were prepared with
COG_SETTLE_STD = 0.3
#: IPOPT's initial barrier parameter in a warm-started pass
WARM_MU_INIT = 1e-6


def _cog_timing_settled(res: FitResult, cogs: dict[str, float]) -> bool:
    """Whether the data of ``res`` were prepared with (about) the cogs it found."""
    names = res.models[0].cog_parameters
    for d in res.datasets:
        ref = d.cog_shift or {}
        for out, n_new in cogs.items():
            n_ref = ref.get(out)
            if not n_ref:
                return False
            sd = res.std[0].get(names[out], 0.0)
            sd_inv = sd / (n_new * n_new) if np.isfinite(sd) else np.inf
            change = abs(1.0 / n_new - 1.0 / n_ref)
            # 1e-6: a millionth of a revolution per cog is below any measurable delay
            if change > max(COG_SETTLE_STD * sd_inv, 1e-6):
                return False
    return True


def _fit_pass(model_name: str, datasets: Sequence[Dataset], *, vehicle: Vehicle | None = None,
              options: FitOptions | None = None, ratios: Sequence[dict] | None = None
              ) -> FitResult:
    """One multiple-shooting fit of ``model_name`` on ``datasets`` as they are prepared
    (the arguments of :func:`fit`)."""
    opts = options or FitOptions()
    veh = vehicle or load_vehicle()
    if not datasets:
        raise InputError("no data to fit")
    t_build = time.perf_counter()
    models = []
    for n, ds in enumerate(datasets):
        r = ratios[n] if ratios else None
        models.append(build_model(model_name, gear=ds.gear, vehicle=veh,
                                  i_t=r["i_t"] if r else None, i_f=r["i_f"] if r else None))
    m0 = models[0]
    names = [n for n in m0.param_names if n != "l"]
    for nm in list(opts.fix) + list(opts.free) + list(opts.init):
        if nm not in names and nm != "l" and not any(nm in s for s in _all_splits()):
            raise ModelError(f"model {m0.name} has no parameter {nm!r}; it has "
                             f"{', '.join(m0.param_names)}")
    fixed_default = {s.name for s in m0.parameters if s.fixed_by_default}
    fixed = (fixed_default - set(opts.free)) | set(opts.fix)
    gear_ratios = sorted({round(m.i_t, 9) for m in models})
    family = gear_family(m0.name)
    splits = {}
    if len(gear_ratios) > 1:
        splits = {k: v for k, v in GEAR_SPLITS[family].items() if k in names and k not in fixed}
    # starting values: vehicle physical set, overridden by --init
    start = m0.default_values()
    start.update({k: v for k, v in opts.init.items() if k in start})
    start.update(opts.fix)
    phys_start = _split_start(veh, family, m0.structure["propeller"])
    for k, v in opts.init.items():
        if k in phys_start:
            phys_start[k] = v
    free_names: list[str] = []
    reciprocal: set[str] = set()         # estimated through scale / value
    scales: dict[str, float] = {}
    lower: dict[str, float] = {}
    upper: dict[str, float] = {}
    theta0: dict[str, float] = {}
    for nm in names:
        if nm in fixed:
            continue
        spec = m0.spec(nm)
        parts = splits.get(nm)
        if parts:
            for q in parts:
                v0 = phys_start[q]
                free_names.append(q)
                theta0[q] = v0
                scales[q] = max(abs(v0), 1e-3 * spec.scale)
                lower[q], upper[q] = 0.0, 1e3 * scales[q]
        else:
            free_names.append(nm)
            theta0[nm] = start[nm]
            scales[nm] = spec.scale if spec.scale > 0 else 1.0
            lower[nm], upper[nm] = spec.lower, spec.upper
            if spec.reciprocal:
                reciprocal.add(nm)
    n_theta = len(free_names)
    th = ca.MX.sym("theta", n_theta)
    th_phys = {nm: _from_decision(th[k], scales[nm], nm in reciprocal)
               for k, nm in enumerate(free_names)}

    def lumped_vector(model: DrivelineModel, load) -> ca.MX:
        s_gear = gear_scale(family, model.i_t)
        parts = []
        for nm in names:
            if nm in fixed:
                parts.append(ca.MX(start[nm]))
            elif nm in splits:
                a, b = splits[nm]
                parts.append(th_phys[a] + th_phys[b] * s_gear)
            else:
                parts.append(th_phys[nm])
        parts.append(load)
        return ca.vertcat(*parts)

    # per-log blocks
    w_parts, w0_parts, lbw, ubw, g_parts = [th], [], [], [], []
    r_parts = []
    w0_parts.append(np.array([_to_decision(theta0[n], scales[n], n in reciprocal)
                              for n in free_names]))
    lbw.append(np.array([_to_decision(upper[n] if n in reciprocal else lower[n], scales[n],
                                      n in reciprocal) for n in free_names]))
    ubw.append(np.array([_to_decision(lower[n] if n in reciprocal else upper[n], scales[n],
                                      n in reciprocal) for n in free_names]))
    layout = []
    n_sub_used = 1
    N_total = sum(len(ds.t) for ds in datasets)
    used: list[Dataset] = []
    frozen = [th]                            # parameter-like symbols (theta, loads)
    for d, (m, ds) in enumerate(zip(models, datasets, strict=True)):
        N = len(ds.t)
        if N < 10:
            raise InputError(f"{ds.name}: only {N} samples to fit")
        p_start = m.parameter_vector({**{k: v for k, v in start.items() if k in m.param_names}})
        if splits:
            s_gear = gear_scale(family, m.i_t)
            for nm, (a, b) in splits.items():
                p_start[m.param_names.index(nm)] = phys_start[a] + phys_start[b] * s_gear
        if opts.fixed_loads is not None:
            l_guess = float(opts.fixed_loads[d])
        else:
            l_guess = _estimate_load_guess(m, ds, p_start)
        p_start[-1] = l_guess
        if opts.initial_states is not None and opts.initial_states[d] is not None:
            X0 = np.asarray(opts.initial_states[d], dtype=float)
        else:
            X0 = initial_states_from_data(m, ds, p_start)
        D = _state_scales(X0)
        sub = opts.substeps or default_substeps(m, p_start, ds.dt, opts.discretisation, X0[0])
        n_sub_used = max(n_sub_used, sub)
        M = opts.samples_per_node or max(1, int(round(0.05 / ds.dt)))
        K = (N - 1) // M                     # shooting intervals of M grid steps
        if K < 2:
            raise InputError(f"{ds.name}: too short for {M} samples per shooting interval")
        Nu = K * M + 1                       # samples used (drops < M at the end)
        F = discrete_step(m, opts.discretisation, ds.dt, sub)
        h = m.reading_function(ds.cog_shift) if m.has_cog_sensors else m.h
        Fint = _interval_function(m, F, M, h)
        Xs = ca.MX.sym(f"X{d}", m.n_states, K + 1)
        Xnode0 = X0[:Nu:M]
        l_scale = max(1000.0, abs(l_guess))
        nodes_flat = (Xnode0 / D).ravel()
        if opts.estimate_load:
            ls = ca.MX.sym(f"l{d}")
            frozen.append(ls)
            w_parts += [ca.vec(Xs), ls]
            w0_parts += [nodes_flat, [l_guess / l_scale]]
            lbw += [np.full(nodes_flat.size, -np.inf), [-np.inf]]
            ubw += [np.full(nodes_flat.size, np.inf), [np.inf]]
            load = ls * l_scale
        else:
            w_parts += [ca.vec(Xs)]
            w0_parts += [nodes_flat]
            lbw += [np.full(nodes_flat.size, -np.inf)]
            ubw += [np.full(nodes_flat.size, np.inf)]
            load = ca.MX(l_guess)
        p_d = lumped_vector(m, load)
        Dm = ca.DM(D)
        X = Xs * ca.repmat(Dm, 1, K + 1)
        useg = np.stack([ds.u[j * M: j * M + M + 1] for j in range(K)], axis=1)
        Xn, Yint, _ = Fint.map(K, MAP_PARALLELIZATION, MAP_THREADS)(X[:, :-1], ca.DM(useg), p_d)
        g_parts.append(ca.vec(Xs[:, 1:] - Xn / ca.repmat(Dm, 1, K)))
        Yhat = ca.horzcat(Yint, h(X[:, -1], float(ds.u[K * M]), p_d))
        N = Nu
        used.append(ds.head(Nu))
        sw = np.sqrt(channel_weights(m.i_t, m.i_f, ds.present)).reshape(3, 1)
        R = (ca.DM(np.nan_to_num(ds.y[:Nu]).T) - Yhat) * ca.repmat(ca.DM(sw), 1, N)
        r_parts.append(ca.vec(R))
        layout.append({"N": N, "n": m.n_states, "D": D, "l_scale": l_scale, "p_start": p_start,
                       "l_guess": l_guess, "K": K, "M": M, "Fint": Fint, "useg": useg,
                       "F": F, "Xs": Xs, "ls": ls if opts.estimate_load else None, "sw": sw,
                       "model": m, "h": h})
    # a first-order sensor lag (3.6) faster than the integration step is a stiff mode
    # the fixed-step scheme cannot follow (and below a grid step the data cannot tell
    # it from none): keep alpha where the scheme is stable
    if "alpha" in free_names:
        h_sub = min(ds.dt for ds in used) / n_sub_used
        k_a = free_names.index("alpha")
        a_min = h_sub * (ALPHA_MIN_STEPS_RK4 if opts.discretisation == "rk4" else 1.0)
        lbw[0][k_a] = max(lbw[0][k_a], a_min / scales["alpha"])
        lower["alpha"] = max(lower["alpha"], a_min)
        theta0["alpha"] = max(theta0["alpha"], 2 * a_min)
        w0_parts[0][k_a] = theta0["alpha"] / scales["alpha"]
    w = ca.vertcat(*w_parts)
    curvature = opts.state_curvature if opts.state_curvature is not None else not m0.is_linear
    if opts.derivatives == "blocks":
        nlp, deriv_opts = _block_nlp(w, th, layout, datasets, lumped_vector, N_total,
                                     curvature, MAP_PARALLELIZATION, MAP_THREADS)
        g = nlp["g"]
    else:
        g = ca.vertcat(*g_parts)
        r = ca.vertcat(*r_parts)
        obj = 0.5 * ca.dot(r, r) / N_total
        Jr = ca.jacobian(r, w)
        H = ca.mtimes(Jr.T, Jr) / N_total
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.shape[0])
        pp = ca.MX.sym("pp", 0)
        H_lag = lam_f * H
        if curvature:
            # exact curvature of the continuity constraints in the node states only, with
            # the parameters and loads frozen (see _block_nlp)
            bars = [ca.MX.sym(f"frozen{k}", v.shape[0]) for k, v in enumerate(frozen)]
            g_bar = ca.substitute([g], frozen, bars)[0]
            H_x = ca.hessian(ca.dot(lam_g, g_bar), w)[0]
            H_lag = H_lag + ca.substitute([H_x], bars, frozen)[0]
        hess = ca.Function("nlp_hess_l", [w, pp, lam_f, lam_g], [ca.triu(H_lag)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        nlp = {"x": w, "f": obj, "g": g}
        deriv_opts = {"hess_lag": hess}
    ipopt_opts = {
        "print_level": 0, "max_iter": opts.max_iter, "tol": opts.tol,
        "acceptable_tol": 1e-6, "mumps_pivot_order": 6, "sb": "yes",
        # the objective, (3.2) per sample, is 0.01-10: IPOPT's default initial barrier
        # (0.1) outweighs it for a parameter that rests near its bound (b1 ~ 0 in the
        # top gears), and the first steps threw the parameters tenfold off
        "mu_init": 1e-3,
        **opts.ipopt,
    }
    solver_opts = {"ipopt": ipopt_opts, "print_time": False, **deriv_opts}
    w0 = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in w0_parts])
    flat = _FlatCost(opts.progress)
    cb = _Progress(w.shape[0], g.shape[0], flat)
    solver_opts["iteration_callback"] = cb
    solver = ca.nlpsol("drvid_fit", "ipopt", nlp, solver_opts)
    build_s = time.perf_counter() - t_build
    t_solve = time.perf_counter()
    sol = solver(x0=w0, lbx=np.concatenate([np.ravel(a) for a in lbw]),
                 ubx=np.concatenate([np.ravel(a) for a in ubw]), lbg=0.0, ubg=0.0)
    solve_s = time.perf_counter() - t_solve
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    iters = int(stats.get("iter_count", -1))
    _log.info("%s: %s after %d iterations (NLP built in %.2f s, solved in %.2f s)",
              m0.name, status, iters, build_s, solve_s)
    wopt = np.asarray(sol["x"]).ravel()
    if flat.reached and status == "User_Requested_Stop":
        status = "Solved_To_Flat_Cost"
    if status not in SUCCESS_STATUSES or \
            not np.all(np.isfinite(wopt)):
        raise SolverError(_advice(status, iters))
    # unpack
    theta_s = wopt[:n_theta]
    theta = {nm: float(_from_decision(theta_s[k], scales[nm], nm in reciprocal))
             for k, nm in enumerate(free_names)}
    pos = n_theta
    states, loads, values_all, yhat_all, costs = [], [], [], [], []
    datasets = used
    for d, (m, ds) in enumerate(zip(models, datasets, strict=True)):
        lay = layout[d]
        N, n, D, K, M = lay["N"], lay["n"], lay["D"], lay["K"], lay["M"]
        nodes = wopt[pos:pos + n * (K + 1)].reshape(K + 1, n) * D
        pos += n * (K + 1)
        if opts.estimate_load:
            l_d = float(wopt[pos] * lay["l_scale"])
            pos += 1
        else:
            l_d = lay["l_guess"]
        pf = ca.Function("pvec", [th], [lumped_vector(m, ca.MX(l_d))])
        pv = np.asarray(pf(theta_s)).ravel()
        _, _, Xint = lay["Fint"].map(K)(nodes[:-1].T, lay["useg"], pv)
        Xs = np.vstack([np.asarray(Xint).T, nodes[-1:]])
        yhat = m.readings(Xs, ds.u[:N], pv, ds.cog_shift if m.has_cog_sensors else None)
        states.append(Xs)
        loads.append(l_d)
        values_all.append(m.values_from_vector(pv))
        yhat_all.append(yhat)
        costs.append(cost_32(ds.y, yhat, m.i_t, m.i_f))
    # uncertainty (Gauss-Newton at the optimum, single-shooting sensitivities)
    if opts.derivatives == "blocks":
        cov, kappa = _covariance_kkt(deriv_opts, wopt, g.shape[0], n_theta, models, datasets,
                                     layout, yhat_all, opts.estimate_load)
    else:
        cov, kappa = _covariance(models, datasets, free_names, scales, theta_s, lumped_vector,
                                 th, states, loads, opts, layout, n_sub_used)
    n_free = n_theta
    theta_std = {nm: float(np.sqrt(max(cov[k, k], 0.0))
                           * _decision_rate(theta_s[k], scales[nm], nm in reciprocal))
                 for k, nm in enumerate(free_names)}
    sd = np.sqrt(np.maximum(np.diag(cov[:n_free, :n_free]), 1e-300))
    corr = cov[:n_free, :n_free] / np.outer(sd, sd) if n_free else np.zeros((0, 0))
    # a parameter estimated through its reciprocal moves against its decision variable
    sign = np.array([-1.0 if nm in reciprocal else 1.0 for nm in free_names])
    corr = corr * np.outer(sign, sign) if n_free else corr
    load_std = []
    idx = n_free
    for m in models:
        idx += m.n_states
        if opts.estimate_load:
            load_std.append(float(np.sqrt(max(cov[idx, idx], 0.0))))
            idx += 1
        else:
            load_std.append(0.0)
    std_all = []
    for m in models:
        sd_d = {}
        for nm in names:
            if nm in fixed:
                sd_d[nm] = 0.0
            elif nm in splits:
                a, b = splits[nm]
                s_gear = gear_scale(family, m.i_t)
                ia, ib = free_names.index(a), free_names.index(b)
                var = (cov[ia, ia] * scales[a] ** 2 + cov[ib, ib] * (scales[b] * s_gear) ** 2
                       + 2 * cov[ia, ib] * scales[a] * scales[b] * s_gear)
                sd_d[nm] = float(np.sqrt(max(var, 0.0)))
            else:
                sd_d[nm] = theta_std[nm]
        std_all.append(sd_d)
    for d in range(len(models)):
        std_all[d]["l"] = load_std[d]
    return FitResult(
        model_name=m0.name, models=models, datasets=list(datasets), free_names=free_names,
        theta=theta, theta_std=theta_std, correlation=corr, values=values_all, std=std_all,
        fixed_names=sorted(fixed), loads=loads, load_std=load_std, states=states,
        y_hat=yhat_all, cost=float(sum(costs)), cost_per_log=costs, status=status,
        iterations=iters, build_s=build_s, solve_s=solve_s,
        discretisation=opts.discretisation, substeps=n_sub_used, split_names=splits,
        autocorrelation_factor=kappa,
        bounds={n: (float(lower[n]), float(upper[n]), float(scales[n])) for n in free_names},
    )


def _block_nlp(w, th, layout, datasets, lumped_vector, N_total, curvature, par, threads):
    """The NLP with derivatives assembled from per-interval blocks.

    Each shooting interval depends only on its node state, the free parameters and
    the log's load, so the constraint Jacobian and the Gauss-Newton Hessian
    (J_r^T J_r of the weighted residuals) are built from small dense blocks that
    one SX function computes per interval, ``map``-ped over the intervals, and
    placed at known positions: no sparsity detection over the whole NLP, which
    grows faster than the log length. With ``curvature`` the Lagrangian also gets
    the exact second derivative of the continuity constraints in the node states
    (parameters and loads frozen), block diagonal: it stops the Gauss-Newton
    2-cycles at the knees of backlash and clutch springs.
    """
    n_theta = th.shape[0]
    n_w = w.shape[0]
    lam_f = ca.MX.sym("lam_f")
    g_parts, f_terms, jac_vals, jac_rows, jac_cols = [], [], [], [], []
    grad_theta = ca.MX.zeros(n_theta, 1)
    grad_parts = []
    hes_vals, hes_rows, hes_cols = [], [], []
    hes_theta = ca.MX.zeros(n_theta * n_theta, 1)
    lam_parts = []
    lam_g_all = []
    row0 = 0
    col = n_theta
    for d, lay in enumerate(layout):
        m, F, M, K, D = lay["model"], lay["F"], lay["M"], lay["K"], lay["D"]
        n = m.n_states
        has_l = lay["ls"] is not None
        # the model's parameter vector from (theta, scaled load), evaluated on SX symbols
        # below (affine but for parameters estimated through their reciprocal)
        l_s = ca.MX.sym("l")
        load = l_s * lay["l_scale"] if has_l else ca.MX(lay["l_guess"])
        pfun = ca.Function("p_of_theta", [th, l_s], [lumped_vector(m, load)])
        # per-interval SX block
        xs = ca.SX.sym("xs", n)
        useg = ca.SX.sym("u", M + 1)
        yseg = ca.SX.sym("y", 3, M)
        ths = ca.SX.sym("th", n_theta)
        lss = ca.SX.sym("ls")
        lam = ca.SX.sym("lam", n)
        lf = ca.SX.sym("lf")
        p = pfun(ths, lss)
        xk = ca.DM(D) * xs
        ys = []
        for k in range(M):
            ys.append(lay["h"](xk, useg[k], p))
            xk = F(xk, useg[k], useg[k + 1], p)
        xnext = xk / ca.DM(D)
        sw = ca.DM(lay["sw"])
        r = ca.vec((yseg - ca.horzcat(*ys)) * ca.repmat(sw, 1, M))
        v = ca.vertcat(xs, ths, lss) if has_l else ca.vertcat(xs, ths)
        V = v.shape[0]
        Jg = ca.jacobian(xnext, v)
        Jr = ca.jacobian(r, v)
        grad = ca.gradient(0.5 * ca.sumsqr(r), v) / N_total     # reverse mode: cheap
        Hl = lf * ca.mtimes(Jr.T, Jr) / N_total
        if curvature:
            Cxx = -ca.hessian(ca.dot(lam, xnext), xs)[0]
            Hl = Hl + ca.diagcat(Cxx, ca.SX.zeros(V - n, V - n))
        fe = ca.Function("interval_eval", [xs, useg, yseg, ths, lss], [xnext, r])
        jmask = (ca.DM.ones(Jg.sparsity()).full() != 0).ravel(order="F")
        fj = ca.Function("interval_jac", [xs, useg, yseg, ths, lss],
                         [ca.vec(ca.densify(-Jg))])
        fgr = ca.Function("interval_grad", [xs, useg, yseg, ths, lss], [ca.densify(grad)])
        fh = ca.Function("interval_hess", [xs, useg, yseg, ths, lss, lam, lf], [ca.vec(Hl)])
        # final node: its own residual
        xK = ca.SX.sym("xK", n)
        rK = (ca.DM(np.nan_to_num(datasets[d].y[K * M]))
              - lay["h"](ca.DM(D) * xK, float(datasets[d].u[K * M]), p)) * sw
        vK = ca.vertcat(xK, ths, lss) if has_l else ca.vertcat(xK, ths)
        JK = ca.jacobian(rK, vK)
        fK = ca.Function("final_node", [xK, ths, lss],
                         [ca.dot(rK, rK), ca.mtimes(JK.T, rK) / N_total])
        fKh = ca.Function("final_node_hess", [xK, ths, lss, lf],
                          [ca.vec(lf * ca.mtimes(JK.T, JK) / N_total)])
        # MX: mapped over the intervals
        Xs = lay["Xs"]
        lsym = lay["ls"] if has_l else ca.MX(0.0)
        U = ca.DM(lay["useg"])
        # columns kM..kM+M-1 belong to interval k; a missing speed has weight 0 (sw)
        Y = ca.DM(np.nan_to_num(datasets[d].y[:K * M]).T)
        Xn, R = fe.map(K, par, threads)(Xs[:, :-1], U, Y, th, lsym)
        g_parts.append(ca.vec(Xs[:, 1:] - Xn))
        rK2, gK = fK(Xs[:, -1], th, lsym)
        HK = fKh(Xs[:, -1], th, lsym, lam_f)
        f_terms.append(0.5 * (ca.sumsqr(R) + rK2) / N_total)
        JG = fj.map(K, par, threads)(Xs[:, :-1], U, Y, th, lsym)
        GR = fgr.map(K, par, threads)(Xs[:, :-1], U, Y, th, lsym)
        lam_d = ca.MX.sym(f"lam{d}", n, K)
        lam_parts.append(lam_d)
        HL = fh.map(K, par, threads)(Xs[:, :-1], U, Y, th, lsym, lam_d,
                                     ca.repmat(lam_f, 1, K))
        # global indices of the local variables of interval k
        x_off = col
        l_idx = col + n * (K + 1)
        ks = np.arange(K)
        loc = np.empty((K, V), dtype=np.int64)
        loc[:, :n] = x_off + n * ks[:, None] + np.arange(n)[None, :]
        loc[:, n:n + n_theta] = np.arange(n_theta)[None, :]
        if has_l:
            loc[:, -1] = l_idx
        # constraint Jacobian: -dxnext/dv (column-major per interval), identity at k+1
        ii, jj = np.meshgrid(np.arange(n), np.arange(V), indexing="ij")
        ii, jj = ii.ravel(order="F"), jj.ravel(order="F")
        # only the structural nonzeros of the interval Jacobian
        rows = row0 + n * ks[:, None] + ii[None, jmask]
        cols = loc[:, jj[jmask]]
        jsel = (np.arange(K)[:, None] * (n * V) + np.flatnonzero(jmask)[None, :]).ravel()
        jac_vals.append(ca.vec(JG)[jsel.tolist()])
        jac_rows.append(rows.ravel())
        jac_cols.append(cols.ravel())
        jac_vals.append(ca.MX(np.ones(n * K)))
        jac_rows.append((row0 + n * ks[:, None] + np.arange(n)[None, :]).ravel())
        jac_cols.append((x_off + n * (ks[:, None] + 1) + np.arange(n)[None, :]).ravel())
        # gradient: node entries unique, parameter and load entries summed
        grad_theta = grad_theta + ca.sum2(GR[n:n + n_theta, :]) + gK[n:n + n_theta]
        gl = [ca.sum2(GR[V - 1, :]) + gK[V - 1]] if has_l else []
        grad_parts.append((x_off, ca.vertcat(ca.vec(GR[:n, :]), gK[:n], *gl)))
        # Hessian: upper triangle in global order; entries that touch node states are
        # unique per interval, parameter/load entries are summed over intervals
        aa, bb = np.meshgrid(np.arange(V), np.arange(V), indexing="ij")
        aa, bb = aa.ravel(order="F"), bb.ravel(order="F")
        touch_x = (aa < n) | (bb < n)
        ga, gb = loc[:, aa], loc[:, bb]
        keep = touch_x[None, :] & (ga <= gb)
        sel = np.flatnonzero(keep.ravel())
        hes_vals.append(ca.vec(HL)[sel.tolist()])
        hes_rows.append(ga.ravel()[sel])
        hes_cols.append(gb.ravel()[sel])
        # final node block
        locK = np.concatenate([x_off + n * K + np.arange(n), np.arange(n_theta),
                               [l_idx] if has_l else []]).astype(np.int64)
        gaK, gbK = locK[aa], locK[bb]
        keepK = touch_x & (gaK <= gbK)
        hes_vals.append(HK[np.flatnonzero(keepK).tolist()])
        hes_rows.append(gaK[keepK])
        hes_cols.append(gbK[keepK])
        # parameter/load blocks (local indices >= n), summed
        par_idx = [q for q in range(len(aa)) if not touch_x[q]]
        Hpar = ca.sum2(HL[par_idx, :]) + HK[par_idx]
        for q_pos, q in enumerate(par_idx):
            a, b = aa[q], bb[q]
            ga_, gb_ = (a - n, b - n)
            if a < n + n_theta and b < n + n_theta:
                if ga_ <= gb_:
                    hes_theta[ga_ + n_theta * gb_] += Hpar[q_pos]
            else:
                gA = (a - n) if a < n + n_theta else l_idx
                gB = (b - n) if b < n + n_theta else l_idx
                if gA <= gB:
                    hes_vals.append(Hpar[q_pos])
                    hes_rows.append(np.array([gA]))
                    hes_cols.append(np.array([gB]))
        row0 += n * K
        col = l_idx + (1 if has_l else 0)
        lam_g_all.append(lam_d)
    # theta block
    ta, tb = np.meshgrid(np.arange(n_theta), np.arange(n_theta), indexing="ij")
    ta, tb = ta.ravel(order="F"), tb.ravel(order="F")
    up = np.flatnonzero(ta <= tb)
    if n_theta:
        hes_vals.append(hes_theta[up.tolist()])
        hes_rows.append(ta[up])
        hes_cols.append(tb[up])
    g = ca.vertcat(*g_parts)
    f = sum(f_terms[1:], f_terms[0])
    pp = ca.MX.sym("pp", 0)
    J = _assemble(jac_vals, jac_rows, jac_cols, g.shape[0], n_w)
    grad = ca.MX.zeros(n_w, 1)
    pieces = [grad_theta]
    pos = n_theta
    for x_off, gpart in grad_parts:
        assert x_off == pos
        pieces.append(gpart)
        pos += gpart.shape[0]
    grad = ca.vertcat(*pieces)
    lam_g = ca.vertcat(*[ca.vec(lg) for lg in lam_g_all])
    H = _assemble(hes_vals, hes_rows, hes_cols, n_w, n_w)
    jac_fn = ca.Function("nlp_jac_g", [w, pp], [ca.densify(g), J], ["x", "p"], ["g", "jac_g_x"])
    # dense: the solver interface copies the output's nonzeros into an nx-long buffer
    grad_fn = ca.Function("nlp_grad_f", [w, pp], [f, ca.densify(grad)], ["x", "p"],
                          ["f", "grad_f_x"])
    hess_fn = ca.Function("nlp_hess_l", [w, pp, lam_f, lam_g], [H],
                          ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return {"x": w, "f": f, "g": g}, {"jac_g": jac_fn, "grad_f": grad_fn, "hess_lag": hess_fn}


def _assemble(vals: list, rows: list, cols: list, nrow: int, ncol: int) -> ca.MX:
    """A sparse MX matrix from nonzero values and their (unique) positions."""
    v = ca.vertcat(*[ca.vec(x) for x in vals])
    r = np.concatenate([np.asarray(x, dtype=np.int64).ravel() for x in rows])
    c = np.concatenate([np.asarray(x, dtype=np.int64).ravel() for x in cols])
    order = np.lexsort((r, c))             # column-compressed order
    sp = ca.Sparsity.triplet(nrow, ncol, r[order].tolist(), c[order].tolist())
    if sp.nnz() != len(r):
        raise RuntimeError("duplicate entries in an assembled derivative")
    return ca.MX(sp, v[order.tolist()])


def _interval_function(model: DrivelineModel, F: ca.Function, M: int,
                       h: ca.Function | None = None) -> ca.Function:
    """M grid steps of ``F`` as one shooting interval: (x, u[0..M], p) ->
    (x_end, readings ``h`` (default the model's) at the M start-of-step states, those
    states)."""
    h = h if h is not None else model.h
    x = ca.SX.sym("x", model.n_states)
    useg = ca.SX.sym("u", M + 1)
    p = ca.SX.sym("p", len(model.param_names))
    xk, ys, xs = x, [], []
    for s in range(M):
        xs.append(xk)
        ys.append(h(xk, useg[s], p))
        xk = F(xk, useg[s], useg[s + 1], p)
    return ca.Function("interval", [x, useg, p], [xk, ca.horzcat(*ys), ca.horzcat(*xs)])


#: Euler's global error is O(h) (3.1): sub-steps make its step at most this long [s],
#: the 1 kHz the thesis used
EULER_MAX_STEP = 1e-3


def default_substeps(model: DrivelineModel, p: np.ndarray, h: float, method: str,
                     x0: np.ndarray | None = None) -> int:
    """Sub-steps per grid interval: enough for stability, and for Euler also for accuracy."""
    n = stable_substeps(model, p, h, method, x0)
    if method == "euler":
        n = max(n, int(np.ceil(h / EULER_MAX_STEP - 1e-9)))
    return n


def _to_decision(value: float, scale: float, reciprocal: bool) -> float:
    """The scaled decision variable of a parameter value (``scale / value`` for a
    parameter estimated through its reciprocal, else ``value / scale``)."""
    if reciprocal:
        return scale / value if value > 0 else float("inf")
    return value / scale


def _from_decision(v, scale: float, reciprocal: bool):
    """Inverse of :func:`_to_decision` (floats and CasADi symbols)."""
    return scale / v if reciprocal else v * scale


def _decision_rate(v: float, scale: float, reciprocal: bool) -> float:
    """|d value / d decision| at the decision value ``v`` (for the standard deviation)."""
    return scale / (v * v) if reciprocal else scale


def _all_splits() -> list[tuple[str, str]]:
    return [v for fam in GEAR_SPLITS.values() for v in fam.values()]


def _split_start(veh: Vehicle, family: str, prop: bool) -> dict[str, float]:
    ph, i_f = veh.physical, veh.i_f
    j_out = ph["J_t2"] + (0.0 if prop else ph["J_f"] / i_f**2)
    b_out = ph["b_t2"] + (0.0 if prop else ph["b_f"] / i_f**2)
    return {"J_in": ph["J_m"] + ph["J_t1"], "J_out": j_out, "J_t1": ph["J_t1"],
            "b_in": ph["b_t1"], "b_out": b_out, "b_t1": ph["b_t1"]}


def split_parameter_info(name: str) -> tuple[str, str]:
    """(unit, description) of a gear-independent parameter of a joint multi-gear fit."""
    return SPLIT_INFO[name]


def _advice(status: str, iters: int) -> str:
    tips = {
        "Maximum_Iterations_Exceeded": "raise the iteration limit or start closer "
                                       "(--init params.yaml from a simpler model)",
        "Infeasible_Problem_Detected": "the continuity constraints cannot be met: check the "
                                       "gear and the column units, or fix poorly known "
                                       "parameters with --fix",
        "Restoration_Failed": "the solver lost feasibility: try --discretisation rk4, more "
                              "sub-steps, or a better start (--init)",
        "Invalid_Number_Detected": "the model produced NaN/inf: a parameter reached a "
                                   "non-physical value; fix it with --fix NAME=VALUE",
    }
    tip = tips.get(status, "check the data with `drvid inspect`, or start from a simpler "
                           "model's fit with --init")
    return f"estimation failed: IPOPT status {status} after {iters} iterations; {tip}"


def autocorrelation_time(e: np.ndarray, max_lag: int = 400) -> float:
    """Integrated autocorrelation time 1 + 2 sum rho_k (Sokal's window, rho < 0.05 stop)."""
    e = e - e.mean()
    v = float(np.dot(e, e))
    if v <= 0 or len(e) < 10:
        return 1.0
    n = len(e)
    f = np.fft.rfft(e, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: min(max_lag, n - 1) + 1] / v
    tau = 1.0
    for k in range(1, len(ac)):
        if ac[k] < 0.05:
            break
        tau += 2 * ac[k]
    return float(tau)


def _covariance_kkt(deriv: dict, wopt: np.ndarray, n_g: int, n_theta: int, models, datasets,
                    layout, yhat_all, estimate_load: bool):
    """Covariance of (scaled free parameters, per log: x0 and load) from the KKT matrix.

    For least squares under the continuity constraints, the Gauss-Newton covariance
    of the decision variables is s^2 times the (1,1) block of the inverse of
    [[J_r^T J_r, A^T], [A, 0]] (A the constraint Jacobian): the parameter
    uncertainty with the states eliminated, without re-simulating. Returned in the
    layout of :func:`_covariance`: theta scaled, x0 and loads physical.
    """
    import scipy.sparse as sps
    import scipy.sparse.linalg as spla

    n_w = wopt.size
    Hu = deriv["hess_lag"](wopt, [], 1.0, np.zeros(n_g)).sparse()
    H = (Hu + Hu.T - sps.diags(Hu.diagonal())).tocsc()
    A = deriv["jac_g"](wopt, [])[1].sparse().tocsc()
    reg = 1e-12 * max(1.0, float(np.max(np.abs(H.diagonal()))))
    KKT = sps.bmat([[H + reg * sps.eye(n_w), A.T], [A, -reg * sps.eye(n_g)]], format="csc")
    # variables of interest and their physical scale
    idx, scale = list(range(n_theta)), [1.0] * n_theta
    col = n_theta
    for lay in layout:
        n, K = lay["n"], lay["K"]
        idx += list(range(col, col + n))
        scale += list(lay["D"])
        col += n * (K + 1)
        if estimate_load:
            idx.append(col)
            scale.append(lay["l_scale"])
            col += 1
    # banded order: node states and their continuity rows interleaved along time, the
    # loads and parameters last (an arrow matrix: factorises with little fill-in)
    order, col, row = [], n_theta, n_w
    tail = []
    for lay in layout:
        n, K = lay["n"], lay["K"]
        for k in range(K + 1):
            order.extend(range(col + n * k, col + n * (k + 1)))
            if k < K:
                order.extend(range(row + n * k, row + n * (k + 1)))
        col += n * (K + 1)
        row += n * K
        if estimate_load:
            tail.append(col)
            col += 1
    order = np.array(order + tail + list(range(n_theta)), dtype=np.int64)
    rhs = np.zeros((n_w + n_g, len(idx)))
    rhs[idx, np.arange(len(idx))] = 1.0
    try:
        lu = spla.splu(KKT[order][:, order], permc_spec="NATURAL", diag_pivot_thresh=0.0)
        sol = np.empty_like(rhs)
        sol[order] = lu.solve(rhs[order])
        C = sol[idx, :]
    except RuntimeError:
        C = np.full((len(idx), len(idx)), np.nan)
    # residual variance (weighted (3.2) residuals) and their autocorrelation time
    res, kappas, n_res = [], [], 0
    for m, ds, yh in zip(models, datasets, yhat_all, strict=True):
        e = np.nan_to_num(ds.y - yh) * np.sqrt(channel_weights(m.i_t, m.i_f, ds.present))
        res.append(e)
        n_res += e.shape[0] * int(ds.present.sum())
        for c in np.flatnonzero(ds.present):
            kappas.append((autocorrelation_time(e[:, c]), float(np.sum(e[:, c] ** 2))))
    ssq = sum(float(np.sum(e * e)) for e in res)
    N_total = sum(len(ds.t) for ds in datasets)
    s2 = ssq / max(1, n_res - len(idx))
    total = sum(w for _, w in kappas) or 1.0
    kappa = sum(k * w for k, w in kappas) / total
    sc = np.asarray(scale)
    cov = C * s2 * kappa / N_total * np.outer(sc, sc)
    return cov, kappa


def _covariance(models, datasets, free_names, scales, theta_s, lumped_vector, th, states, loads,
                opts, layout, n_sub):
    """Covariance of (scaled free parameters, per log: x0 and load) by Gauss-Newton."""
    n_theta = len(free_names)
    blocks = []
    resid = []
    kappas = []
    n_cols = n_theta + sum(m.n_states + (1 if opts.estimate_load else 0) for m in models)
    col = n_theta
    for d, (m, ds) in enumerate(zip(models, datasets, strict=True)):
        N = len(ds.t)
        x0 = ca.MX.sym("x0", m.n_states)
        lsym = ca.MX.sym("l")
        p_d = lumped_vector(m, lsym)
        F = discrete_step(m, opts.discretisation, ds.dt, n_sub)
        Fa = F.mapaccum("acc", N - 1)
        Xt = Fa(x0, ca.DM(ds.u[:-1]).T, ca.DM(ds.u[1:]).T, p_d)
        X = ca.horzcat(x0, Xt)
        h = m.reading_function(ds.cog_shift) if m.has_cog_sensors else m.h
        Y = h.map(N)(X, ca.DM(ds.u).T, p_d)
        sw = np.sqrt(channel_weights(m.i_t, m.i_f, ds.present)).reshape(3, 1)
        R = ca.vec((ca.DM(np.nan_to_num(ds.y).T) - Y) * ca.repmat(ca.DM(sw), 1, N))
        args = [th, x0, lsym]
        Jf = ca.Function("jr", args, [R, ca.jacobian(R, ca.vertcat(*args))])
        x0v = states[d][0]
        rv, Jv = Jf(theta_s, x0v, loads[d])
        rv = np.asarray(rv).ravel()
        Jv = np.asarray(Jv)
        J_full = np.zeros((len(rv), n_cols))
        J_full[:, :n_theta] = Jv[:, :n_theta]
        J_full[:, col:col + m.n_states] = Jv[:, n_theta:n_theta + m.n_states]
        col += m.n_states
        if opts.estimate_load:
            J_full[:, col] = Jv[:, -1]
            col += 1
        blocks.append(J_full)
        resid.append(rv)
        Rm = rv.reshape(N, 3)
        for c in range(3):
            kappas.append((autocorrelation_time(Rm[:, c]), float(np.sum(Rm[:, c] ** 2))))
    J = np.vstack(blocks)
    r = np.concatenate(resid)
    dof = max(1, len(r) - n_cols)
    s2 = float(np.dot(r, r)) / dof
    total = sum(w for _, w in kappas) or 1.0
    kappa = sum(k * w for k, w in kappas) / total
    JTJ = J.T @ J
    try:
        cov = np.linalg.pinv(JTJ, rcond=1e-12) * s2 * kappa
    except np.linalg.LinAlgError:
        cov = np.full((n_cols, n_cols), np.nan)
    return cov, kappa
