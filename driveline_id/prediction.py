"""K-step-ahead predictions of a fitted model on the resampled data (``compare`` with K).

A simulation (output error) shows whether a model reproduces the data from its
initial state alone; a K-step-ahead prediction shows how far ahead it can be
trusted once it is told the measurements: at every grid instant ``t_j`` an
extended Kalman filter of the model has taken in the measured speeds up to
``t_j``; from that state the model is run K grid steps forward with the logged
input and no further measurement, and its outputs are compared with the speeds
measured at ``t_{j+K}``. K = 1 is the one-step prediction, a large K approaches
the simulation.

Noise model of the filter: a white torque disturbance where u acts and a white
load disturbance on the wheel, with the intensities that the Kalman predictor of
:mod:`driveline_id.innovations` fitted at the logging instants (physical
intensities, valid on any grid), and per speed a measurement variance from the
differences of consecutive simulation residuals on the grid (a slow misfit
cancels in them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .innovations import NoiseModel
from .models import OUTPUT_NAMES, DrivelineModel, build_model
from .simulate import discrete_step, stable_substeps

if TYPE_CHECKING:
    from .pipeline import Evaluation
    from .vehicle import Vehicle


@dataclass
class Prediction:
    """K-step-ahead predictions on a grid.

    Attributes
    ----------
    horizon
        K, in grid steps.
    step_s
        The grid step [s].
    y_hat
        Predicted speeds [rad/s], (N, 3); NaN for the first K instants.
    """

    horizon: int
    step_s: float
    y_hat: np.ndarray

    @property
    def horizon_s(self) -> float:
        return self.horizon * self.step_s

    def fit_percent(self, y: np.ndarray) -> dict[str, float]:
        """Fit % of the predictions over the instants that have one."""
        return pooled_fit_percent([(y, self.y_hat)])


def pooled_fit_percent(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Fit % per speed over several logs' ``(measured, model)`` pairs: residual norms over
    all instants where the model has a value, each log's spread about its own mean there
    (one log: :func:`driveline_id.estimate.fit_percent`)."""
    num = np.zeros(3)
    den = np.zeros(3)
    for y, y_hat in pairs:
        ok = np.all(np.isfinite(y_hat), axis=1)
        yo = np.asarray(y)[ok]
        num += np.sum((yo - y_hat[ok]) ** 2, axis=0)
        den += np.sum((yo - yo.mean(axis=0)) ** 2, axis=0)
    fp = 100.0 * (1.0 - np.sqrt(num) / np.sqrt(np.where(den > 0, den, np.nan)))
    return dict(zip(OUTPUT_NAMES, map(float, fp), strict=True))


def _measurement_variance(y: np.ndarray, y_sim: np.ndarray) -> np.ndarray:
    e = np.asarray(y) - np.asarray(y_sim)
    return np.maximum(0.5 * np.mean(np.diff(e, axis=0) ** 2, axis=0), 1e-10)


def _step_functions(model: DrivelineModel, h: float, n_sub: int) -> tuple[ca.Function, ...]:
    """The grid step, its Jacobians in x, u and the load, and the output matrix."""
    n, npar = model.n_states, len(model.param_names)
    x, u0, u1 = ca.SX.sym("x", n), ca.SX.sym("u0"), ca.SX.sym("u1")
    p = ca.SX.sym("p", npar)
    F = discrete_step(model, "rk4", h, n_sub)
    xn = F(x, u0, u1, p)
    jac = ca.Function("step_jacobians", [x, u0, u1, p],
                      [xn, ca.jacobian(xn, x), ca.jacobian(xn, u0) + ca.jacobian(xn, u1),
                       ca.jacobian(xn, p)[:, npar - 1]])   # the load l is the last parameter
    C = ca.Function("output_matrix", [x, p], [ca.jacobian(model.g(x, p), x)])
    return F, jac, C


