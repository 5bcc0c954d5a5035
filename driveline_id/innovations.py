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
from .models import OUTPUT_NAMES, DrivelineModel
from .preprocess import RawSamples, cog_shifted_times
from .simulate import stable_substeps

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
    """

    time: np.ndarray
    logged: np.ndarray
    channel: np.ndarray
    value: np.ndarray
    u: np.ndarray
    index: np.ndarray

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
    times, logged, chans, vals, idx = [], [], [], [], []
    rows = np.arange(len(raw.t))
    for c, name in enumerate(OUTPUT_NAMES):
        y = raw.y[:, c]
        tc = cog_shifted_times(raw.t, y, cogs[name]) if cogs.get(name) else raw.t.copy()
        keep = (raw.t >= t0) & (raw.t <= t1) & (tc >= t0) & np.isfinite(y)
        times.append(tc[keep])
        logged.append(raw.t[keep])
        chans.append(np.full(int(keep.sum()), c))
        vals.append(y[keep])
        idx.append(rows[keep])
    time = np.concatenate(times)
    order = np.lexsort((np.concatenate(chans), time))
    time = time[order]
    u = np.interp(time, raw.t, unsmoothed_input(raw.t, raw.u))
    return Events(time, np.concatenate(logged)[order], np.concatenate(chans)[order],
                  np.concatenate(vals)[order], u, np.concatenate(idx)[order])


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


def _rk4(model: DrivelineModel, x, u0, u1, p, dt, n_sub: int):
    """``n_sub`` RK4 steps over ``dt`` with u linear from u0 to u1 (symbolic dt)."""
    f = model.f
    h = dt / n_sub
    for s in range(n_sub):
        ua = u0 + (u1 - u0) * (s / n_sub)
        ub = u0 + (u1 - u0) * ((s + 1) / n_sub)
        um = 0.5 * (ua + ub)
        k1 = f(x, ua, p)
        k2 = f(x + 0.5 * h * k1, um, p)
        k3 = f(x + 0.5 * h * k2, um, p)
        k4 = f(x + h * k3, ub, p)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def kalman_step(model: DrivelineModel, n_sub: int) -> ca.Function:
    """One predict/update of the Kalman predictor for one scalar reading.

    ``(x, P, dt, u0, u1, y, channel one-hot, log noise, p) -> (x+, P+, prediction,
    innovation variance)``. The state moves over ``dt`` by RK4 (the model's right-hand
    side, u linear), the covariance by the step's Jacobian; a disturbance torque of
    intensity q held over the step adds ``q G G^T / dt`` with G the response to a unit
    torque (the same for the load). The reading is the model's output ``g`` at the
    event's instant.
    """
    n = model.n_states
    npar = len(model.param_names)
    x = ca.SX.sym("x", n)
    P = ca.SX.sym("P", n, n)
    dt = ca.SX.sym("dt")
    u0 = ca.SX.sym("u0")
    u1 = ca.SX.sym("u1")
    y = ca.SX.sym("y")
    c = ca.SX.sym("c", 3)
    lq = ca.SX.sym("log_noise", 5)
    p = ca.SX.sym("p", npar)
    q = ca.exp(lq)
    xn = _rk4(model, x, u0, u1, p, dt, n_sub)
    Phi = ca.jacobian(xn, x)
    Gu = ca.jacobian(xn, u0) + ca.jacobian(xn, u1)
    Gl = ca.jacobian(xn, p)[:, npar - 1]       # the load l is the last parameter
    inv_dt = 1.0 / ca.fmax(dt, 1e-9)
    Q = (q[0] * ca.mtimes(Gu, Gu.T) + q[1] * ca.mtimes(Gl, Gl.T)) * inv_dt
    Pm = ca.mtimes([Phi, P, Phi.T]) + Q
    g = model.g(xn, p)
    xg = ca.SX.sym("xg", n)
    Hg = ca.substitute(ca.jacobian(model.g(xg, p), xg), xg, xn)
    Hx = ca.mtimes(c.T, Hg)
    pred = ca.dot(c, g)
    r = ca.dot(c, q[2:5])
    S = ca.mtimes([Hx, Pm, Hx.T]) + r
    K = ca.mtimes(Pm, Hx.T) / S
    nu = y - pred
    xp = xn + K * nu
    IKH = ca.DM.eye(n) - ca.mtimes(K, Hx)
    Pp = ca.mtimes([IKH, Pm, IKH.T]) + r * ca.mtimes(K, K.T)
    Pp = 0.5 * (Pp + Pp.T)
    fun = ca.Function("kalman_step", [x, P, dt, u0, u1, y, c, lq, p], [xp, Pp, pred, S])
    return fun.expand()


def _substeps(model: DrivelineModel, p: np.ndarray, x0: np.ndarray, events: Events,
              t0: float) -> int:
    gaps = np.diff(np.concatenate([[t0], events.time]))
    longest = float(np.max(gaps)) if gaps.size else 0.1
    return max(MIN_SUBSTEPS, stable_substeps(model, p, max(longest, 1e-3), "rk4", x0))


class _Predictor:
    """The Kalman predictor of one model on one set of events, as CasADi functions of
    the log-noise vector (so that its likelihood has an exact gradient)."""

    def __init__(self, model: DrivelineModel, p: np.ndarray, x0: np.ndarray, P0: np.ndarray,
                 events: Events, t0: float, used: np.ndarray):
        self.events = events
        n = model.n_states
        m = len(events)
        step = kalman_step(model, _substeps(model, p, x0, events, t0))
        dts = np.diff(np.concatenate([[t0], events.time]))
        u_prev = np.concatenate([[np.interp(t0, events.time, events.u)], events.u[:-1]])
        onehot = np.zeros((3, m))
        onehot[events.channel, np.arange(m)] = 1.0

        xs = ca.MX.sym("x", n)
        Ps = ca.MX.sym("P", n, n)
        lq = ca.MX.sym("lq", 5)
        dti, u0i, u1i, yi = (ca.MX.sym(s) for s in ("dt", "u0", "u1", "y"))
        ci = ca.MX.sym("c", 3)
        xp, Pp, pred, S = step(xs, Ps, dti, u0i, u1i, yi, ci, lq, ca.DM(p))
        body = ca.Function("body", [ca.vertcat(xs, ca.vec(Ps)), dti, u0i, u1i, yi, ci, lq],
                           [ca.vertcat(xp, ca.vec(Pp)), ca.vertcat(pred, S)])
        acc = body.mapaccum("kalman", m)
        z0 = np.concatenate([x0, P0.ravel(order="F")])
        lq_sym = ca.MX.sym("log_noise", 5)
        _, out = acc(ca.DM(z0), ca.DM(dts).T, ca.DM(u_prev).T, ca.DM(events.u).T,
                     ca.DM(events.value).T, ca.DM(onehot), ca.repmat(lq_sym, 1, m))
        pred_all, S_all = out[0, :], out[1, :]
        e = ca.DM(events.value).T - pred_all
        w = ca.DM(used.astype(float)).T
        nll = 0.5 * ca.sum2(w * (ca.log(2 * math.pi * S_all) + e * e / S_all))
        self.run = ca.Function("predict", [lq_sym], [pred_all, S_all])
        self.nll = ca.Function("nll", [lq_sym], [nll, ca.gradient(nll, lq_sym)])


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
    p = model.parameter_vector(values)
    cogs = reading_cogs(model, values, data_cogs)
    ev = measurement_events(raw, cogs, t0, t1)
    if len(ev) < 3:
        raise SolverError(f"fewer than 3 logged readings between {t0:.2f} and {t1:.2f} s")
    used = ev.logged >= t0 + BURN_IN_S
    pr = _Predictor(model, p, np.asarray(x0, float), np.zeros((model.n_states,) * 2), ev,
                    t0, used)
    var = np.ones(3) if measurement_var is None else np.asarray(measurement_var, float)
    lq = np.log(np.concatenate([[1e-30, 1e-30], var]))
    pred, _ = pr.run(lq)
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
    return out


def predict_readings(model: DrivelineModel, values: dict[str, float], raw: RawSamples,
                     x0: np.ndarray, t0: float, t1: float,
                     data_cogs: dict[str, float] | None = None,
                     noise: NoiseModel | None = None) -> Readings:
    """One-step predictions of the readings in ``[t0, t1]`` by the model's Kalman
    predictor, started at ``x0`` at ``t0`` (module docstring); the noise model is
    estimated by maximum likelihood unless given.

    Raises
    ------
    SolverError
        Too few readings, or the predictor diverged.
    """
    sim = simulate_readings(model, values, raw, x0, t0, t1, data_cogs)
    ev = sim.events
    p = model.parameter_vector(values)
    used = sim.used
    pr = _Predictor(model, p, np.asarray(x0, float), _initial_covariance(model, x0), ev, t0,
                    used)
    if noise is None:
        start = _noise_start(sim, model)
        noise = _fit_noise(pr, start)
    lq = np.log(np.maximum(noise.vector(), 1e-30))
    pred, S = pr.run(lq)
    pred, S = np.asarray(pred).ravel(), np.asarray(S).ravel()
    if not (np.all(np.isfinite(pred)) and np.all(S > 0)):
        raise SolverError(f"the Kalman predictor of {model.name} diverged")
    return Readings(ev, pred, S, "one_step_prediction", noise, t0,
                    extra={"simulation": sim})


def _noise_start(sim: Readings, model: DrivelineModel) -> NoiseModel:
    """Starting intensities: a third of each channel's simulation residual variance as
    measurement noise, and disturbances that would explain the rest over a second."""
    r = np.array([max(float(np.mean(sim.residual[sim.used & (sim.events.channel == c)] ** 2)),
                      1e-12) if np.any(sim.used & (sim.events.channel == c)) else 1.0
                  for c in range(3)])
    # torque disturbance: 1 Nm^2 s moves the engine speed by ~1/J rad/s per sqrt(s); a
    # neutral start whose scale the optimiser corrects within its range
    return NoiseModel(1.0, 1.0 * model.i_t * model.i_f, r / 3.0)


def _fit_noise(pr: _Predictor, start: NoiseModel) -> NoiseModel:
    """Maximum likelihood of the noise intensities (L-BFGS-B in their logarithms)."""
    from scipy.optimize import minimize

    z0 = np.log(np.maximum(start.vector(), 1e-30))
    span = math.log(NOISE_RANGE)
    bounds = [(z - span, z + span) for z in z0]

    def fun(z):
        f, g = pr.nll(z)
        f = float(f)
        if not np.isfinite(f):
            return 1e300, np.zeros_like(z)
        return f, np.asarray(g).ravel()

    sol = minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 200})
    return NoiseModel.from_vector(np.exp(sol.x))
