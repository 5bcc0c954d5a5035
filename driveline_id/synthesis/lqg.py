"""LQ, LTR and loop analysis shared by the speed and gear-shift designs.

The linear-algebra core of chapters 5 and 6, on plain numpy matrices:

* the reference augmentation (5.13)-(5.16): slowly decaying constants r1, r2
  with pole ``-alpha`` appended to the plant state;
* the LQ gain with a cross term (5.17)-(5.21). The thesis prints Q and R
  swapped in (5.20)/(5.21); the gain here is the standard
  ``K_c = R^-1 (B_r^T P_c + N^T)`` with ``P_c`` the stabilising solution of
  ``A^T P + P A - (P B + N) R^-1 (P B + N)^T + Q = 0``;
* the Kalman gain tuned by loop transfer recovery (5.28)-(5.31):
  ``W = rho B B^T``, ``V = 1``;
* the input loop ``F_y G`` (5.39) as a python-control ``StateSpace`` and its
  phase and gain margins, and the closed-loop poles of plant plus observer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
from scipy import linalg

from driveline_id.errors import SolverError


def as_row(v: np.ndarray | list[float]) -> np.ndarray:
    """Return ``v`` as a 1 x n float row."""
    return np.atleast_2d(np.asarray(v, dtype=float)).reshape(1, -1)


def as_col(v: np.ndarray | list[float]) -> np.ndarray:
    """Return ``v`` as an n x 1 float column."""
    return np.asarray(v, dtype=float).reshape(-1, 1)


def augment_reference(A: np.ndarray, B: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Append the reference states r1, r2 with pole ``-alpha`` (5.13)-(5.16).

    Parameters
    ----------
    A, B
        Plant matrices (n x n, n x 1) of the linearised model (5.8).
    alpha
        Decay rate [1/s] of the modelled constants; small and positive so that
        the uncontrollable modes are stable and the Riccati equation is solvable.

    Returns
    -------
    A_r, B_r
        ``(n + 2) x (n + 2)`` and ``(n + 2) x 1``; ``x_r = (dx, r1, r2)``.
    """
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0 (got {alpha}); the r1, r2 modes must be stable")
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    A_r = np.zeros((n + 2, n + 2))
    A_r[:n, :n] = A
    A_r[n, n] = -alpha
    A_r[n + 1, n + 1] = -alpha
    B_r = np.vstack([as_col(B), np.zeros((2, 1))])
    return A_r, B_r


def criterion_matrices(
    M: np.ndarray, D: float, eta: float, S: np.ndarray
) -> tuple[np.ndarray, float, np.ndarray]:
    """Weights of the criteria (5.17)-(5.18) and (6.43)-(6.44) on ``x_r = (dx, r1, r2)``.

    Both criteria have the form ``(e1 x_r + D du)^2 + eta (e2 x_r + du)^2`` with
    ``e1 = (M 1 0)`` (performance output plus r1) and ``e2 = (S 0 1)`` (the part of the
    state in the control penalty plus r2).

    Parameters
    ----------
    M
        Performance-output row (1 x n): wheel-speed row for (5.6), (6.8) for (6.40).
    D
        Direct term of the performance output (0 for the speed criterion).
    eta
        Control weight of the criterion.
    S
        State row (1 x n) inside the control penalty: zero for (5.6),
        ``-mu_x`` times the wheel-speed row for (6.40).

    Returns
    -------
    Q, R, N
        ``Q = e1^T e1 + eta e2^T e2``, ``R = D^2 + eta``, ``N = e1^T D + eta e2^T``.
    """
    M = as_row(M)
    S = as_row(S)
    e1 = np.hstack([M, [[1.0, 0.0]]])
    e2 = np.hstack([S, [[0.0, 1.0]]])
    Q = e1.T @ e1 + eta * (e2.T @ e2)
    R = float(D) ** 2 + eta
    N = e1.T * float(D) + eta * e2.T
    return Q, R, N


