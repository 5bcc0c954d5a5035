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
    uncertainty with the states eliminated, without re-simulating. Returned in the
    order of :meth:`NlpLayout.covariance_index`: theta scaled, x0 and loads physical.
    """
    n_w, n_g = wopt.size, layout.n_g
    KKT = _kkt_matrix(deriv, wopt, n_g)
    idx = layout.covariance_index()
    # physical scale of each variable of interest
    scale = [1.0] * layout.n_theta
    for slots, log in zip(layout.logs, logs, strict=True):
        scale += list(log.state_scale)
        if slots.load is not None:
            scale.append(log.load_scale)
    rhs = np.zeros((n_w + n_g, len(idx)))
    rhs[idx, np.arange(len(idx))] = 1.0
    try:
        # CasADi's sparse LDL^T (its own fill-reducing order): the matrix stays in
        # CasADi and scipy.sparse (0.24 s to import) out of the fit; on the sample
        # fit equal to a scipy LU solve to 3e-14
        lin = ca.Linsol("kkt", "ldl", KKT.sparsity())
        C = np.asarray(lin.solve(KKT, ca.DM(rhs)))[idx, :]
        if not np.all(np.isfinite(C)):
            raise RuntimeError("singular KKT matrix")
    except RuntimeError:
        C = np.full((len(idx), len(idx)), np.nan)
    datasets = [log.data for log in logs]
    s2, kappa = _residual_variance([log.model for log in logs], datasets, yhat_all, len(idx))
    N_total = sum(len(ds.t) for ds in datasets)
    sc = np.asarray(scale)
    cov = C * s2 * kappa / N_total * np.outer(sc, sc)
    return cov, kappa


def _kkt_matrix(deriv: dict, wopt: np.ndarray, n_g: int) -> ca.DM:
    """[[H, A^T], [A, 0]] at ``wopt`` (H the Gauss-Newton Hessian, A the constraint
    Jacobian), lightly regularised, as a sparse CasADi matrix."""
    n_w = wopt.size
    Hu = deriv["hess_lag"](wopt, [], 1.0, np.zeros(n_g))   # its upper triangle
    H = Hu + Hu.T - ca.diag(ca.diag(Hu))
    A = deriv["jac_g"](wopt, [])[1]
    reg = 1e-12 * max(1.0, float(np.max(np.abs(np.asarray(ca.diag(H))))))
    return ca.blockcat([[H + reg * ca.DM.eye(n_w), A.T], [A, -reg * ca.DM.eye(n_g)]])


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
