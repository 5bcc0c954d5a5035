"""Simulation of driveline models: fixed-step Euler and RK4, and CVODES.

The input torque u is given on a time grid and taken as piecewise linear
between grid points (the thesis's resampling by linear interpolation); the
fixed-step schemes evaluate it at the stage times. The same discrete step
(:func:`discrete_step`) is used by the estimator's multiple-shooting
constraints, so simulation and estimation integrate the same equations the
same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import ModelError, SolverError
from .models import DrivelineModel

METHODS = ("euler", "rk4", "cvodes")


def discrete_step(model: DrivelineModel, method: str, h: float, substeps: int = 1) -> ca.Function:
    """One grid interval of length ``h`` [s] as a CasADi function.

    ``F(x, u0, u1, p) -> x_next`` where u0, u1 are the torques at the interval's
    ends (linear in between), ``method`` is ``euler`` (3.1) or ``rk4``, and each
    interval is split into ``substeps`` equal steps.
    """
    if method not in ("euler", "rk4"):
        raise ModelError(f"unknown discretisation {method!r}; use euler or rk4")
    n = model.n_states
    x = ca.MX.sym("x", n)
    u0 = ca.MX.sym("u0")
    u1 = ca.MX.sym("u1")
    p = ca.MX.sym("p", len(model.param_names))
    f = model.f
    hs = h / substeps
    xk = x
    for s in range(substeps):
        a = s / substeps
        b = (s + 1) / substeps
        ua = u0 + (u1 - u0) * a
        ub = u0 + (u1 - u0) * b
        if method == "euler":
            xk = xk + hs * f(xk, ua, p)
        else:
            um = 0.5 * (ua + ub)
            k1 = f(xk, ua, p)
            k2 = f(xk + 0.5 * hs * k1, um, p)
            k3 = f(xk + 0.5 * hs * k2, um, p)
            k4 = f(xk + hs * k3, ub, p)
            xk = xk + hs / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    F = ca.Function("step", [x, u0, u1, p], [xk], ["x", "u0", "u1", "p"], ["x_next"])
    return F.expand()


def step_matrix(step: ca.Function) -> ca.Function | None:
    """The discrete step ``F`` of an affine model as a matrix, or None if it is not.

    When the model's right-hand side is affine in the states and the input (no
    backlash, no clutch knee, no quadratic drag), so is every Euler or RK4 step of
    :func:`discrete_step`: ``F(x, u0, u1, p) = Phi(p) [x; u0; u1; 1]``. ``Phi`` is
    read off ``F`` itself (its Jacobian in ``(x, u0, u1)`` and its value at zero), so
    it is the same scheme, sub-steps included, with the arithmetic regrouped (the
    results agree to rounding). Returns the SX function ``p -> Phi`` (n, n + 3).
    """
    n = step.size1_in(0)
    x = ca.SX.sym("x", n)
    u0, u1 = ca.SX.sym("u0"), ca.SX.sym("u1")
    p = ca.SX.sym("p", step.size1_in(3))
    z = ca.vertcat(x, u0, u1)
    x_next = step(x, u0, u1, p)
    coefficients = ca.jacobian(x_next, z)
    if ca.depends_on(coefficients, z):
        return None
    offset = ca.substitute(x_next, z, ca.SX.zeros(n + 2))
    return ca.Function("step_matrix", [p], [ca.horzcat(coefficients, offset)])


def stable_substeps(model: DrivelineModel, p: np.ndarray, h: float, method: str,
                    x0: np.ndarray | None = None, margin: float = 0.5) -> int:
    """Sub-steps per interval that keep a fixed-step scheme stable for every mode
    of the linearisation.

    RK4: |lambda| h_sub <= margin * 2.78 (its stability limit on both axes).
    Euler: |1 + h_sub lambda| < 1, i.e. h_sub < -2 Re(lambda) / |lambda|^2, with
    the margin, and |lambda| h_sub <= 1.
    """
    try:
        A = model.linearise(p, x0)[0] if x0 is not None else model.linearise(p)[0]
        lam = np.linalg.eigvals(A)
    except Exception:  # noqa: BLE001 - a failed linearisation just means no sub-steps
        return 1
    lam = lam[np.abs(lam) > 1e-12]
    if lam.size == 0:
        return 1
    if method == "rk4":
        h_max = margin * 2.78 / float(np.max(np.abs(lam)))
    else:
        h_max = 1.0 / float(np.max(np.abs(lam)))
        damped = lam[lam.real < 0]
        if damped.size:
            h_max = min(h_max, 2 * margin * float(np.min(-damped.real / np.abs(damped) ** 2)))
    return max(1, int(np.ceil(h / h_max - 1e-9)))


@dataclass
class Trajectory:
    """A simulated trajectory on a time grid."""

    t: np.ndarray        # (N,) s
    x: np.ndarray        # (N, n) states
    y: np.ndarray        # (N, 3) measured speeds: engine, transmission, wheel [rad/s]
    state_names: list[str]


def simulate(model: DrivelineModel, p, t: np.ndarray, u: np.ndarray, x0: np.ndarray,
             method: str = "rk4", substeps: int | None = None) -> Trajectory:
    """Simulate ``model`` on the grid ``t`` with torque ``u`` and initial state ``x0``.

    Parameters
    ----------
    model
        The driveline model.
    p
        Parameter vector (or dict of values) in ``model.param_names`` order.
    t
        Time grid [s], increasing; uniform for ``euler``/``rk4``.
    u
        Torque M_m - M_fr:m on the grid [Nm], piecewise linear in between.
    x0
        State at ``t[0]``.
    method
        ``rk4`` (default), ``euler`` or ``cvodes`` (variable-step BDF, tight tolerances).
    substeps
        Fixed-step sub-steps per interval; default: enough for stability.
    """
    if method not in METHODS:
        raise ModelError(f"unknown simulation method {method!r}; use one of {', '.join(METHODS)}")
    pv = model.parameter_vector(p) if isinstance(p, dict) else np.asarray(p, dtype=float)
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float).ravel()
    x0 = np.asarray(x0, dtype=float).ravel()
    N = len(t)
    if len(u) != N:
        raise ModelError(f"input has {len(u)} samples but the time grid {N}")
    if N < 2:
        raise ModelError("a simulation needs at least two time points")
    if method == "cvodes":
        X = _simulate_cvodes(model, pv, t, u, x0)
    else:
        dt = np.diff(t)
        h = float(np.mean(dt))
        if np.max(np.abs(dt - h)) > 1e-6 * h:
            raise ModelError(f"{method} needs a uniform time grid")
        if substeps is None:
            substeps = stable_substeps(model, pv, h, method, x0)
        F = discrete_step(model, method, h, substeps)
        Fa = F.mapaccum("simulate", N - 1)
        Xs = Fa(x0, u[:-1].reshape(1, -1), u[1:].reshape(1, -1), pv)
        X = np.hstack([x0.reshape(-1, 1), np.asarray(Xs)]).T
    if not np.all(np.isfinite(X)):
        raise SolverError(f"simulation of {model.name} diverged (non-finite states); "
                          f"check the parameters or use more sub-steps")
    Y = np.asarray(model.g.map(N)(X.T, pv)).T
    return Trajectory(t, X, Y, model.state_names)


def _simulate_cvodes(model: DrivelineModel, p: np.ndarray, t: np.ndarray, u: np.ndarray,
                     x0: np.ndarray) -> np.ndarray:
    n = model.n_states
    x = ca.SX.sym("x", n)
    tau = ca.SX.sym("tau")
    prm = ca.SX.sym("prm", len(p) + 3)   # parameters, u0, u1, interval length
    pp, u0, u1, hh = prm[:len(p)], prm[len(p)], prm[len(p) + 1], prm[len(p) + 2]
    # time normalised to [0, 1] per interval so one integrator serves every interval
    uu = u0 + (u1 - u0) * tau
    ode = hh * model.f(x, uu, pp)
    dae = {"x": x, "p": prm, "t": tau, "ode": ode}
    opts = {"abstol": 1e-10, "reltol": 1e-10, "max_num_steps": 100000}
    I = ca.integrator("cvodes_sim", "cvodes", dae, 0.0, 1.0, opts)
    X = np.empty((len(t), n))
    X[0] = x0
    xk = x0
    for k in range(len(t) - 1):
        prm_k = np.concatenate([p, [u[k], u[k + 1], t[k + 1] - t[k]]])
        try:
            xk = np.asarray(I(x0=xk, p=prm_k)["xf"]).ravel()
        except RuntimeError as exc:
            raise SolverError(f"CVODES failed at t = {t[k]:.3f} s: {exc}") from None
        X[k + 1] = xk
    return X