def lq_cross(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: float | np.ndarray, N: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """LQ state feedback with cross term: minimise int x'Qx + u'Ru + 2 x'N u.

    Returns ``K = R^-1 (B^T P + N^T)`` and ``P`` (the thesis's (5.20)-(5.21) with
    Q and R in their standard places). Raises SolverError if no stabilising
    solution exists.
    """
    R = np.atleast_2d(np.asarray(R, dtype=float))
    try:
        P = linalg.solve_continuous_are(A, B, Q, R, s=N)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SolverError(
            f"LQ Riccati equation (5.21) has no stabilising solution: {exc}") from None
    K = np.linalg.solve(R, B.T @ P + N.T)
    return K, P


def ltr_kalman_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray, rho: float,
                    V: float = 1.0, W_extra: np.ndarray | None = None) -> np.ndarray:
    """Kalman gain (5.29)-(5.30) with the LTR choice (5.31): ``W = rho B B^T``, ``V``.

    Parameters
    ----------
    A, B, C
        Observer model; C is the 1 x n sensor row (engine or wheel speed).
    rho
        Recovery parameter; ``rho -> inf`` recovers the state-feedback loop.
    V
        Measurement noise intensity (1 in the thesis).
    W_extra
        Optional extra process-noise intensity added to ``W`` (e.g. a random walk on
        the load state of the load estimator (5.48)).

    Returns
    -------
    K_f
        n x 1 observer gain ``P_f C^T V^-1``.
    """
    B = as_col(B)
    C = as_row(C)
    W = rho * (B @ B.T)
    if W_extra is not None:
        W = W + np.asarray(W_extra, dtype=float)
    Vm = np.atleast_2d(float(V))
    try:
        P = linalg.solve_continuous_are(A.T, C.T, W, Vm)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SolverError(f"observer Riccati equation (5.30) has no stabilising solution: {exc}") \
            from None
    return P @ C.T / float(V)


def controller_ss(A: np.ndarray, B: np.ndarray, C: np.ndarray, K: np.ndarray,
                  Kf: np.ndarray) -> control.StateSpace:
    """The feedback controller ``F_y(s) = K (sI - A + B K + K_f C)^-1 K_f`` (4.15)."""
    B = as_col(B)
    C = as_row(C)
    K = as_row(K)
    Kf = as_col(Kf)
    return control.ss(A - B @ K - Kf @ C, Kf, K, np.zeros((1, 1)))


