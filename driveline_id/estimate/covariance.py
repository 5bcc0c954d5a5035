"""Uncertainty of a fit: the Gauss-Newton covariance at the optimum from the KKT matrix,
inflated by the residuals' autocorrelation, and the standard deviations and
correlations it gives the parameters and loads."""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..models import DrivelineModel
from ..models.gears import gear_scale
from .dataset import Dataset
from .layout import NlpLayout
from .metrics import channel_weights
from .parameters import FreeParameters
from .shooting import ShootingLog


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


def weighted_autocorrelation(kappas: Sequence[tuple[float, float]]) -> float:
    """The autocorrelation times of the residual channels, each weighted by its sum of
    squares ((time, weight) pairs)."""
    total = sum(weight for _, weight in kappas) or 1.0
    return sum(tau * weight for tau, weight in kappas) / total


def kkt_covariance(deriv: dict, wopt: np.ndarray, layout: NlpLayout,
                   logs: Sequence[ShootingLog], yhat_all: Sequence[np.ndarray]
                   ) -> tuple[np.ndarray, float]:
    """Covariance of (scaled free parameters, per log: x0 and load) from the KKT matrix,
    and the autocorrelation factor it is inflated by.

    For least squares under the continuity constraints, the Gauss-Newton covariance
    of the decision variables is s^2 times the (1,1) block of the inverse of
    [[J_r^T J_r, A^T], [A, 0]] (A the constraint Jacobian): the parameter
    uncertainty with the states eliminated, without re-simulating
    (:func:`_reduced_inverse`). Returned in the order of
    :meth:`NlpLayout.covariance_index`: theta scaled, x0 and loads physical.
    """
    idx = layout.covariance_index()
    # physical scale of each variable of interest
    scale = [1.0] * layout.n_theta
    for slots, log in zip(layout.logs, logs, strict=True):
        scale += list(log.state_scale)
        if slots.load is not None:
            scale.append(log.load_scale)
    C = _reduced_inverse(deriv, wopt, layout.n_g, idx)
    datasets = [log.data for log in logs]
    s2, kappa = _residual_variance([log.model for log in logs], datasets, yhat_all, len(idx))
    N_total = sum(len(ds.t) for ds in datasets)
    sc = np.asarray(scale)
    cov = C * s2 * kappa / N_total * np.outer(sc, sc)
    return cov, kappa


def _reduced_inverse(deriv: dict, wopt: np.ndarray, n_g: int, free: Sequence[int]
                     ) -> np.ndarray:
    """The block ``free`` x ``free`` of the inverse of [[H, A^T], [A, 0]] at ``wopt`` (H the
    Gauss-Newton Hessian, A the continuity constraints' Jacobian), NaN if singular.

    The free variables (theta, each log's first node and load) are those the constraints
    leave free: every other node follows from them by x_{k+1} = F(x_k), so the columns
    A_x of those nodes are square, block bidiagonal with unit diagonal blocks, and the
    null space of A is Z = [I; -A_x^{-1} A_free]. The block is then (Z^T H Z)^{-1}, an
    n_free x n_free inverse: on the 60 s benchmark fit equal to a dense pivoted LU of
    the whole KKT matrix to 1e-9, where an unpivoted LDL^T of it, regularised, was off
    by 1.5e-5 (and took twice as long).
    """
    n_w, free = wopt.size, list(free)
    is_free = np.zeros(n_w, dtype=bool)
    is_free[free] = True
    nodes = np.flatnonzero(~is_free).tolist()
    if len(nodes) != n_g:
        raise ValueError(f"{len(nodes)} node variables for {n_g} continuity constraints")
    Hu = deriv["hess_lag"](wopt, [], 1.0, np.zeros(n_g))   # its upper triangle U
    A = deriv["jac_g"](wopt, [])[1]
    A_x = A[:, nodes]
    Z = np.zeros((n_w, len(free)))
    Z[free, np.arange(len(free))] = 1.0
    # CasADi's sparse LU: scipy.sparse (0.24 s to import) stays out of the fit
    lin = ca.Linsol("continuity", "csparse", A_x.sparsity())
    Z[nodes] = np.asarray(lin.solve(A_x, -A[:, free]))
    # Z^T H Z with H = U + U^T - diag(U), the products in CasADi (converting the n_w x
    # n_free matrices costs more than multiplying them)
    Zc = ca.DM(Z)
    ZUZ = np.asarray(ca.mtimes(Zc.T, ca.mtimes(Hu, Zc)))
    ZDZ = np.asarray(ca.mtimes(Zc.T, ca.mtimes(Hu * ca.DM.eye(n_w), Zc)))
    reduced = ZUZ + ZUZ.T - ZDZ
    try:
        C = np.linalg.inv(reduced)
    except np.linalg.LinAlgError:
        C = np.full(reduced.shape, np.nan)
    return C if np.all(np.isfinite(C)) else np.full(reduced.shape, np.nan)


