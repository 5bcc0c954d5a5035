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

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import InputError, ModelError, SolverError
from .models import DrivelineModel, build_model
from .simulate import discrete_step, stable_substeps
from .vehicle import Vehicle, load_vehicle

#: relative standard deviation above which a parameter is flagged
POORLY_DETERMINED = 0.2
_EXTRA_IPOPT: dict = {}
#: how the shooting intervals are evaluated (CasADi map): threads use both cores
MAP_PARALLELIZATION = "serial"
MAP_THREADS = 2

#: gear-dependent lumped parameters in a joint fit over gears: name ->
#: (constant part, part times s(gear)), s = 1/i_t^2 (Model 1 family) or i_t^2 (Model 2/3)
_GEAR_SPLITS = {
    "model1": {"J1": ("J_in", "J_out"), "b1": ("b_in", "b_out")},
    "clutch": {"J2": ("J_out", "J_t1"), "b2": ("b_out", "b_t1")},
}
_SPLIT_INFO = {
    "J_in": ("kg m^2", "engine and transmission input side, J_m + J_t1"),
    "J_out": ("kg m^2", "transmission output side and final drive, referred to the "
              "transmission output, J_t2 + J_f/i_f^2"),
    "J_t1": ("kg m^2", "transmission input side J_t1 (6.11)"),
    "b_in": ("Nm s/rad", "viscous friction, transmission input side b_t1"),
    "b_out": ("Nm s/rad", "viscous friction, output side b_t2 + b_f/i_f^2"),
    "b_t1": ("Nm s/rad", "viscous friction, transmission input side b_t1 (6.12)"),
}


@dataclass
class Dataset:
    """One log's data on a uniform grid, as the estimator takes it."""

    t: np.ndarray            # (N,) s
    y: np.ndarray            # (N, 3) engine, transmission, wheel speed [rad/s]
    u: np.ndarray            # (N,) M_m - M_fr:m [Nm]
    gear: int
    name: str = "log"

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @classmethod
    def from_prepared(cls, prep) -> Dataset:
        """From a :class:`driveline_id.preprocess.Prepared`."""
        return cls(np.asarray(prep.t), np.asarray(prep.y), np.asarray(prep.u), int(prep.gear),
                   str(getattr(prep, "source", "log")))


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

    @property
    def wall_s(self) -> float:
        return self.build_s + self.solve_s

    @property
    def success(self) -> bool:
        return self.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")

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
    """Cost (3.2) of outputs ``y_hat`` against measurements ``y``, both (N, 3)."""
    e = np.asarray(y) - np.asarray(y_hat)
    return float(np.sum(e * e * cost_weights(i_t, i_f)))


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
    """Fit % per channel, 100 (1 - ||y - y_hat|| / ||y - mean(y)||) (DESIGN section 4)."""
    y = np.asarray(y)
    num = np.linalg.norm(y - y_hat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return 100.0 * (1.0 - num / np.where(den > 0, den, np.nan))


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
        self.report(self.it, f, float(np.max(np.abs(g))) if g.size else 0.0)
        self.it += 1
        return [0]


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
    # the transmission shaft from the engine speed: the transmission sensor lags (3.6)
    # and a lagged guess would start the clutch far from continuity
    speeds = {"theta_m_dot": ym, "theta_t_dot": ym / model.i_t, "theta_p_dot": ym / model.i_t,
              "theta_w_dot": yw, "transmission_sensor": yt}
    for k, n in enumerate(names):
        if n in speeds:
            X[:, k] = speeds[n]
    # torsions from the stationary point at each wheel speed, shifted by the deviation of
    # the torque from its stationary value (the shafts carry u, seen through the ratios)
    try:
        x_lo, u_lo = model.stationary_point(p, float(np.median(yw)))
    except ModelError:
        return X
    for k, n in enumerate(names):
        if n.endswith("torsion"):
            X[:, k] = x_lo[k]
    return X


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
    family = "clutch" if m0.structure["clutch"] else "model1"
    splits = {}
    if len(gear_ratios) > 1:
        splits = {k: v for k, v in _GEAR_SPLITS[family].items() if k in names and k not in fixed}
    # starting values: vehicle physical set, overridden by --init
    start = m0.default_values()
    start.update({k: v for k, v in opts.init.items() if k in start})
    start.update(opts.fix)
    phys_start = _split_start(veh, family, m0.structure["propeller"])
    for k, v in opts.init.items():
        if k in phys_start:
            phys_start[k] = v
    free_names: list[str] = []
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
    n_theta = len(free_names)
    th = ca.MX.sym("theta", n_theta)
    th_phys = {nm: th[k] * scales[nm] for k, nm in enumerate(free_names)}

    def lumped_vector(model: DrivelineModel, load) -> ca.MX:
        s_gear = 1.0 / model.i_t**2 if family == "model1" else model.i_t**2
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
    w0_parts.append(np.array([theta0[n] / scales[n] for n in free_names]))
    lbw.append(np.array([lower[n] / scales[n] for n in free_names]))
    ubw.append(np.array([upper[n] / scales[n] for n in free_names]))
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
            s_gear = 1.0 / m.i_t**2 if family == "model1" else m.i_t**2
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
        Fint = _interval_function(m, F, M)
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
        Yhat = ca.horzcat(Yint, m.g(X[:, -1], p_d))
        N = Nu
        used.append(Dataset(ds.t[:Nu], ds.y[:Nu], ds.u[:Nu], ds.gear, ds.name))
        sw = np.sqrt(cost_weights(m.i_t, m.i_f)).reshape(3, 1)
        R = (ca.DM(ds.y[:Nu].T) - Yhat) * ca.repmat(ca.DM(sw), 1, N)
        r_parts.append(ca.vec(R))
        layout.append({"N": N, "n": m.n_states, "D": D, "l_scale": l_scale, "p_start": p_start,
                       "l_guess": l_guess, "K": K, "M": M, "Fint": Fint, "useg": useg})
    w = ca.vertcat(*w_parts)
    g = ca.vertcat(*g_parts)
    r = ca.vertcat(*r_parts)
    obj = 0.5 * ca.dot(r, r) / N_total
    Jr = ca.jacobian(r, w)
    H = ca.mtimes(Jr.T, Jr) / N_total
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", g.shape[0])
    pp = ca.MX.sym("pp", 0)
    H_lag = lam_f * H
    if (opts.state_curvature if opts.state_curvature is not None else not m0.is_linear):
        # exact curvature of the continuity constraints in the node states only, with the
        # parameters and loads frozen: block diagonal, cheap to build, and it stops the
        # Gauss-Newton 2-cycles at the knees of backlash and clutch springs
        bars = [ca.MX.sym(f"frozen{k}", v.shape[0]) for k, v in enumerate(frozen)]
        g_bar = ca.substitute([g], frozen, bars)[0]
        H_x = ca.hessian(ca.dot(lam_g, g_bar), w)[0]
        H_lag = H_lag + ca.substitute([H_x], bars, frozen)[0]
    hess = ca.Function("nlp_hess_l", [w, pp, lam_f, lam_g], [ca.triu(H_lag)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    nlp = {"x": w, "f": obj, "g": g}
    ipopt_opts = {
        "print_level": 0, "max_iter": opts.max_iter, "tol": opts.tol,
        "acceptable_tol": 1e-6, "mumps_pivot_order": 6, "sb": "yes",
        "mu_strategy": "adaptive", **_EXTRA_IPOPT,
    }
    solver_opts = {"ipopt": ipopt_opts, "print_time": False, "hess_lag": hess}
    w0 = np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in w0_parts])
    if opts.progress is not None:
        cb = _Progress(w.shape[0], g.shape[0], opts.progress)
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
    wopt = np.asarray(sol["x"]).ravel()
    if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level") or \
            not np.all(np.isfinite(wopt)):
        raise SolverError(_advice(status, iters))
    # unpack
    theta_s = wopt[:n_theta]
    theta = {nm: float(theta_s[k] * scales[nm]) for k, nm in enumerate(free_names)}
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
        yhat = np.asarray(m.g.map(N)(Xs.T, pv)).T
        states.append(Xs)
        loads.append(l_d)
        values_all.append(m.values_from_vector(pv))
        yhat_all.append(yhat)
        costs.append(cost_32(ds.y, yhat, m.i_t, m.i_f))
    # uncertainty (Gauss-Newton at the optimum, single-shooting sensitivities)
    cov, kappa = _covariance(models, datasets, free_names, scales, theta_s, lumped_vector, th,
                             states, loads, opts, layout, n_sub_used)
    n_free = n_theta
    theta_std = {nm: float(np.sqrt(max(cov[k, k], 0.0)) * scales[nm])
                 for k, nm in enumerate(free_names)}
    sd = np.sqrt(np.maximum(np.diag(cov[:n_free, :n_free]), 1e-300))
    corr = cov[:n_free, :n_free] / np.outer(sd, sd) if n_free else np.zeros((0, 0))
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
                s_gear = 1.0 / m.i_t**2 if family == "model1" else m.i_t**2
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
    )