def plant_ss(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> control.StateSpace:
    """The plant ``G(s) = C (sI - A)^-1 B`` from u to the sensor."""
    return control.ss(A, as_col(B), as_row(C), np.zeros((1, 1)))


def loop_transfer(A: np.ndarray, B: np.ndarray, C: np.ndarray, K: np.ndarray,
                  Kf: np.ndarray) -> control.StateSpace:
    """The input return ratio ``F_y G`` (4.23), (5.39) of the LQG/LTR loop.

    The loop is broken at the plant input; negative feedback ``u = -F_y y`` closes it.
    """
    return control.series(plant_ss(A, B, C), controller_ss(A, B, C, K, Kf))


def state_feedback_loop(A: np.ndarray, B: np.ndarray, K: np.ndarray) -> control.StateSpace:
    """The full-state LQ return ratio ``K (sI - A)^-1 B`` (5.38)."""
    return control.ss(A, as_col(B), as_row(K), np.zeros((1, 1)))


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop transfer.

    Attributes
    ----------
    gain_margin
        Factor (not dB) by which the loop gain can grow (or, for ``gm < 1``, shrink)
        before instability; ``inf`` when the Nyquist curve never crosses the negative
        real axis.
    phase_margin_deg
        Phase margin [deg]; ``inf`` when the loop gain never crosses 1.
    gm_frequency
        Frequency [rad/s] of the phase crossover where ``gain_margin`` is taken (0 for
        a margin at steady state), ``nan`` if none.
    pm_frequency
        Frequency [rad/s] where ``|L| = 1``, ``nan`` if none.
    """

    gain_margin: float
    phase_margin_deg: float
    gm_frequency: float
    pm_frequency: float

    def as_dict(self) -> dict[str, float]:
        return {
            "phase_margin_deg": _clean(self.phase_margin_deg),
            "gain_margin": _clean(self.gain_margin),
            "gain_margin_frequency_rad_s": _clean(self.gm_frequency),
            "phase_margin_frequency_rad_s": _clean(self.pm_frequency),
        }


def _clean(v: float) -> float:
    v = float(v)
    if math.isnan(v):
        return v
    if math.isinf(v):
        return math.inf
    return v


#: gain margins above this, or found this many times above the fastest pole, count as inf
_GM_INF = 1e8
_W_INF = 1e4


def margins(L: control.StateSpace) -> Margins:
    """Phase and gain margins of the loop ``L`` (negative feedback), via
    ``control.stability_margins``.

    A gain margin at omega = 0 (``L(0) < 0``, as for the gear-shift loops (6.54),
    (6.55)) is reported like any other phase crossover.
    """
    gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(L, returnall=False)
    gm = math.inf if gm is None else float(gm)
    pm = math.inf if pm is None else float(pm)
    # a phase that only tends to -180 deg at high frequency gives a "crossover" far above
    # every pole of the loop with an astronomically large gain margin: that is infinite
    scale = max(1.0, float(np.max(np.abs(np.linalg.eigvals(L.A))))) if L.nstates else 1.0
    if math.isfinite(gm) and (gm > _GM_INF or float(wpc) > _W_INF * scale):
        gm = math.inf
    if not math.isfinite(gm):
        wpc = math.nan
    if not math.isfinite(pm):
        wgc = math.nan
    return Margins(gain_margin=gm, phase_margin_deg=pm,
                   gm_frequency=float(wpc), pm_frequency=float(wgc))


def closed_loop_matrix(A: np.ndarray, B: np.ndarray, C: np.ndarray, K: np.ndarray,
                       Kf: np.ndarray) -> np.ndarray:
    """System matrix of plant and observer in closed loop, state ``(x, x_hat)``.

    ``x' = A x - B K x_hat``, ``x_hat' = A x_hat - B K x_hat + K_f C (x - x_hat)``.
    """
    B = as_col(B)
    C = as_row(C)
    K = as_row(K)
    Kf = as_col(Kf)
    top = np.hstack([A, -B @ K])
    bottom = np.hstack([Kf @ C, A - B @ K - Kf @ C])
    return np.vstack([top, bottom])


def closed_loop_poles(A: np.ndarray, B: np.ndarray, C: np.ndarray, K: np.ndarray,
                      Kf: np.ndarray) -> np.ndarray:
    """Poles [1/s] of the LQG loop: ``eig(A - B K)`` together with ``eig(A - K_f C)``,
    sorted by real part then imaginary part."""
    p = np.linalg.eigvals(closed_loop_matrix(A, B, C, K, Kf))
    return sort_poles(p)


def sort_poles(p: np.ndarray) -> np.ndarray:
    """Sort poles by real part (slowest last), then imaginary part, imaginary parts of
    conjugate pairs made exactly opposite."""
    p = np.asarray(p, dtype=complex)
    p = np.where(np.abs(p.imag) < 1e-9 * np.maximum(1.0, np.abs(p)), p.real + 0j, p)
    order = np.lexsort((p.imag, p.real))
    return p[order]


def transmission_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray,
                       D: float = 0.0) -> np.ndarray:
    """Finite zeros [1/s] of ``C (sI - A)^-1 B + D`` (SISO), e.g. of ``G_um``."""
    return sort_poles(control.zeros(control.ss(A, as_col(B), as_row(C), np.atleast_2d(D))))


def complex_list(p: np.ndarray, digits: int = 6) -> list:
    """Poles or zeros as YAML values, every one the same way: ``[re, im]`` (im = 0 for a
    real one) to ``digits`` significant digits, so that a reader never has to tell a
    scalar from a pair."""
    def sig(v: float) -> float:
        return float(f"{v:.{digits}g}") if v != 0 and np.isfinite(v) else float(v)

    return [[sig(float(z.real)), sig(float(z.imag))]
            for z in np.asarray(p, dtype=complex).ravel()]


# --- stationary point of a linear model (5.3)-(5.5) ------------------------------------

@dataclass(frozen=True)
class StationaryMap:
    """The stationary point as a linear map of wheel speed and load (5.3)-(5.4).

    ``x0 = delta_x w + delta_l l`` and ``u0 = lambda_x w + lambda_l l`` solve
    ``A x + B u + H l = 0`` (5.5) with ``M_w x = w`` (M_w the wheel-speed row).

    Attributes
    ----------
    delta_x : ndarray
        State per unit wheel speed [state units / (rad/s)].
    delta_l : ndarray
        State per unit load [state units / Nm].
    lambda_x : float
        Torque per unit wheel speed [Nm s/rad]; ``(b1 i^2 + b2)/i`` for Model 1.
    lambda_l : float
        Torque per unit load [-]; ``1/i`` for Model 1.
    """

    delta_x: np.ndarray
    delta_l: np.ndarray
    lambda_x: float
    lambda_l: float

    def point(self, wheel_speed: float, load: float) -> tuple[np.ndarray, float]:
        """``(x0, u0)`` at a wheel speed [rad/s] and load [Nm]."""
        x0 = self.delta_x * wheel_speed + self.delta_l * load
        u0 = self.lambda_x * wheel_speed + self.lambda_l * load
        return x0, float(u0)


def stationary_map(A: np.ndarray, B: np.ndarray, H: np.ndarray,
                   M_w: np.ndarray) -> StationaryMap:
    """Solve (5.5) for the stationary maps (5.3)-(5.4) of a linear model."""
    n = A.shape[0]
    kkt = np.block([[A, as_col(B)], [as_row(M_w), np.zeros((1, 1))]])
    try:
        sx = np.linalg.solve(kkt, np.r_[np.zeros(n), 1.0])
        sl = np.linalg.solve(kkt, np.r_[-as_col(H).ravel(), 0.0])
    except np.linalg.LinAlgError:
        raise SolverError("the model has no unique stationary point (5.5)") from None
    return StationaryMap(sx[:n], sl[:n], float(sx[n]), float(sl[n]))


# --- observer ------------------------------------------------------------------------

@dataclass(frozen=True)
class Observer:
    """Kalman filter (5.28)-(5.31) on the design model, optionally with the load state.

    ``x_hat' = A_o x_hat + B_o u + e_o + K_f (y - C_o x_hat)`` in absolute
    coordinates, with ``e_o = H l`` for a known load and ``e_o = 0`` with the load
    estimator (5.49)-(5.52), whose last state is the estimated load ``l_hat`` [Nm].

    Attributes
    ----------
    sensor : str
        ``engine`` (C_m (4.11)) or ``wheel`` (C_w (4.12)).
    rho : float
        LTR parameter of ``W = rho B B^T`` (5.31).
    A, B, C : ndarray
        Observer model (augmented with the load state when ``with_load``).
    Kf : ndarray
        Observer gain, n x 1.
    with_load : bool
        True for the load estimator (5.48)-(5.53).
    load_noise : float
        Load random-walk intensity relative to ``rho``: ``W_ll = load_noise rho``
        [1/s^2] (load estimator only).
    """

    sensor: str
    rho: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Kf: np.ndarray
    with_load: bool = False
    load_noise: float = 0.0

    @property
    def poles(self) -> np.ndarray:
        """Observer poles ``eig(A - K_f C)`` [1/s]."""
        return sort_poles(np.linalg.eigvals(self.A - self.Kf @ self.C))

    @property
    def n(self) -> int:
        return self.A.shape[0]


SENSORS = ("engine", "wheel")


def sensor_row(C3: np.ndarray, sensor: str) -> np.ndarray:
    """The 1 x n row of ``C`` (rows engine, transmission, wheel speed) for a sensor."""
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}, got {sensor!r}")
    return as_row(C3[0 if sensor == "engine" else 2])


def ltr_observer(A: np.ndarray, B: np.ndarray, H: np.ndarray, C3: np.ndarray, sensor: str,
                 rho: float, with_load: bool = False, load_noise: float = 0.0) -> Observer:
    """LTR Kalman filter (5.28)-(5.31), or with the load estimator (5.48)-(5.52).

    Parameters
    ----------
    A, B, H
        Design model (4.1).
    C3
        Output matrix with rows engine, transmission, wheel speed.
    sensor
        ``engine`` or ``wheel``.
    rho
        LTR parameter, ``W = rho B B^T``, ``V = 1`` (5.31).
    with_load
        Augment the state with the load ``x_4 = l``, ``x_4' = 0`` (5.48).
    load_noise
        Random-walk intensity of the load relative to ``rho``, ``W_ll = load_noise rho``
        [1/s^2]; needed (> 0) for the load estimator, since the noise ``rho B B^T`` alone
        does not reach the load state. Tied to ``rho`` so that the estimate converges
        about equally fast for both sensors (2000 gives a load pole near -0.7 1/s for the
        thesis's gear-1 example with either sensor).
    """
    C = sensor_row(C3, sensor)
    B = as_col(B)
    if not with_load:
        Kf = ltr_kalman_gain(A, B, C, rho)
        return Observer(sensor, float(rho), np.array(A, dtype=float), B, C, Kf)
    if not load_noise > 0:
        raise ValueError("the load estimator needs a load noise intensity > 0")
    n = A.shape[0]
    A_l = np.zeros((n + 1, n + 1))
    A_l[:n, :n] = A
    A_l[:n, n] = as_col(H).ravel()
    B_l = np.vstack([B, [[0.0]]])
    C_l = np.hstack([C, [[0.0]]])
    W_extra = np.zeros((n + 1, n + 1))
    W_extra[n, n] = load_noise * rho
    Kf = ltr_kalman_gain(A_l, B_l, C_l, rho, W_extra=W_extra)
    return Observer(sensor, float(rho), A_l, B_l, C_l, Kf, True, float(load_noise))


class LoopDesign:
    """What speed and gear-shift designs share: the observer's sensor and rho, and
    the operating point (needs ``observer``, ``dm``, ``wheel_speed`` and ``load``)."""

    @property
    def sensor(self) -> str:
        return self.observer.sensor

    @property
    def rho(self) -> float:
        return self.observer.rho

    def operating_point(self) -> tuple[np.ndarray, float]:
        return self.dm.stationary.point(self.wheel_speed, self.load)


@dataclass
class LoopAnalysis:
    """The observer and the robustness figures of a state feedback ``Kx`` (sections 5.4,
    6.6): what the speed and gear-shift designs analyse alike."""

    observer: Observer
    loop_observer: Observer
    loop: control.StateSpace
    margins: Margins
    state_feedback_margins: Margins
    closed_loop_poles: np.ndarray
    open_loop_poles: np.ndarray
    zeros_um: np.ndarray


def analyse_loop(dm, Kx: np.ndarray, sensor: str, rho: float, *, load_estimator: bool,
                 load_noise: float) -> LoopAnalysis:
    """LTR observer (5.28)-(5.31) and the loop of ``Kx`` on the design model ``dm``.

    The margins and closed-loop poles are those of the loop ``F_y G`` (5.39) with the
    plain observer (the load estimator (5.48)-(5.53), if asked for, is only the
    ``observer`` the controller runs); the state-feedback margins are of
    ``K_c (sI - A)^-1 B`` (5.38); the zeros are those of ``G_um`` (engine speed).
    """
    loop_obs = ltr_observer(dm.A, dm.B, dm.H, dm.C, sensor, rho)
    obs = loop_obs if not load_estimator else ltr_observer(
        dm.A, dm.B, dm.H, dm.C, sensor, rho, with_load=True, load_noise=load_noise)
    L = loop_transfer(dm.A, dm.B, loop_obs.C, Kx, loop_obs.Kf)
    return LoopAnalysis(
        observer=obs, loop_observer=loop_obs, loop=L, margins=margins(L),
        state_feedback_margins=margins(state_feedback_loop(dm.A, dm.B, Kx)),
        closed_loop_poles=closed_loop_poles(dm.A, dm.B, loop_obs.C, Kx, loop_obs.Kf),
        open_loop_poles=sort_poles(np.linalg.eigvals(dm.A)),
        zeros_um=transmission_zeros(dm.A, dm.B, dm.C_m))
