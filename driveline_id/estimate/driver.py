"""The fit: one multiple-shooting NLP per pass, solved by IPOPT, and for cog-wheel
sensors the alternation between the fit and the data's sensor timing."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from ..errors import CyclingError, InputError, SolverError
from ..models import DrivelineModel, build_model
from ..vehicle import Vehicle, load_vehicle
from .blocks import block_nlp
from .covariance import correlation, kkt_covariance, load_std, lumped_std
from .dataset import Dataset
from .layout import NlpLayout
from .metrics import cost_32
from .options import FitOptions, state_curvature_of
from .parameters import FreeParameters, free_parameters
from .progress import _FlatCost, _Progress
from .reference import ad_covariance, ad_nlp
from .result import SUCCESS_STATUSES, FitResult
from .shooting import ShootingLog, shooting_log, start_and_bounds, unknowns

_log = logging.getLogger(__package__)  # the name the estimator has always logged under

#: the sensor timing of a fit with cog-wheel sensors is settled when no sensor's
#: reciprocal cogs (the delay per unit of 1/speed) moved by more than this many of its
#: standard deviations from the timing the data were prepared with
COG_SETTLE_STD = 0.3
#: IPOPT's initial barrier parameter in a warm-started pass
WARM_MU_INIT = 1e-6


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
    return continue_cog_passes(model_name, res, vehicle=vehicle, options=opts, ratios=ratios)


def continue_cog_passes(model_name: str, res: FitResult, *, vehicle: Vehicle | None = None,
                        options: FitOptions | None = None,
                        ratios: Sequence[dict] | None = None) -> FitResult:
    """The sensor-timing alternation of :func:`fit` from its pass ``res``, fitted with
    ``options`` on the data as ``res`` holds them: the data prepared with the cogs it
    found and fitted again, warm-started from the last pass, until the timing settles
    or ``options.cog_passes`` passes, those of ``res`` included, are done (a model
    without cog-wheel sensors: ``res`` itself).

    Raises
    ------
    SolverError
        A pass failed, and ``options.settle_on_best`` does not let the previous one
        stand.
    """
    opts = options or FitOptions()
    if not res.models[0].has_cog_sensors or not all(d.can_reshift for d in res.datasets):
        return res
    build_s, solve_s, iters = res.build_s, res.solve_s, res.iterations
    for _ in range(max(0, opts.cog_passes - res.cog_passes)):
        cogs = {out: res.values[0][name] for out, name in res.models[0].cog_parameters.items()}
        if _cog_timing_settled(res, cogs):
            break
        shifted = [d.reshifted(cogs) for d in res.datasets]
        # a warm start sits near the optimum: a small barrier keeps it there
        warm = replace(opts, init={**opts.init, **res.theta}, initial_states=res.states,
                       ipopt={"mu_init": WARM_MU_INIT, **opts.ipopt})
        try:
            nxt = _fit_pass(model_name, shifted, vehicle=vehicle, options=warm, ratios=ratios)
        except SolverError as exc:
            if not opts.settle_on_best:
                raise
            # a refit that is only compared with the model it extends: the converged
            # pass stands, its timing a pass short of settled (the reading model takes
            # the difference)
            _log.info("%s: cog pass failed (%s); the previous pass stands", model_name, exc)
            break
        nxt.cog_passes = res.cog_passes + 1
        res = nxt
        build_s, solve_s, iters = build_s + res.build_s, solve_s + res.solve_s, \
            iters + res.iterations
    res.build_s, res.solve_s, res.iterations = build_s, solve_s, iters
    return res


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
    models = _models(model_name, datasets, veh, ratios)
    params = free_parameters(models, opts, veh)
    theta_start = params.decision_start()
    theta_lower, theta_upper = params.decision_bounds()
    logs = [shooting_log(m, ds, params, opts, d)
            for d, (m, ds) in enumerate(zip(models, datasets, strict=True))]
    n_sub = max([1] + [log.substeps for log in logs])
    # a first-order sensor lag (3.6) faster than the integration step is a stiff mode
    # the fixed-step scheme cannot follow (and below a grid step the data cannot tell
    # it from none): keep alpha where the scheme is stable
    h_sub = min(log.data.dt for log in logs) / n_sub
    params.keep_alpha_stable(theta_lower, theta_start, h_sub, opts.discretisation)
    layout = NlpLayout.build(params.n_theta, [(log.n_states, log.n_intervals) for log in logs],
                             opts.estimate_load)
    syms = unknowns(params.symbol, logs, opts.estimate_load)
    w0, lbw, ubw = start_and_bounds(theta_start, theta_lower, theta_upper, logs,
                                    opts.estimate_load)
    # cost (3.2) per sample of the logs as given (a log's last samples short of a
    # shooting interval count too)
    n_total = sum(len(ds.t) for ds in datasets)
    curvature = state_curvature_of(opts.state_curvature, models[0])
    if opts.derivatives == "blocks":
        nlp, deriv_opts = block_nlp(syms, params, logs, layout, n_total, curvature)
    else:
        nlp, deriv_opts = ad_nlp(syms, params, logs, n_total, curvature)
    assert (nlp["x"].shape[0], nlp["g"].shape[0]) == (layout.n_w, layout.n_g)
    sol = _solve(nlp, deriv_opts, opts, (w0, lbw, ubw), t_build, models[0].name, n_total)
    theta_s = sol.decision[layout.theta]
    traj = _trajectories(params, logs, layout, sol.decision, theta_s)
    # uncertainty (Gauss-Newton at the optimum)
    if not opts.covariance:
        n_cov = len(layout.covariance_index())
        cov, kappa = np.full((n_cov, n_cov), np.nan), float("nan")
    elif opts.derivatives == "blocks":
        cov, kappa = kkt_covariance(deriv_opts, sol.decision, layout, logs, traj.y_hat)
    else:
        cov, kappa = ad_covariance(params, logs, theta_s, traj.states, traj.loads, opts,
                                   n_sub)
    return _result(params, logs, layout, sol, traj, theta_s, cov, kappa, opts, n_sub)


def _models(model_name: str, datasets: Sequence[Dataset], veh: Vehicle,
            ratios: Sequence[dict] | None) -> list[DrivelineModel]:
    """The model of each log, in its gear (``ratios`` overriding the vehicle's)."""
    models = []
    for n, ds in enumerate(datasets):
        r = ratios[n] if ratios else None
        models.append(build_model(model_name, gear=ds.gear, vehicle=veh,
                                  i_t=r["i_t"] if r else None, i_f=r["i_f"] if r else None))
    return models


@dataclass(frozen=True)
class _Solution:
    """IPOPT's optimum of a fit, its status and iterations, and the build and solve
    times [s]."""

    decision: np.ndarray                 # w at the optimum
    status: str
    iterations: int
    build_s: float
    solve_s: float


def _solve(nlp: dict, deriv_opts: dict, opts: FitOptions,
           start_bounds: tuple[np.ndarray, np.ndarray, np.ndarray], t_build: float,
           model_name: str, n_samples: int | None = None) -> _Solution:
    """Solve the NLP from w0 within bounds (lbw, ubw) with IPOPT.

    Raises
    ------
    SolverError
        IPOPT failed (status named, with advice), or the optimum is not finite.
    """
    ipopt_opts = {
        "print_level": 0, "max_iter": opts.max_iter, "tol": opts.tol,
        "acceptable_tol": 1e-6, "mumps_pivot_order": 6, "sb": "yes",
        # the objective, (3.2) per sample, is 0.01-10: IPOPT's default initial barrier
        # (0.1) outweighs it for a parameter that rests near its bound (b1 ~ 0 in the
        # top gears), and the first steps threw the parameters tenfold off
        "mu_init": 1e-3,
        **opts.ipopt,
    }
    solver_opts = {"ipopt": ipopt_opts, "print_time": False,
                   # the fit needs only x: no multipliers recomputed after the solve, and
                   # so no derivative of (f, g) built, which compiled intervals lack
                   "no_nlp_grad": True, "calc_lam_p": False, "calc_lam_x": False,
                   "calc_f": False, "calc_g": False, **deriv_opts}
    w0, lbw, ubw = start_bounds
    flat = _FlatCost(opts.progress, n_samples, opts.settle_on_best, opts.stop_cycling,
                     opts.stop_diverging)
    # the callback must outlive the solve: IPOPT calls it through CasADi
    progress = _Progress(nlp["x"].shape[0], nlp["g"].shape[0], flat)
    solver_opts["iteration_callback"] = progress
    solver = ca.nlpsol("drvid_fit", "ipopt", nlp, solver_opts)
    build_s = time.perf_counter() - t_build
    t_solve = time.perf_counter()
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
    solve_s = time.perf_counter() - t_solve
    stats = solver.stats()
    status = str(stats.get("return_status", "unknown"))
    iters = int(stats.get("iter_count", -1))
    _log.info("%s: %s after %d iterations (NLP built in %.2f s, solved in %.2f s)",
              model_name, status, iters, build_s, solve_s)
    wopt = np.asarray(sol["x"]).ravel()
    if flat.reached and status == "User_Requested_Stop":
        if flat.cycling:
            status = "Stopped_Cycling"
        elif flat.diverging:
            status = "Stopped_Diverging"
        elif flat.stalled_at_best:
            wopt, status = flat.best_x, "Solved_To_Best_Iterate"
        else:
            status = "Solved_To_Flat_Cost"
    if status == "Stopped_Cycling":
        raise CyclingError(_advice(status, iters))
    if status not in SUCCESS_STATUSES or not np.all(np.isfinite(wopt)):
        raise SolverError(_advice(status, iters))
    return _Solution(wopt, status, iters, build_s, solve_s)


@dataclass(frozen=True)
class _Trajectories:
    """Per log at the optimum: the fitted states (N, n) and outputs (N, 3), the load
    [Nm], every lumped parameter's value and the cost (3.2)."""

    states: list[np.ndarray]
    loads: list[float]
    values: list[dict[str, float]]
    y_hat: list[np.ndarray]
    costs: list[float]


def _trajectories(params: FreeParameters, logs: Sequence[ShootingLog], layout: NlpLayout,
                  wopt: np.ndarray, theta_s: np.ndarray) -> _Trajectories:
    """The fitted trajectories: each interval simulated from its optimal node."""
    out = _Trajectories([], [], [], [], [])
    for log, slots in zip(logs, layout.logs, strict=True):
        m, ds, K = log.model, log.data, log.n_intervals
        nodes = wopt[slots.nodes].reshape(K + 1, log.n_states) * log.state_scale
        if slots.load is not None:
            l_d = float(wopt[slots.load] * log.load_scale)
        else:
            l_d = log.load_guess
        p_of_theta = ca.Function("pvec", [params.symbol], [params.lumped_vector(m, ca.MX(l_d))])
        p = np.asarray(p_of_theta(theta_s)).ravel()
        _, _, Xint = log.interval.map(K)(nodes[:-1].T, log.inputs, p)
        states = np.vstack([np.asarray(Xint).T, nodes[-1:]])
        yhat = m.readings(states, ds.u[:len(ds.t)], p,
                          ds.cog_shift if m.has_cog_sensors else None)
        out.states.append(states)
        out.loads.append(l_d)
        out.values.append(m.values_from_vector(p))
        out.y_hat.append(yhat)
        out.costs.append(cost_32(ds.y, yhat, m.i_t, m.i_f))
    return out


def _result(params: FreeParameters, logs: Sequence[ShootingLog], layout: NlpLayout,
            sol: _Solution, traj: _Trajectories, theta_s: np.ndarray, cov: np.ndarray,
            kappa: float, opts: FitOptions, n_sub: int) -> FitResult:
    """The FitResult of an optimum and its covariance."""
    models = [log.model for log in logs]
    theta_std = params.std(theta_s, cov)
    loads_std = load_std(layout, cov)
    return FitResult(
        model_name=models[0].name, models=models, datasets=[log.data for log in logs],
        free_names=params.free_names, theta=params.values(theta_s), theta_std=theta_std,
        correlation=correlation(params, cov), values=traj.values,
        std=lumped_std(params, models, cov, theta_std, loads_std),
        fixed_names=sorted(params.fixed), loads=traj.loads, load_std=loads_std,
        states=traj.states, y_hat=traj.y_hat, cost=float(sum(traj.costs)),
        cost_per_log=traj.costs, status=sol.status, iterations=sol.iterations,
        build_s=sol.build_s, solve_s=sol.solve_s, discretisation=opts.discretisation,
        substeps=n_sub, split_names=params.splits, autocorrelation_factor=kappa,
        bounds={n: (float(params.lower[n]), float(params.upper[n]), float(params.scales[n]))
                for n in params.free_names},
    )


def _advice(status: str, iters: int) -> str:
    tips = {
        "Maximum_Iterations_Exceeded": "raise the iteration limit or start closer "
                                       "(--init params.yaml from a simpler model)",
        "Infeasible_Problem_Detected": "the continuity constraints cannot be met: check the "
                                       "gear and the column units, or fix poorly known "
                                       "parameters with --fix",
        "Restoration_Failed": "the solver lost feasibility: try --discretisation rk4, more "
                              "sub-steps, or a better start (--init)",
        "Stopped_Cycling": "the iterates cycled without progress; the next constraint-"
                           "curvature setting is tried",
        "Stopped_Diverging": "the cost moved far above its start value without the "
                             "constraints being met; start closer (--init params.yaml "
                             "from a simpler model) or hold poorly known parameters with "
                             "--fix",
        "Invalid_Number_Detected": "the model produced NaN/inf: a parameter reached a "
                                   "non-physical value; fix it with --fix NAME=VALUE",
    }
    tip = tips.get(status, "check the data with `drvid inspect`, or start from a simpler "
                           "model's fit with --init")
    return f"estimation failed: IPOPT status {status} after {iters} iterations; {tip}"
