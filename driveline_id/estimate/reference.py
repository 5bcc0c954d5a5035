"""The reference the block-assembled derivatives are tested against
(``FitOptions(derivatives="ad")``): CasADi's automatic differentiation of the whole
NLP, and the Gauss-Newton covariance from single-shooting sensitivities. It is built
only when a fit asks for it; its sparsity detection over the whole NLP grows faster
than the log length."""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..simulate import discrete_step
from .covariance import autocorrelation_time, weighted_autocorrelation
from .metrics import channel_weights
from .options import FitOptions
from .parameters import FreeParameters
from .shooting import ShootingLog, Unknowns, map_intervals


def _residuals_and_continuity(unknowns: Unknowns, params: FreeParameters,
                              logs: Sequence[ShootingLog]) -> tuple[ca.MX, ca.MX]:
    """The weighted output residuals of (3.2) and the continuity constraints of all logs,
    as MX expressions of w."""
    g_parts, r_parts = [], []
    for log, Xs, ls in zip(logs, unknowns.nodes, unknowns.loads, strict=True):
        K, M, ds = log.n_intervals, log.samples_per_node, log.data
        load = ls * log.load_scale if ls is not None else ca.MX(log.load_guess)
        p_d = params.lumped_vector(log.model, load)
        state_scale = ca.DM(log.state_scale)
        X = Xs * ca.repmat(state_scale, 1, K + 1)
        Xn, Yint, _ = map_intervals(log.interval, K)(
            X[:, :-1], ca.DM(log.inputs), p_d)
        g_parts.append(ca.vec(Xs[:, 1:] - Xn / ca.repmat(state_scale, 1, K)))
        Yhat = ca.horzcat(Yint, log.reading(X[:, -1], float(ds.u[K * M]), p_d))
        N = len(ds.t)
        R = (ca.DM(np.nan_to_num(ds.y[:N]).T) - Yhat) * ca.repmat(ca.DM(log.output_weight),
                                                                  1, N)
        r_parts.append(ca.vec(R))
    return ca.vertcat(*r_parts), ca.vertcat(*g_parts)


def ad_nlp(unknowns: Unknowns, params: FreeParameters, logs: Sequence[ShootingLog],
           n_total: int, curvature: bool) -> tuple[dict, dict]:
    """The NLP (x, f, g) and its Gauss-Newton Lagrangian Hessian by CasADi AD."""
    decision = unknowns.decision
    r, g = _residuals_and_continuity(unknowns, params, logs)
    obj = 0.5 * ca.dot(r, r) / n_total
    Jr = ca.jacobian(r, decision)
    H = ca.mtimes(Jr.T, Jr) / n_total
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", g.shape[0])
    pp = ca.MX.sym("pp", 0)
    H_lag = lam_f * H
    if curvature:
        # exact curvature of the continuity constraints in the node states only, with
        # the parameters and loads frozen (see blocks)
        frozen = [unknowns.theta, *(ls for ls in unknowns.loads if ls is not None)]
        bars = [ca.MX.sym(f"frozen{k}", v.shape[0]) for k, v in enumerate(frozen)]
        g_bar = ca.substitute([g], frozen, bars)[0]
        H_x = ca.hessian(ca.dot(lam_g, g_bar), decision)[0]
        H_lag = H_lag + ca.substitute([H_x], bars, frozen)[0]
    hess = ca.Function("nlp_hess_l", [decision, pp, lam_f, lam_g], [ca.triu(H_lag)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return {"x": decision, "f": obj, "g": g}, {"hess_lag": hess}


def ad_covariance(params: FreeParameters, logs: Sequence[ShootingLog], theta_s: np.ndarray,
                  states: Sequence[np.ndarray], loads: Sequence[float], opts: FitOptions,
                  n_sub: int) -> tuple[np.ndarray, float]:
    """Covariance of (scaled free parameters, per log: x0 and load) by Gauss-Newton on
    the single-shooting residuals, and its autocorrelation factor."""
    n_theta = params.n_theta
    blocks, resid, kappas = [], [], []
    n_cols = n_theta + sum(log.n_states + (1 if opts.estimate_load else 0) for log in logs)
    col = n_theta
    for d, log in enumerate(logs):
        residuals, jac = _single_shooting_jacobian(params, log, theta_s, states[d][0], loads[d],
                                           opts, n_sub)
        n = log.n_states
        J_full = np.zeros((len(residuals), n_cols))
        J_full[:, :n_theta] = jac[:, :n_theta]
        J_full[:, col:col + n] = jac[:, n_theta:n_theta + n]
        col += n
        if opts.estimate_load:
            J_full[:, col] = jac[:, -1]
            col += 1
        blocks.append(J_full)
        resid.append(residuals)
        per_channel = residuals.reshape(len(log.data.t), 3)
        for e in per_channel.T:
            kappas.append((autocorrelation_time(e), float(np.sum(e ** 2))))
    J = np.vstack(blocks)
    r = np.concatenate(resid)
    dof = max(1, len(r) - n_cols)
    s2 = float(np.dot(r, r)) / dof
    kappa = weighted_autocorrelation(kappas)
    JTJ = J.T @ J
    try:
        cov = np.linalg.pinv(JTJ, rcond=1e-12) * s2 * kappa
    except np.linalg.LinAlgError:
        cov = np.full((n_cols, n_cols), np.nan)
    return cov, kappa


def _single_shooting_jacobian(params: FreeParameters, log: ShootingLog, theta_s: np.ndarray,
                              x0v: np.ndarray, load: float, opts: FitOptions, n_sub: int
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted residuals of one log simulated from x0 and their Jacobian with respect to
    (theta, x0, load)."""
    m, ds = log.model, log.data
    N = len(ds.t)
    x0 = ca.MX.sym("x0", m.n_states)
    lsym = ca.MX.sym("l")
    p_d = params.lumped_vector(m, lsym)
    F = discrete_step(m, opts.discretisation, ds.dt, n_sub)
    simulate = F.mapaccum("acc", N - 1)
    Xt = simulate(x0, ca.DM(ds.u[:-1]).T, ca.DM(ds.u[1:]).T, p_d)
    X = ca.horzcat(x0, Xt)
    h = m.reading_function(ds.cog_shift) if m.has_cog_sensors else m.h
    Y = h.map(N)(X, ca.DM(ds.u).T, p_d)
    weight = np.sqrt(channel_weights(m.i_t, m.i_f, ds.present)).reshape(3, 1)
    R = ca.vec((ca.DM(np.nan_to_num(ds.y).T) - Y) * ca.repmat(ca.DM(weight), 1, N))
    args = [params.symbol, x0, lsym]
    residual_jacobian = ca.Function("jr", args, [R, ca.jacobian(R, ca.vertcat(*args))])
    residuals, jac = residual_jacobian(theta_s, x0v, load)
    return np.asarray(residuals).ravel(), np.asarray(jac)