def _residual_variance(models: Sequence[DrivelineModel], datasets: Sequence[Dataset],
                       yhat_all: Sequence[np.ndarray], n_params: int) -> tuple[float, float]:
    """Variance s^2 of the weighted (3.2) residuals (``n_params`` degrees of freedom
    taken) and their autocorrelation factor."""
    res, kappas, n_res = [], [], 0
    for m, ds, yh in zip(models, datasets, yhat_all, strict=True):
        e = np.nan_to_num(ds.y - yh) * np.sqrt(channel_weights(m.i_t, m.i_f, ds.present))
        res.append(e)
        n_res += e.shape[0] * int(ds.present.sum())
        for c in np.flatnonzero(ds.present):
            kappas.append((autocorrelation_time(e[:, c]), float(np.sum(e[:, c] ** 2))))
    ssq = sum(float(np.sum(e * e)) for e in res)
    s2 = ssq / max(1, n_res - n_params)
    return s2, weighted_autocorrelation(kappas)


def correlation(params: FreeParameters, cov: np.ndarray) -> np.ndarray:
    """Correlation matrix of the free parameters (in their own sense, not theta's)."""
    n_free = params.n_theta
    sd = np.sqrt(np.maximum(np.diag(cov[:n_free, :n_free]), 1e-300))
    corr = cov[:n_free, :n_free] / np.outer(sd, sd) if n_free else np.zeros((0, 0))
    # a parameter estimated through its reciprocal moves against its decision variable
    sign = np.array([-1.0 if nm in params.reciprocal else 1.0 for nm in params.free_names])
    return corr * np.outer(sign, sign) if n_free else corr


def load_std(layout: NlpLayout, cov: np.ndarray) -> list[float]:
    """Per log, the standard deviation of its load [Nm] (0 for a fixed load)."""
    return [0.0 if k is None else float(np.sqrt(max(cov[k, k], 0.0)))
            for k in layout.covariance_load_index()]


def lumped_std(params: FreeParameters, models: Sequence[DrivelineModel], cov: np.ndarray,
               theta_std: dict[str, float], loads_std: Sequence[float]
               ) -> list[dict[str, float]]:
    """Per log, the standard deviation of every lumped parameter, the load ``l`` included
    (a split parameter's from its two parts and their covariance)."""
    out = []
    for m, l_std in zip(models, loads_std, strict=True):
        sd_d = {}
        for nm in params.names:
            if nm in params.fixed:
                sd_d[nm] = 0.0
            elif nm in params.splits:
                sd_d[nm] = _split_std(params, nm, m, cov)
            else:
                sd_d[nm] = theta_std[nm]
        sd_d["l"] = l_std
        out.append(sd_d)
    return out


def _split_std(params: FreeParameters, name: str, model: DrivelineModel,
               cov: np.ndarray) -> float:
    a, b = params.splits[name]
    scales = params.scales
    s_gear = gear_scale(params.family, model.i_t)
    ia, ib = params.free_names.index(a), params.free_names.index(b)
    var = (cov[ia, ia] * scales[a] ** 2 + cov[ib, ib] * (scales[b] * s_gear) ** 2
           + 2 * cov[ia, ib] * scales[a] * scales[b] * s_gear)
    return float(np.sqrt(max(var, 0.0)))
