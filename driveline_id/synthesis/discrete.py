"""Sampled (discrete-time) speed and gear-shift controllers for an ECU.

The continuous designs of chapters 5-6 are turned into difference equations for a
controller that samples the speed every ``Ts`` seconds and holds the torque in
between (zero-order hold). Method, part by part:

* **plant model**: the design model (4.1) discretised exactly for a held torque
  (ZOH, ``Phi = e^{A Ts}``, ``Gamma = int_0^Ts e^{A t} dt B``); with a known load the
  load term ``H l`` is held the same way. The observer predicts with these, so its
  model is exact at the samples for a torque held by the ECU.
* **state feedback and reference action**: the LQ gain of the *same* criterion
  (5.17)/(6.43), the cost integrated exactly over each hold interval (Van Loan's
  method), solved by the discrete Riccati equation with cross term. The sampled
  optimum for the sampled plant; it tends to the continuous gain as ``Ts -> 0`` and
  keeps more phase margin at long sampling times than the continuous gains would.
  ``K0``, ``Kr``, ``Kl`` follow from it by (5.24)/(6.48): stationary-point algebra,
  the same in discrete time (the ZOH plant has the continuous stationary points).
* **observer (and load estimator (5.48)-(5.53))**: the Kalman filter of the same
  noise model, ``W = rho B B^T`` and ``V = 1`` (5.31), sampled: ``W_d = int e^{A t} W
  e^{A^T t} dt`` over one interval, ``V_d = V / Ts`` (a white-noise intensity averaged
  over a sample), in the *current* (filter) form: the estimate uses the measurement of
  the same sample, which is what lets the loop recover the state-feedback margins
  (LTR) with a sampled filter; the predictor form would add a sample of delay.

Per sample ``k`` (``y`` the measured speed, ``r`` the reference; ``xp`` the predicted
estimate)::

    xh    = xp + L (y - C xp)                  # measurement update
    u_cmd = u_off + Kr r - K xh                # (5.27)/(5.53), (6.51)
    u     = quantise(saturate(u_cmd))          # torque request, limits and resolution
    xp    = Phi xh + Gamma u + e               # time update with the applied torque

All speeds rad/s, torques Nm, time s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from driveline_id.errors import SolverError

from . import lqg

#: default sampling time of the ECU controller, s
DEFAULT_TS = 0.01
#: default torque resolution of the torque request, Nm (1 Nm: finer than a diesel's
#: fuelling repeatability, coarse enough to be visible in a limit cycle)
DEFAULT_RESOLUTION = 1.0

METHOD = {
    "plant": "zero-order hold (exact at the samples for a held torque)",
    "state_feedback": "discrete LQ of the same criterion integrated over each hold "
                      "interval (Van Loan), (5.17)/(6.43)",
    "observer": "sampled Kalman filter, W_d = int e^At W e^A't dt, V_d = V/Ts, "
                "current (filter) form",
    "feedforward": "K0, Kr, Kl from the sampled LQ gain by (5.24)/(6.48)",
}


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``x' = A x + B u`` with ``u`` held over ``Ts`` [s].

    Returns ``(Phi, Gamma)`` with ``x[k+1] = Phi x[k] + Gamma u[k]``.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = linalg.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def sampled_noise(A: np.ndarray, W: np.ndarray, Ts: float) -> np.ndarray:
    """Covariance ``W_d = int_0^Ts e^{A t} W e^{A^T t} dt`` of the sampled process noise
    (Van Loan's method)."""
    n = A.shape[0]
    M = np.block([[-A, W], [np.zeros((n, n)), A.T]]) * Ts
    E = linalg.expm(M)
    Phi = E[n:, n:].T
    Wd = Phi @ E[:n, n:]
    return 0.5 * (Wd + Wd.T)


def sampled_criterion(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R, N: np.ndarray,
                      Ts: float) -> tuple[np.ndarray, ...]:
    """The cost ``int x'Qx + u'Ru + 2x'Nu`` over one hold interval as a sum (Van Loan).

    Returns ``(Phi, Gamma, Q_d, R_d, N_d)``: the ZOH plant and the weights with
    ``sum_k x_k' Q_d x_k + u_k' R_d u_k + 2 x_k' N_d u_k`` equal to the integral.
    """
    n, m = B.shape
    R = np.atleast_2d(np.asarray(R, dtype=float))
    Z = np.block([[Q, N], [N.T, R]])
    F = np.zeros((n + m, n + m))
    F[:n, :n] = A
    F[:n, n:] = B
    M = np.block([[-F.T, Z], [np.zeros((n + m, n + m)), F]]) * Ts
    E = linalg.expm(M)
    Fd = E[n + m:, n + m:]
    Zd = Fd.T @ E[:n + m, n + m:]
    Zd = 0.5 * (Zd + Zd.T)
    return Fd[:n, :n], Fd[:n, n:], Zd[:n, :n], Zd[n:, n:], Zd[:n, n:]


def dlq_cross(Phi: np.ndarray, Gam: np.ndarray, Q: np.ndarray, R: np.ndarray,
              N: np.ndarray) -> np.ndarray:
    """Discrete LQ gain with cross term: ``K = (R + G'PG)^-1 (G'P Phi + N')``."""
    try:
        P = linalg.solve_discrete_are(Phi, Gam, Q, R, s=N)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SolverError(f"sampled LQ Riccati equation has no stabilising solution: "
                          f"{exc}") from None
    return np.linalg.solve(R + Gam.T @ P @ Gam, Gam.T @ P @ Phi + N.T)


def sampled_lq_gain(criterion: tuple, Ts: float) -> np.ndarray:
    """Sampled LQ gain on ``(dx, r1, r2)`` for a criterion ``(A_r, B_r, Q, R, N)``."""
    A_r, B_r, Q, R, N = criterion
    Phi, Gam, Qd, Rd, Nd = sampled_criterion(A_r, B_r, Q, R, N, Ts)
    return dlq_cross(Phi, Gam, Qd, Rd, Nd).ravel()


def current_kalman_gain(Phi: np.ndarray, C: np.ndarray, Wd: np.ndarray, Vd: float
                        ) -> np.ndarray:
    """Gain ``L = P C' (C P C' + V_d)^-1`` of the current-form Kalman filter, P the
    stationary prediction covariance (discrete Riccati equation)."""
    C = lqg.as_row(C)
    try:
        P = linalg.solve_discrete_are(Phi.T, C.T, Wd, np.atleast_2d(Vd))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SolverError(f"sampled observer Riccati equation has no stabilising solution: "
                          f"{exc}") from None
    return P @ C.T / float((C @ P @ C.T)[0, 0] + Vd)


def quantise(u: float, resolution: float) -> float:
    """``u`` rounded to a multiple of ``resolution`` [Nm] (half up; 0: no rounding)."""
    if resolution <= 0:
        return u
    return resolution * math.floor(u / resolution + 0.5)


@dataclass(frozen=True)
class SampledObserver:
    """The observer (5.28)/(5.49) sampled: ZOH model and current-form Kalman gain.

    Attributes
    ----------
    Phi, Gam : ndarray
        ZOH model of the observer (augmented with the load state for the estimator).
    Gam_l : ndarray
        Column of the held known load ``l`` [Nm] (zeros with the load estimator).
    C : ndarray
        Sensor row.
    L : ndarray
        Current-form gain (n x 1).
    """

    Phi: np.ndarray
    Gam: np.ndarray
    Gam_l: np.ndarray
    C: np.ndarray
    L: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        """Estimation-error poles ``eig(Phi - Phi L C)`` (z plane)."""
        return np.linalg.eigvals(self.Phi - self.Phi @ self.L @ self.C)


def sample_observer(obs: lqg.Observer, H: np.ndarray, Ts: float) -> SampledObserver:
    """Sample the LTR observer ``obs`` (known load ``H l`` or load estimator) at ``Ts``."""
    n = obs.n
    Bcols = [obs.B]
    if not obs.with_load:
        Bcols.append(lqg.as_col(H))
    Phi, G = zoh(obs.A, np.hstack(Bcols), Ts)
    Gam = G[:, :1]
    Gam_l = G[:, 1:2] if not obs.with_load else np.zeros((n, 1))
    W = obs.rho * (obs.B @ obs.B.T)
    if obs.with_load:
        W[n - 1, n - 1] += obs.load_noise * obs.rho
    L = current_kalman_gain(Phi, obs.C, sampled_noise(obs.A, W, Ts), 1.0 / Ts)
    return SampledObserver(Phi, Gam, Gam_l, lqg.as_row(obs.C), L)


@dataclass
class DiscreteController:
    """A sampled controller: observer, state feedback and feed-forward per sample.

    Attributes
    ----------
    kind : str
        ``speed`` (inputs reference r and measured speed y) or ``gearshift`` (input y).
    Ts : float
        Sampling time [s].
    sensor : str
        ``engine`` or ``wheel``: which speed y is.
    obs : SampledObserver
        Sampled observer.
    K : ndarray
        Feedback on the current estimate (with ``-Kl beta_l`` on the load estimate).
    Kr : float
        Reference gain [Nm s/rad] (0 for the gear-shift law).
    u_off : float
        Constant part of the torque [Nm]: ``K0 x30`` plus ``Kl beta_l l`` for a known load.
    e : ndarray
        Constant term of the time update (``Gamma_l l`` for a known load).
    limits : tuple
        Torque limits ``(u_min, u_max)`` [Nm].
    resolution : float
        Torque request resolution [Nm] (0: none).
    gains : object
        The sampled :class:`~.speed.SpeedGains` or :class:`~.gearshift.ShiftGains`.
    """

    kind: str
    Ts: float
    sensor: str
    obs: SampledObserver
    K: np.ndarray
    Kr: float
    u_off: float
    e: np.ndarray
    limits: tuple[float, float]
    resolution: float
    gains: object

    @property
    def inputs(self) -> tuple[str, ...]:
        return ("reference", "measured_speed") if self.kind == "speed" else ("measured_speed",)

    @property
    def n(self) -> int:
        return self.obs.Phi.shape[0]

    def state_space(self) -> tuple[np.ndarray, ...]:
        """``(A, B, C, D, x_off)`` of the linear controller (no saturation, no rounding):
        ``xp[k+1] = A xp + B v + x_off``, ``u = C xp + D v + u_off``, ``v`` the inputs."""
        o = self.obs
        K = lqg.as_row(self.K)
        ImLC = np.eye(self.n) - o.L @ o.C
        PG = o.Phi - o.Gam @ K
        A = PG @ ImLC
        By = PG @ o.L
        Cc = -K @ ImLC
        Dy = -K @ o.L
        if self.kind == "speed":
            B = np.hstack([o.Gam * self.Kr, By])
            D = np.hstack([[[self.Kr]], Dy])
        else:
            B, D = By, Dy
        x_off = (o.Gam * self.u_off).ravel() + self.e
        return A, B, Cc, D, x_off

    def initial_state(self, u: float, y: float) -> np.ndarray:
        """Predicted estimate that stays put for a constant torque ``u`` and speed ``y``."""
        o = self.obs
        M = np.eye(self.n) - o.Phi @ (np.eye(self.n) - o.L @ o.C)
        rhs = (o.Phi @ o.L).ravel() * y + o.Gam.ravel() * u + self.e
        return np.linalg.solve(M, rhs)

    def command(self, xp: np.ndarray, r: float, y: float) -> tuple[float, np.ndarray]:
        """Measurement update and control law: ``(u_cmd, xh)`` for sample inputs."""
        o = self.obs
        xh = xp + o.L.ravel() * (y - float(o.C[0] @ xp))
        return float(self.u_off + self.Kr * r - self.K @ xh), xh

    def actuate(self, u_cmd: float) -> float:
        """Saturation to the limits, then rounding to the torque resolution."""
        return quantise(min(max(u_cmd, self.limits[0]), self.limits[1]), self.resolution)

    def predict(self, xh: np.ndarray, u: float) -> np.ndarray:
        """Time update with the torque ``u`` applied over the coming interval."""
        return self.obs.Phi @ xh + self.obs.Gam.ravel() * u + self.e

    def response(self, r: np.ndarray, y: np.ndarray, xp0: np.ndarray) -> np.ndarray:
        """Torques of the difference equations for given input sequences (open loop)."""
        xp = np.asarray(xp0, dtype=float).copy()
        out = np.empty(len(y))
        for k in range(len(y)):
            u_cmd, xh = self.command(xp, float(r[k]), float(y[k]))
            out[k] = self.actuate(u_cmd)
            xp = self.predict(xh, out[k])
        return out


def discretise_speed(design, Ts: float, limits: tuple[float, float],
                     resolution: float = DEFAULT_RESOLUTION, observer=None
                     ) -> DiscreteController:
    """The sampled speed controller of a :class:`~.speed.SpeedDesign` (5.26)-(5.27), (5.53).

    Parameters
    ----------
    design
        The continuous design (its eta, alpha, beta_l, observer, operating point).
    Ts
        Sampling time [s].
    limits, resolution
        Torque limits [Nm] and request resolution [Nm].
    observer
        Observer to sample instead of the design's (e.g. ``design.loop_observer``).
    """
    from .speed import speed_criterion, speed_gains_from_lq

    _check_ts(Ts)
    dm = design.dm
    g = speed_gains_from_lq(dm, sampled_lq_gain(speed_criterion(dm, design.eta,
                                                                design.alpha), Ts))
    obs = observer if observer is not None else design.observer
    so = sample_observer(obs, dm.H, Ts)
    b = design.beta_l
    K = g.Kx if not obs.with_load else np.r_[g.Kx, -g.Kl * b]
    u_off = g.K0 * design.wheel_speed + (0.0 if obs.with_load else g.Kl * b * design.load)
    e = (so.Gam_l * design.load).ravel()
    return DiscreteController("speed", Ts, obs.sensor, so, np.asarray(K, float), float(g.Kr),
                              float(u_off), e, limits, float(resolution), g)


def discretise_gearshift(design, Ts: float, limits: tuple[float, float],
                         resolution: float = DEFAULT_RESOLUTION, observer=None
                         ) -> DiscreteController:
    """The sampled gear-shift controller of a :class:`~.gearshift.ShiftDesign` (6.51)."""
    from .gearshift import shift_criterion, shift_gains_from_lq

    _check_ts(Ts)
    dm = design.dm
    crit = shift_criterion(dm, design.torque, design.condition, design.eta, design.alpha)
    g = shift_gains_from_lq(dm, design.torque, design.condition, sampled_lq_gain(crit, Ts))
    obs = observer if observer is not None else design.observer
    so = sample_observer(obs, dm.H, Ts)
    K = g.Kx if not obs.with_load else np.r_[g.Kx, -g.Kl]
    u_off = g.K0 * design.wheel_speed + (0.0 if obs.with_load else g.Kl * design.load)
    e = (so.Gam_l * design.load).ravel()
    return DiscreteController("gearshift", Ts, obs.sensor, so, np.asarray(K, float), 0.0,
                              float(u_off), e, limits, float(resolution), g)


def discretise(design, Ts: float, limits: tuple[float, float],
               resolution: float = DEFAULT_RESOLUTION, observer=None) -> DiscreteController:
    """:func:`discretise_speed` or :func:`discretise_gearshift`, by the design's kind."""
    f = discretise_gearshift if hasattr(design, "condition") else discretise_speed
    return f(design, Ts, limits, resolution, observer)


def _check_ts(Ts: float) -> None:
    if not (math.isfinite(Ts) and Ts > 0):
        raise ValueError(f"sampling time must be > 0 s, got {Ts}")


def _mat(a) -> list:
    return np.atleast_2d(np.asarray(a, dtype=float)).tolist()


def controller_dict(ctrl: DiscreteController) -> dict:
    """The ``discrete`` section of ``drvid.controller/2`` (full precision: an ECU input)."""
    A, B, C, D, x_off = ctrl.state_space()
    o = ctrl.obs
    return {
        "Ts": ctrl.Ts,
        "method": dict(METHOD),
        "inputs": list(ctrl.inputs),
        "output": "torque request u [Nm], before saturation and rounding",
        "state_space": {"A": _mat(A), "B": _mat(B), "C": _mat(C), "D": _mat(D),
                        "x_offset": [float(v) for v in x_off], "u_offset": ctrl.u_off},
        "observer_form": {"Phi": _mat(o.Phi), "Gamma": [float(v) for v in o.Gam.ravel()],
                          "e": [float(v) for v in ctrl.e], "C": [float(v) for v in o.C.ravel()],
                          "L": [float(v) for v in o.L.ravel()],
                          "K": [float(v) for v in np.ravel(ctrl.K)], "Kr": ctrl.Kr,
                          "u_offset": ctrl.u_off},
        "gains": ctrl.gains.as_dict(),
        "observer_poles_z": lqg.complex_list(o.poles, 8),
        "limits": {"u_min": ctrl.limits[0], "u_max": ctrl.limits[1]},
        "torque_resolution_Nm": ctrl.resolution,
        "equations": ["xh = xp + L (y - C xp)", "u_cmd = u_offset + Kr r - K xh",
                      "u = resolution * floor(clamp(u_cmd, u_min, u_max) / resolution + 0.5)",
                      "xp <- Phi xh + Gamma u + e"],
    }
