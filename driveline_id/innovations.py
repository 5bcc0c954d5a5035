"""Residuals where the noise is: a fitted model's readings at the logging instants.

The fit compares the model with data interpolated onto a 100 Hz grid and
low-pass filtered at 6 Hz; on that grid even the true model's residual is
coloured (the interpolation and the filter correlate neighbouring points), so
whiteness tests there cannot tell a right model from a wrong one. Here the
model is compared with the samples as they were logged:

* **Readings.** Each logged speed is a cog-wheel reading, the mean speed over
  the last cog interval, on average one interval T = 2 pi / (cogs |omega|) old
  (:func:`driveline_id.models.components.cog_interval`). It is compared with
  the model's speed at the instant it describes, its time stamp minus T (the
  model's fitted cogs with ``cog_wheel_averaging``, else the cogs the fit's
  data were moved back with, else none): exact for a delay of any length.
  The speed passes the model's sensor filter (3.6) if it has one.
* **Input.** The model is driven by the logged u = M_m - M_fr:m, unfiltered and
  linear between the logging instants, its samples corrected for the average
  smoothing of linear interpolation (:func:`unsmoothed_input`).
* **Simulation residual** (:func:`simulate_readings`): the model simulated
  from its initial state, parameters fixed (output error).
* **One-step prediction errors** (:func:`predict_readings`): a Kalman
  predictor of the model (extended for nonlinear models) with a physical noise
  model: a white torque disturbance of intensity ``q_u`` [Nm^2 s] where u acts
  (the torque between logging instants is not known: a ramp that starts
  between two instants puts a random impulse of up to ~2 Nm s into the
  engine), a white load disturbance ``q_l`` [Nm^2 s] on the wheel (road), and
  white measurement noise per speed ``r`` [rad^2/s^2]. The five intensities
  are found by maximum likelihood on the same data. For a model that explains
  the data these innovations are white and independent of the input, whatever
  the noise levels; a model that misses an effect leaves structure that a
  torque or load disturbance cannot produce. Each speed is one measurement
  update at its own instant, in time order, so the innovations of all
  channels form one sequence of independent scalars under the model.

The innovations serve the residual tests of :mod:`driveline_id.validate` and
the likelihood comparison of :mod:`driveline_id.diagnosis`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import SolverError
from .estimate.native import native_functions
from .models import OUTPUT_NAMES, DrivelineModel
from .preprocess import RawSamples, cog_sensor_delay, cog_shifted_times
from .simulate import discrete_step, stable_substeps

#: innovations of the first seconds after the start are left out of likelihoods and
#: tests: the predictor's state starts from the output-error fit with a guessed
#: uncertainty and settles within a few driveline periods
BURN_IN_S = 1.0
#: search range of the noise intensities, as factors on their starting values
NOISE_RANGE = 1e6
#: RK4 sub-steps of a prediction: at least this many per second of the longest step
MIN_SUBSTEPS = 1


@dataclass
class NoiseModel:
    """Noise intensities of the Kalman predictor.

    Attributes
    ----------
    torque
        Intensity q_u of a white torque disturbance where u acts [Nm^2 s].
    load
        Intensity q_l of a white load disturbance on the wheel [Nm^2 s].
    measurement
        Variances r of the engine, transmission and wheel speed readings [rad^2/s^2].
    """

    torque: float
    load: float
    measurement: np.ndarray

    def vector(self) -> np.ndarray:
        return np.concatenate([[self.torque, self.load], np.asarray(self.measurement)])

    @classmethod
    def from_vector(cls, v: np.ndarray) -> NoiseModel:
        v = np.asarray(v, dtype=float)
        return cls(float(v[0]), float(v[1]), v[2:5].copy())

    def as_dict(self) -> dict:
        return {"torque_Nm2s": float(self.torque), "load_Nm2s": float(self.load),
                "measurement_std": dict(zip(OUTPUT_NAMES,
                                            map(float, np.sqrt(self.measurement)),
                                            strict=True))}


@dataclass
class Events:
    """Logged speed readings as measurement events in time order.

    Attributes
    ----------
    time
        The instant each reading describes [s]: its time stamp minus its cog delay.
    logged
        Its time stamp [s].
    channel
        0 engine, 1 transmission, 2 wheel speed.
    value
        The reading [rad/s].
    u
        The input at ``time`` [Nm] (linear between the logging instants).
    index
        Row of the log the reading is from (pairs the events of two models).
    jitter
        ``T^2 / 12`` [s^2] of each reading, T its cog interval: the last cog passed a
        uniformly distributed time before the logging instant, so the reading's
        instant is uncertain by that variance, and the reading by it times the
        square of the speed's rate of change (0 without a cog-wheel sensor).
    """

    time: np.ndarray
    logged: np.ndarray
    channel: np.ndarray
    value: np.ndarray
    u: np.ndarray
    index: np.ndarray
    jitter: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.time.size)


@dataclass
class Readings:
    """A model's readings at the logging instants and their residuals.

    Attributes
    ----------
    events
        The measurements.
    prediction
        The model's reading at each event [rad/s] (simulated, or predicted one step
        ahead).
    variance
        Predicted variance of each reading [rad^2/s^2] (the innovation variance of
        the Kalman predictor; the measurement variance for a simulation).
    kind
        ``simulation`` or ``one_step_prediction``.
    noise
        The noise model of a prediction (None for a simulation).
    t0
        Start of the data [s]; events before ``t0 + BURN_IN_S`` are left out of
        :meth:`used`.
    """

    events: Events
    prediction: np.ndarray
    variance: np.ndarray
    kind: str
    noise: NoiseModel | None = None
    t0: float = 0.0
    burn_in_s: float = BURN_IN_S
    extra: dict = field(default_factory=dict)

    @property
    def residual(self) -> np.ndarray:
        return self.events.value - self.prediction

    @property
    def used(self) -> np.ndarray:
        """Mask of the events past the burn-in."""
        return self.events.logged >= self.t0 + self.burn_in_s

    def loglik_terms(self) -> np.ndarray:
        """Gaussian log-likelihood of each used event."""
        e, s = self.residual[self.used], self.variance[self.used]
        return -0.5 * (np.log(2 * math.pi * s) + e * e / s)

    def channel(self, c: int, normalised: bool = True) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
        """(logged time, residual, input) of channel ``c`` past the burn-in; the residual
        divided by its predicted standard deviation if ``normalised``."""
        m = self.used & (self.events.channel == c)
        e = self.residual[m]
        if normalised:
            e = e / np.sqrt(self.variance[m])
        return self.events.logged[m], e, self.events.u[m]

    def rms(self) -> dict[str, float]:
        out = {}
        for c, name in enumerate(OUTPUT_NAMES):
            _, e, _ = self.channel(c, normalised=False)
            out[name] = float(np.sqrt(np.mean(e * e))) if e.size else float("nan")
        return out


def reading_cogs(model: DrivelineModel, values: dict[str, float],
                 data_cogs: dict[str, float] | None) -> dict[str, float]:
    """Cogs per revolution whose delay each logged speed carries, as the model sees it:
    the model's own with ``cog_wheel_averaging``, else those the fit's data were moved
    back with (``data_cogs``), else none."""
    if model.has_cog_sensors:
        return {out: float(values[name]) for out, name in model.cog_parameters.items()}
    return {k: float(v) for k, v in (data_cogs or {}).items() if v}


def measurement_events(raw: RawSamples, cogs: dict[str, float], t0: float, t1: float
                       ) -> Events:
    """The readings logged within ``[t0, t1]`` whose instants (time stamp minus cog delay,
    :func:`driveline_id.preprocess.cog_shifted_times`) are not before ``t0``, in time
    order (stable: at equal instants engine before transmission before wheel)."""
    times, logged, chans, vals, idx, jit = [], [], [], [], [], []
    rows = np.arange(len(raw.t))
    for c, name in enumerate(OUTPUT_NAMES):
        y = raw.y[:, c]
        n = cogs.get(name)
        tc = cog_shifted_times(raw.t, y, n) if n else raw.t.copy()
        keep = (raw.t >= t0) & (raw.t <= t1) & (tc >= t0) & np.isfinite(y)
        times.append(tc[keep])
        logged.append(raw.t[keep])
        chans.append(np.full(int(keep.sum()), c))
        vals.append(y[keep])
        idx.append(rows[keep])
        delay = cog_sensor_delay(y[keep], n) if n else np.zeros(int(keep.sum()))
        jit.append(delay * delay / 12.0)
    time = np.concatenate(times)
    order = np.lexsort((np.concatenate(chans), time))
    time = time[order]
    u = np.interp(time, raw.t, unsmoothed_input(raw.t, raw.u))
    return Events(time, np.concatenate(logged)[order], np.concatenate(chans)[order],
                  np.concatenate(vals)[order], u, np.concatenate(idx)[order],
                  np.concatenate(jit)[order])


def unsmoothed_input(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Input samples that undo, on average, the smoothing of linear interpolation.

    Between samples k and k+1 (interval h) the linear interpolant of a signal with
    curvature u'' lies above it by ``u'' (t - t_k)(t_{k+1} - t) / 2``, by ``u'' h^2 / 12``
    on average: interpolation smears every torque ramp (it starts earlier and ends
    later), and the model driven by it runs ahead of the driveline while the torque
    rises, by a speed error proportional to du/dt. With samples 0.05-0.11 s apart
    that error is visible to a precise speed sensor (a gear-8 log: the true model's
    transmission prediction errors correlated with u at p = 2e-12). Each interior
    sample is moved by ``-h_k^2 u''_k / 12`` (u''_k the second divided difference, h_k
    the mean of its two intervals), which keeps the interpolant's integral over the
    ramp and removes the average lead.
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    if u.size < 3:
        return u.copy()
    h = np.diff(t)
    slope = np.diff(u) / h
    hbar = 0.5 * (h[1:] + h[:-1])
    curvature = (slope[1:] - slope[:-1]) / hbar
    out = u.copy()
    out[1:-1] -= hbar * hbar * curvature / 12.0
    return out


def _augmented(lin: tuple) -> np.ndarray:
    """The linear model (A, B, H, C) augmented by u, du/dt and the load: its matrix
    exponential over tau holds ``(Phi, psi_1, psi_2, psi_l)`` of
    ``x(tau) = Phi x + psi_1 u(0) + psi_2 du/dt + psi_l l`` for u linear in time."""
    A, B, H, _ = lin
    n = A.shape[0]
    aug = np.zeros((n + 3, n + 3))
    aug[:n, :n], aug[:n, n], aug[n, n + 1], aug[:n, n + 2] = A, B.ravel(), 1.0, H.ravel()
    return aug


def _linear_response(lin: tuple, tau: float) -> tuple[np.ndarray, ...]:
    """``(Phi, psi_1, psi_2, psi_l)`` of a linear model over ``tau`` seconds
    (:func:`_augmented`)."""
    from scipy.linalg import expm

    n = lin[0].shape[0]
    E = expm(_augmented(lin) * tau)
    return E[:n, :n], E[:n, n], E[:n, n + 1], E[:n, n + 2]


#: resolution of the reading instants within a grid step of a linear model [s]: the
#: output moves by microradians per second in it
READING_RESOLUTION = 1e-4


def _reading_rows(lin: tuple, events: Events, cell: np.ndarray, t0: float, h: float,
                  ug: np.ndarray, load: float) -> tuple[np.ndarray, np.ndarray]:
    """Each reading of a linear model as ``row . x_j + offset`` with x_j the state at the
    start of its grid step: the output ``C x`` at the reading's instant, u linear over
    the step (instants rounded to ``READING_RESOLUTION``; the exponentials at its
    multiples are powers of one)."""
    from scipy.linalg import expm

    C = lin[3]
    n = C.shape[1]
    k = np.round((events.time - (t0 + cell * h)) / READING_RESOLUTION).astype(int)
    k = np.clip(k, 0, None)
    step = expm(_augmented(lin) * READING_RESOLUTION)
    table = [np.eye(n + 3)]
    for _ in range(int(k.max()) if k.size else 0):
        table.append(table[-1] @ step)
    E = np.stack(table)                                   # (K, n + 3, n + 3)
    Ek = E[k]
    Cc = C[events.channel]                                # (m, n)
    rows = np.einsum("mi,mij->jm", Cc, Ek[:, :n, :n])
    du = (ug[cell + 1] - ug[cell]) / h
    resp = (Ek[:, :n, n] * ug[cell][:, None] + Ek[:, :n, n + 1] * du[:, None]
            + Ek[:, :n, n + 2] * load)
    offsets = np.einsum("mi,mi->m", Cc, resp)
    return rows, offsets


def _propagation(model: DrivelineModel, h: float, n_sub: int,
                 p_value: np.ndarray | None) -> ca.Function:
    """``(x, u0, u1, p) -> (x after h, its Jacobians in x, in a constant u, in the load)``.

    A linear model is propagated exactly (given ``p_value``): with u linear over the
    step, ``x(h) = Phi x + (Psi_1 - Psi_2 / h) u0 + Psi_2 / h u1 + Psi_l l`` from the
    matrix exponential of the model augmented by u and du/dt (a stiff mode, such as a
    propeller shaft's, then costs nothing); a nonlinear one by ``n_sub`` RK4 steps.
    """
    n = model.n_states
    npar = len(model.param_names)
    x = ca.SX.sym("x", n)
    u0 = ca.SX.sym("u0")
    u1 = ca.SX.sym("u1")
    p = ca.SX.sym("p", npar)
    if model.is_linear and p_value is not None:
        Phi, psi1, psi2, psil = _linear_response(model.linearise(p_value), h)
        g0, g1 = psi1 - psi2 / h, psi2 / h
        xn = (ca.mtimes(ca.DM(Phi), x) + ca.DM(g0) * u0 + ca.DM(g1) * u1
              + ca.DM(psil) * p[npar - 1])
        outs = [xn, ca.DM(Phi), ca.DM(psi1), ca.DM(psil)]
    else:
        xn = discrete_step(model, "rk4", h, n_sub)(x, u0, u1, p)
        outs = [xn, ca.jacobian(xn, x), ca.jacobian(xn, u0) + ca.jacobian(xn, u1),
                ca.jacobian(xn, p)[:, npar - 1]]    # the load l is the last parameter
    return ca.Function("propagate", [x, u0, u1, p], outs)


def kalman_step(model: DrivelineModel, h: float, n_sub: int, slots: int,
                p_value: np.ndarray | None = None) -> ca.Function:
    """One grid step of the Kalman predictor: up to ``slots`` scalar readings, then the
    prediction over ``h`` seconds.

    ``(x, P, u0, u1, y[slots], tau[slots], channel one-hots (3, slots), rows (n, slots),
    offsets[slots], jitters[slots], mask[slots], log noise (5), p) -> (x_next, P_next,
    predictions[slots], variances[slots])``. A reading ``tau`` seconds after the step's
    start is predicted, for a linear model exactly as ``row . x + offset`` (the
    model's output at that instant, :func:`_reading_rows`), for a nonlinear one as
    ``g(x) + tau dg/dt``; its variance from the covariance, the measurement noise and
    the reading's jitter (:class:`Events`);
    the readings update the state one after the other (``mask`` 0: an empty slot).
    The state then moves over ``h`` (:func:`_propagation`), the covariance by the step's
    Jacobian; a disturbance torque of intensity q held over the step adds
    ``q G G^T / h`` with G the response to a unit torque (the same for the load).
    """
    n = model.n_states
    npar = len(model.param_names)
    x_in = ca.SX.sym("x", n)
    P_in = ca.SX.sym("P", n, n)
    x, P = x_in, P_in
    u0 = ca.SX.sym("u0")
    u1 = ca.SX.sym("u1")
    y = ca.SX.sym("y", slots)
    tau = ca.SX.sym("tau", slots)
    C = ca.SX.sym("c", 3, slots)
    rows = ca.SX.sym("rows", n, slots)
    offsets = ca.SX.sym("offsets", slots)
    jitter = ca.SX.sym("jitter", slots)
    mask = ca.SX.sym("mask", slots)
    exact = model.is_linear and p_value is not None
    lq = ca.SX.sym("log_noise", 5)
    p = ca.SX.sym("p", npar)
    q = ca.exp(lq)
    xg = ca.SX.sym("xg", n)
    G = ca.jacobian(model.g(xg, p), xg)              # the outputs are linear in the state
    G = ca.substitute(G, xg, x)
    ug = ca.SX.sym("ug")
    pg = ca.SX.sym("pg", npar)
    fg = model.f(xg, ug, pg)
    f_and_jac = ca.Function("f_and_jac", [xg, ug, pg], [fg, ca.jacobian(fg, xg)])
    preds, vars_ = [], []
    for k in range(slots):
        c = C[:, k]
        dx, A = f_and_jac(x, u0, p)
        if exact:
            H = rows[:, k].T
            pred = ca.dot(rows[:, k], x) + offsets[k]
        else:
            H = ca.mtimes(c.T, G + tau[k] * ca.mtimes(G, A))
            pred = ca.dot(c, model.g(x, p) + tau[k] * ca.mtimes(G, dx))
        # sensor noise, and the uncertain instant of a cog-wheel reading times the rate of
        # change of the speed it reads
        r = ca.dot(c, q[2:5]) + jitter[k] * ca.dot(c, ca.mtimes(G, dx)) ** 2
        PH = ca.mtimes(P, H.T)
        S = ca.dot(H.T, PH) + r
        x = x + mask[k] * PH * ((y[k] - pred) / S)
        # the covariance update of a scalar reading with the optimal gain, as a
        # symmetric rank-one downdate (equal to the Joseph form, in O(n^2))
        P = P - (mask[k] / S) * ca.mtimes(PH, PH.T)
        preds.append(pred)
        vars_.append(S)
    xn, Phi, Gu, Gl = _propagation(model, h, n_sub, p_value)(x, u0, u1, p)
    Q = (q[0] * ca.mtimes(Gu, Gu.T) + q[1] * ca.mtimes(Gl, Gl.T)) / h
    Pn = ca.mtimes([Phi, P, Phi.T]) + Q
    Pn = 0.5 * (Pn + Pn.T)
    fun = ca.Function("kalman_step", [x_in, P_in, u0, u1, y, tau, C, rows, offsets, jitter,
                                       mask, lq, p],
                      [xn, Pn, ca.vertcat(*preds), ca.vertcat(*vars_)])
    return fun.expand()


#: grid step of the Kalman predictor of a linear model [s] (readings are placed exactly
#: within a step)
KF_STEP = 0.02
#: and of a nonlinear model, whose readings are placed within their step by a first-order
#: prediction: its error tau^2/2 d2y/dt2 is below a thousandth of a rad/s on a torque
#: ramp of 3000 Nm/s at 5 ms
KF_STEP_NONLINEAR = 0.005
#: passes of the filter, forward and reverse, a noise fit makes (L-BFGS-B's likelihoods
#: with their gradients: 6.4 on average over the sample diagnosis's 24 noise fits; and
#: the predictions): only the decision to compile the filter's step depends on it
KF_EXPECTED_CALLS = 8


#: instructions of the filter's body, several grid steps, at most (or one step): CasADi's
#: dispatch of each call (about 5 us per call forward and back) costs as much as a
#: compiled nonlinear step; measured on the sample's validation part, one likelihood with
#: its gradient: Model 3 (a step of 2 586 instructions, 11 973 steps) 0.17 s one step to
#: a call, 0.12 s three, 0.09 s seven; the backlash model 0.16 s one, 0.08 s eight; with
#: its reverse sweep (about twice as long) the body is compiled at -O1 in pieces
KF_GROUP_INSTRUCTIONS = 20000
#: grid steps per call of the body at most
KF_GROUP_MAX = 8


def kalman_group(step_instructions: int) -> int:
    """Grid steps per call of the Kalman predictor's body, for a step of
    ``step_instructions`` SX instructions (:data:`KF_GROUP_INSTRUCTIONS`)."""
    return max(1, min(KF_GROUP_MAX, KF_GROUP_INSTRUCTIONS // max(step_instructions, 1)))


class _Predictor:
    """The Kalman predictor of one model on one set of events, started at ``x0``, as
    CasADi functions of the log-noise vector (so that its likelihood has an exact
    gradient) and of the initial covariance (zero: the simulation)."""

    def __init__(self, model: DrivelineModel, p: np.ndarray, x0: np.ndarray,
                 events: Events, t0: float, used: np.ndarray, raw_t: np.ndarray,
                 raw_u: np.ndarray, calls: int = 1):
        self.events = events
        x0 = np.asarray(x0, dtype=float)
        n = model.n_states
        m = len(events)
        # a step short enough that few readings share it (and, for a nonlinear model,
        # that the first-order placement within the step is exact enough)
        rate = m / max(float(events.time[-1] - t0), 1e-3)
        h = min(KF_STEP if model.is_linear else KF_STEP_NONLINEAR, 2.0 / max(rate, 1e-3))
        J = int(np.floor((float(events.time[-1]) - t0) / h)) + 1
        cell = np.minimum(((events.time - t0) / h).astype(int), J - 1)
        counts = np.bincount(cell, minlength=J)
        slots = max(1, int(counts.max()))
        order = np.argsort(cell, kind="stable")
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.empty(m, dtype=int)
        slot[order] = np.arange(m) - np.repeat(first, counts)
        # the first two grid instants fix the RK4 sub-steps, and so the step's algorithm
        tg = t0 + h * np.arange(2)
        n_sub = max(MIN_SUBSTEPS, stable_substeps(model, p, float(tg[1] - tg[0]), "rk4", x0))
        step = kalman_step(model, h, n_sub, slots, p)
        # several grid steps per call of the filter's body: CasADi's dispatch of each
        # call (about 5 us per step forward and back) costs more than a compiled step;
        # the last call's steps after the last reading are masked and predict nothing read
        group = kalman_group(step.n_instructions())
        J_calls = -(-J // group)
        J_pad = J_calls * group
        Y = np.zeros((slots, J_pad))
        T = np.zeros((slots, J_pad))
        Cm = np.zeros((3 * slots, J_pad))
        M = np.zeros((slots, J_pad))
        Y[slot, cell] = events.value
        T[slot, cell] = events.time - (t0 + cell * h)
        Cm[3 * slot + events.channel, cell] = 1.0
        M[slot, cell] = 1.0
        Cm[0::3][M == 0] = 1.0             # empty slots read the engine speed, masked
        tg = t0 + h * np.arange(J_pad + 1)
        ug = np.interp(tg, raw_t, unsmoothed_input(raw_t, raw_u))
        R = np.zeros((n * slots, J_pad))
        O = np.zeros((slots, J_pad))
        Jt = np.zeros((slots, J_pad))
        if events.jitter is not None:
            Jt[slot, cell] = events.jitter
        if model.is_linear:
            rows, offs = _reading_rows(model.linearise(p), events, cell, t0, h, ug, float(p[-1]))
            for i in range(n):
                R[slot * n + i, cell] = rows[i]
            O[slot, cell] = offs
        zs = ca.MX.sym("z", n + n * n)
        lq = ca.MX.sym("lq", 5)
        u0i, u1i = ca.MX.sym("u0", 1, group), ca.MX.sym("u1", 1, group)
        yi, ti, mi, oi, ji = (ca.MX.sym(nm, slots, group)
                              for nm in ("y", "tau", "mask", "offsets", "jitter"))
        ci = ca.MX.sym("c", 3 * slots, group)
        ri = ca.MX.sym("rows", n * slots, group)
        z, outs = zs, []
        for k in range(group):
            xn, Pn, pred, S = step(z[:n], ca.reshape(z[n:], n, n), u0i[k], u1i[k], yi[:, k],
                                   ti[:, k], ca.reshape(ci[:, k], 3, slots),
                                   ca.reshape(ri[:, k], n, slots), oi[:, k], ji[:, k],
                                   mi[:, k], lq, ca.DM(p))
            z = ca.vertcat(xn, ca.vec(Pn))
            outs.append(ca.vertcat(pred, S))
        body = ca.Function("body", [zs, u0i, u1i, yi, ti, ci, ri, oi, ji, mi, lq],
                           [z, ca.horzcat(*outs)])
        step = body.expand()
        # compiled with its reverse sweep where a compiler is found (the same numbers;
        # driveline_id.estimate.native), else in CasADi's virtual machine
        native = native_functions([step], J_calls, calls, reverse=True)[0]
        if native is not None:
            # its constants held in a wrapper: a mapaccum of the library's function
            # itself is several times slower to build
            args = [ca.MX.sym(step.name_in(j), step.sparsity_in(j)) for j in range(step.n_in())]
            step = ca.Function("kalman_body", args, native[0](*args, ca.DM(native[1])))
        acc = step.mapaccum("kalman", J_calls)
        P0_sym = ca.MX.sym("P0", n, n)
        lq_sym = ca.MX.sym("log_noise", 5)
        z0 = ca.vertcat(ca.DM(x0), ca.vec(P0_sym))
        _, out = acc(z0, ca.DM(ug[:-1]).T, ca.DM(ug[1:]).T, ca.DM(Y), ca.DM(T),
                     ca.DM(Cm), ca.DM(R), ca.DM(O), ca.DM(Jt), ca.DM(M),
                     ca.repmat(lq_sym, 1, J_calls))
        # the prediction and variance of each event, from its cell and slot
        flat = (slot * J_pad + cell).tolist()
        pred_all = ca.vec(out[:slots, :].T)[flat]
        S_all = ca.vec(out[slots:, :].T)[flat]
        e = ca.DM(events.value) - pred_all
        w = ca.DM(used.astype(float))
        nll = 0.5 * ca.sum1(w * (ca.log(2 * math.pi * S_all) + e * e / S_all))
        #: (log noise, initial covariance P0) -> (predictions, their variances)
        self.run = ca.Function("predict", [lq_sym, P0_sym], [pred_all, S_all])
        self._nll = (lq_sym, P0_sym, nll)
        self._nll_fn: ca.Function | None = None

    def nll(self, log_noise: np.ndarray, P0: np.ndarray) -> tuple:
        """The negative log-likelihood of the used readings and its gradient in the log
        noise, the filter started with covariance ``P0`` (built on first use: a
        simulation never asks for it, and the gradient through the filter costs a third
        of a second to build)."""
        if self._nll_fn is None:
            lq_sym, P0_sym, nll = self._nll
            self._nll_fn = ca.Function("nll", [lq_sym, P0_sym],
                                       [nll, ca.gradient(nll, lq_sym)])
        return self._nll_fn(log_noise, P0)


def _initial_covariance(model: DrivelineModel, x0: np.ndarray) -> np.ndarray:
    # the output-error fit's state is good to about a per cent of each state's size;
    # the burn-in covers the rest
    scale = np.maximum(np.abs(np.asarray(x0, dtype=float)) * 0.01, 1e-4)
    return np.diag(scale ** 2)


def simulate_readings(model: DrivelineModel, values: dict[str, float], raw: RawSamples,
                      x0: np.ndarray, t0: float, t1: float,
                      data_cogs: dict[str, float] | None = None,
                      measurement_var: np.ndarray | None = None) -> Readings:
    """The model simulated from ``x0`` at ``t0`` (parameters fixed, no disturbance) and
    read at the logging instants in ``[t0, t1]`` (module docstring)."""
    return _simulation(model, values, raw, x0, t0, t1, data_cogs, measurement_var)[0]


def _simulation(model: DrivelineModel, values: dict[str, float], raw: RawSamples,
                x0: np.ndarray, t0: float, t1: float, data_cogs: dict[str, float] | None,
                measurement_var: np.ndarray | None, calls: int = 1
                ) -> tuple[Readings, _Predictor]:
    """:func:`simulate_readings`, and the predictor that simulated it (the Kalman
    predictor with zero initial covariance and no disturbance), to be evaluated
    ``calls`` times in all."""
    p = model.parameter_vector(values)
    cogs = reading_cogs(model, values, data_cogs)
    ev = measurement_events(raw, cogs, t0, t1)
    if len(ev) < 3:
        raise SolverError(f"fewer than 3 logged readings between {t0:.2f} and {t1:.2f} s")
    used = ev.logged >= t0 + BURN_IN_S
    pr = _Predictor(model, p, x0, ev, t0, used, raw.t, raw.u, calls)
    var = np.ones(3) if measurement_var is None else np.asarray(measurement_var, float)
    lq = np.log(np.concatenate([[1e-30, 1e-30], var]))
    pred, _ = pr.run(lq, np.zeros((model.n_states,) * 2))
    pred = np.asarray(pred).ravel()
    if not np.all(np.isfinite(pred)):
        raise SolverError(f"simulation of {model.name} at the logging instants diverged")
    out = Readings(ev, pred, var[ev.channel], "simulation", None, t0)
    if measurement_var is None:
        # the residual's own variance per channel
        r = out.residual
        for c in range(3):
            m = out.used & (ev.channel == c)
            if m.any():
                out.variance[ev.channel == c] = max(float(np.mean(r[m] ** 2)), 1e-12)
    return out, pr


def predict_readings(model: DrivelineModel, values: dict[str, float], raw: RawSamples,
                     x0: np.ndarray, t0: float, t1: float,
                     data_cogs: dict[str, float] | None = None,
                     noise: NoiseModel | None = None,
                     noise_start: NoiseModel | None = None) -> Readings:
    """One-step predictions of the readings in ``[t0, t1]`` by the model's Kalman
    predictor, started at ``x0`` at ``t0`` (module docstring); the noise model is
    estimated by maximum likelihood (from ``noise_start``, e.g. a similar model's)
    unless given.

    Raises
    ------
    SolverError
        Too few readings, or the predictor diverged.
    """
    # the simulation's predictor is the Kalman predictor's, another initial covariance
    sim, pr = _simulation(model, values, raw, x0, t0, t1, data_cogs, None,
                          calls=2 if noise is not None else 1 + KF_EXPECTED_CALLS)
    ev = sim.events
    P0 = _initial_covariance(model, x0)
    if noise is None:
        noise = _fit_noise(pr, noise_start or _noise_start(sim, model), P0)
    lq = np.log(np.maximum(noise.vector(), 1e-30))
    pred, S = pr.run(lq, P0)
    pred, S = np.asarray(pred).ravel(), np.asarray(S).ravel()
    if not (np.all(np.isfinite(pred)) and np.all(S > 0)):
        raise SolverError(f"the Kalman predictor of {model.name} diverged")
    return Readings(ev, pred, S, "one_step_prediction", noise, t0,
                    extra={"simulation": sim})


def _noise_start(sim: Readings, model: DrivelineModel) -> NoiseModel:
    """Starting intensities: each channel's measurement variance from the differences of
    consecutive simulation residuals (a slow misfit cancels in them, white noise doubles),
    and small disturbances whose size the optimiser finds within its range."""
    r = np.ones(3)
    for c in range(3):
        e = sim.residual[sim.used & (sim.events.channel == c)]
        if e.size > 3:
            r[c] = max(0.5 * float(np.mean(np.diff(e) ** 2)), 1e-12)
    return NoiseModel(0.1, 0.1 * model.i_t * model.i_f, r)


def _fit_noise(pr: _Predictor, start: NoiseModel, P0: np.ndarray) -> NoiseModel:
    """Maximum likelihood of the noise intensities (L-BFGS-B in their logarithms), the
    predictor started with covariance ``P0``."""
    from scipy.optimize import minimize

    z0 = np.log(np.maximum(start.vector(), 1e-30))
    span = math.log(NOISE_RANGE)
    bounds = [(z - span, z + span) for z in z0]

    def fun(z):
        f, g = pr.nll(z, P0)
        f = float(f)
        if not np.isfinite(f):
            return 1e300, np.zeros_like(z)
        return f, np.asarray(g).ravel()

    # the log-likelihood is a sum over a thousand readings or more: a relative change of
    # 1e-7 is a hundredth of a unit, far inside its sampling spread
    sol = minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 200, "ftol": 1e-7, "gtol": 1e-3})
    return NoiseModel.from_vector(np.exp(sol.x))