def _interval_function(model: DrivelineModel, F: ca.Function, M: int) -> ca.Function:
    """M grid steps of ``F`` as one shooting interval: (x, u[0..M], p) ->
    (x_end, outputs at the M start-of-step states, those states)."""
    x = ca.SX.sym("x", model.n_states)
    useg = ca.SX.sym("u", M + 1)
    p = ca.SX.sym("p", len(model.param_names))
    xk, ys, xs = x, [], []
    for s in range(M):
        xs.append(xk)
        ys.append(model.g(xk, p))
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


def _all_splits() -> list[tuple[str, str]]:
    return [v for fam in _GEAR_SPLITS.values() for v in fam.values()]


def _split_start(veh: Vehicle, family: str, prop: bool) -> dict[str, float]:
    ph, i_f = veh.physical, veh.i_f
    j_out = ph["J_t2"] + (0.0 if prop else ph["J_f"] / i_f**2)
    b_out = ph["b_t2"] + (0.0 if prop else ph["b_f"] / i_f**2)
    return {"J_in": ph["J_m"] + ph["J_t1"], "J_out": j_out, "J_t1": ph["J_t1"],
            "b_in": ph["b_t1"], "b_out": b_out, "b_t1": ph["b_t1"]}


def split_parameter_info(name: str) -> tuple[str, str]:
    """(unit, description) of a gear-independent parameter of a joint multi-gear fit."""
    return _SPLIT_INFO[name]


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


def _autocorrelation_time(e: np.ndarray, max_lag: int = 400) -> float:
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
        Y = m.g.map(N)(X, p_d)
        sw = np.sqrt(cost_weights(m.i_t, m.i_f)).reshape(3, 1)
        R = ca.vec((ca.DM(ds.y.T) - Y) * ca.repmat(ca.DM(sw), 1, N))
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
            kappas.append((_autocorrelation_time(Rm[:, c]), float(np.sum(Rm[:, c] ** 2))))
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