class _Dynamics:
    """The grid step of a model: for a linear one as the simulation plus the transition
    matrix times the state's deviation from it (exact, and no model call per step)."""

    def __init__(self, model: DrivelineModel, p: np.ndarray, h: float, n_sub: int,
                 x0: np.ndarray, u: np.ndarray):
        self.F, self.jac, Cf = _step_functions(model, h, n_sub)
        self.p = p
        self.u = u
        self.C = np.asarray(Cf(x0, p))
        self.linear = model.is_linear
        if self.linear:
            # the simulation and the constant Jacobians serve every step of a linear model
            sim = self.F.mapaccum("simulation", len(u) - 1)
            xs = sim(ca.DM(x0), ca.DM(u[:-1]).T, ca.DM(u[1:]).T,
                     ca.repmat(ca.DM(p), 1, len(u) - 1))
            self.x_sim = np.vstack([np.asarray(x0, float), np.asarray(xs).T])
            _, A, Gu, Gl = (np.asarray(v) for v in self.jac(x0, u[0], u[1], p))
            self.A, self.Gu, self.Gl = A, Gu.reshape(-1, 1), Gl.reshape(-1, 1)

    def step(self, j: int, x: np.ndarray) -> tuple[np.ndarray, ...]:
        """x at grid instant j + 1 from x at j, and the step's Jacobians."""
        if self.linear:
            return (self.x_sim[j + 1] + self.A @ (x - self.x_sim[j]), self.A, self.Gu, self.Gl)
        xn, A, Gu, Gl = (np.asarray(v) for v in self.jac(x, self.u[j], self.u[j + 1], self.p))
        return xn.ravel(), A, Gu.reshape(-1, 1), Gl.reshape(-1, 1)

    def ahead(self, xf: np.ndarray, horizon: int) -> np.ndarray:
        """The states ``horizon`` steps after each row of ``xf`` (rows 0..N-K-1)."""
        m = len(xf) - horizon
        if self.linear:
            Ak = np.linalg.matrix_power(self.A, horizon)
            return self.x_sim[horizon:] + (xf[:m] - self.x_sim[:m]) @ Ak.T
        Fm = self.F.map(m)
        X = ca.DM(xf[:m].T)
        u = self.u
        for k in range(horizon):
            X = Fm(X, ca.DM(u[k:k + m]).T, ca.DM(u[k + 1:k + 1 + m]).T,
                   ca.repmat(ca.DM(self.p), 1, m))
        return np.asarray(X).T


def _filtered_states(dyn: _Dynamics, y: np.ndarray, x0: np.ndarray, P0: np.ndarray,
                     q: np.ndarray, R: np.ndarray, h: float) -> np.ndarray:
    """x_{j|j} of the extended Kalman filter for every grid instant, (N, n)."""
    N, n = len(y), len(x0)
    C = dyn.C
    out = np.empty((N, n))
    x, P = np.asarray(x0, float).copy(), P0.copy()
    Rm = np.diag(R)
    for j in range(N):
        S = C @ P @ C.T + Rm
        K = np.linalg.solve(S, C @ P).T
        x = x + K @ (y[j] - C @ x)
        IKC = np.eye(n) - K @ C
        P = IKC @ P @ IKC.T + K @ Rm @ K.T
        out[j] = x
        if j + 1 < N:
            x, A, Gu, Gl = dyn.step(j, x)
            P = A @ P @ A.T + (q[0] * Gu @ Gu.T + q[1] * Gl @ Gl.T) / h
            P = 0.5 * (P + P.T)
    return out


def k_step_prediction(model: DrivelineModel, values: dict[str, float], t: np.ndarray,
                      y: np.ndarray, u: np.ndarray, y_sim: np.ndarray, x0: np.ndarray,
                      horizon: int, noise: NoiseModel | None = None) -> Prediction:
    """K-step-ahead predictions of ``model`` on grid data (module docstring).

    Parameters
    ----------
    model, values
        The model and its parameter values (the load ``l`` included).
    t, y, u
        The grid [s], the measured speeds (N, 3) [rad/s] and the input [Nm].
    y_sim, x0
        The model's simulation on the grid (for the measurement noise) and its
        initial state.
    horizon
        K >= 1, in grid steps.
    noise
        Torque and load disturbance intensities (the measurement part is not used);
        default: 0.1 Nm^2 s and 0.1 i Nm^2 s.
    """
    if horizon < 1:
        raise ValueError(f"the prediction horizon must be at least 1 step, got {horizon}")
    t, y, u = np.asarray(t, float), np.asarray(y, float), np.asarray(u, float)
    h = float(t[1] - t[0])
    p = model.parameter_vector(values)
    n_sub = stable_substeps(model, p, h, "rk4", np.asarray(x0, float))
    dyn = _Dynamics(model, p, h, n_sub, np.asarray(x0, float), u)
    q = (np.array([noise.torque, noise.load]) if noise is not None
         else np.array([0.1, 0.1 * model.i_t * model.i_f]))
    scale = np.maximum(np.abs(np.asarray(x0, float)) * 0.01, 1e-4)
    xf = _filtered_states(dyn, y, x0, np.diag(scale ** 2), q,
                          _measurement_variance(y, y_sim), h)
    y_hat = np.full((len(t), 3), np.nan)
    if horizon < len(t):
        y_hat[horizon:] = dyn.ahead(xf, horizon) @ dyn.C.T
    return Prediction(horizon, h, y_hat)


def validation_prediction(model_name: str, values: dict[str, float], ev: Evaluation,
                          vehicle: Vehicle, ratios: dict[str, float],
                          noise: NoiseModel | None, horizon: int) -> Prediction:
    """K-step-ahead predictions of a validated model on its evaluation grid."""
    m = build_model(model_name, vehicle=vehicle, i_t=ratios["i_t"], i_f=ratios["i_f"])
    vals = {k: v for k, v in values.items() if k in m.param_names}
    return k_step_prediction(m, vals, ev.t, ev.y, ev.u, ev.y_hat, ev.x0, horizon, noise)
