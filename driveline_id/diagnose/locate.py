"""Locating the disagreement: per channel, per window, per operating condition."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from ..errors import DrvidError
from ..estimate import cost_weights
from ..filters import first_order_lowpass, welch_density
from ..models import OUTPUT_NAMES, DrivelineModel
from ..pipeline import Evaluation
from ..vehicle import Vehicle
from .options import PEAK_PROMINENCE


@dataclass
class ChannelWindows:
    """Residual energy per window of one channel of one log."""

    channel: str
    edges: np.ndarray                # (W, 2) window start/end [s]
    energy: np.ndarray               # (W,) sum of squared residuals [rad^2/s^2 s]
    flagged: np.ndarray              # (W,) bool

    @property
    def flagged_windows(self) -> list[list[float]]:
        return [[round(float(a), 2), round(float(b), 2)]
                for (a, b), f in zip(self.edges, self.flagged, strict=True) if f]


@dataclass
class Location:
    """Where a model disagrees with one log's validation part."""

    log: str
    t: np.ndarray
    residual: np.ndarray                          # (N, 3) y - y_hat
    channel_share: dict[str, float]               # share of the cost (3.2) per channel
    channels: dict[str, ChannelWindows]
    conditions: dict[str, dict]                   # name -> {window: (W,) bool, text, score}

    def main_channel(self) -> str:
        return max(self.channel_share, key=self.channel_share.get)


def _windows(t: np.ndarray, window_s: float) -> np.ndarray:
    """Windows of ``window_s`` from the first sample on; a remainder shorter than half
    a window joins the last one."""
    t0, t1 = float(t[0]), float(t[-1])
    n = max(1, int(math.floor((t1 - t0) / window_s + 1e-9)))
    edges = [[t0 + k * window_s, t0 + (k + 1) * window_s] for k in range(n)]
    rest = t1 - edges[-1][1]
    if rest >= 0.5 * window_s:
        edges.append([edges[-1][1], t1])
    else:
        edges[-1][1] = t1
    return np.array(edges)


def _window_index(t: np.ndarray, edges: np.ndarray) -> list[np.ndarray]:
    out = []
    for k, (a, b) in enumerate(edges):
        last = k == len(edges) - 1
        out.append(np.nonzero((t >= a) & ((t <= b) if last else (t < b)))[0])
    return out


def _drive_shaft_torque(ev: Evaluation, model: DrivelineModel, values: dict) -> np.ndarray:
    names = ev.state_names
    phi = ev.states[:, names.index("drive_shaft_torsion")]
    dt = float(ev.t[1] - ev.t[0])
    dphi = np.gradient(phi, dt)
    k = values.get("k_d", values.get("k"))
    c = values.get("c_d", values.get("c"))
    return k * phi + c * dphi


def _clutch_torque(ev: Evaluation, vehicle: Vehicle) -> np.ndarray:
    """Torque through the clutch, u - J_m d(omega_m)/dt from the measured engine speed."""
    dt = float(ev.t[1] - ev.t[0])
    return ev.u - float(vehicle.physical["J_m"]) * np.gradient(ev.y[:, 0], dt)


def _sensor_lag(y: np.ndarray, y_hat: np.ndarray, dt: float, max_s: float = 0.5) -> float:
    """Time constant [s] of the first-order filter 1/(1 + alpha s) that, applied to
    the model output ``y_hat``, best matches the measurement ``y`` (least squares,
    bounded scalar search); 0 when the measurement does not lag."""
    y0 = float(y_hat[0])

    def sse(alpha: float) -> float:
        if alpha <= 1e-6:
            f = y_hat
        else:
            a = math.exp(-dt / alpha)
            f = first_order_lowpass(y_hat - y0, a) + y0
        e = y - f
        e = e - e.mean()
        return float(np.dot(e, e))

    res = optimize.minimize_scalar(sse, bounds=(0.0, max_s), method="bounded",
                                   options={"xatol": 1e-4})
    a = float(res.x)
    return a if sse(a) < sse(0.0) else 0.0


def _model_resonances(model: DrivelineModel, values: dict) -> list[float]:
    """Frequencies [Hz] of the model's oscillatory modes (linearised)."""
    try:
        A = model.linearise(values)[0]
        lam = np.linalg.eigvals(A)
    except (DrvidError, np.linalg.LinAlgError, RuntimeError):
        return []
    f = sorted({round(abs(x.imag) / (2 * math.pi), 3) for x in lam if x.imag > 1e-6})
    return f


def _dilate(mask: np.ndarray, n: int) -> np.ndarray:
    """``mask`` widened by ``n`` samples on either side."""
    if n <= 0 or not np.any(mask):
        return mask
    k = np.ones(2 * n + 1)
    return np.convolve(mask.astype(float), k, mode="same") > 0


def _condition(name: str, mask: np.ndarray, channel: str, what: str, r: np.ndarray,
               idx: list[np.ndarray], channels: dict, **extra) -> dict:
    """Summary of an operating condition: how much of the time it holds, how much
    larger the channel's residual energy is while it holds, and in how many of
    the flagged windows it holds."""
    out = {"name": name, "channel": channel, "what": what, "mask": mask,
           "window": np.array([bool(np.any(mask[i])) for i in idx])}
    out.update(extra)
    out.update(_condition_on(out, channel, r, channels))
    return out


def _condition_on(cond: dict, channel: str, r: np.ndarray, channels: dict) -> dict:
    """Figures and text of a condition measured on ``channel``'s residual."""
    mask = cond["mask"]
    c = OUTPUT_NAMES.index(channel)
    e2 = r[:, c] ** 2
    share = float(np.mean(mask)) if mask.size else 0.0
    if 0 < share < 1:
        ratio = float(np.mean(e2[mask]) / max(np.mean(e2[~mask]), 1e-300))
    else:
        ratio = float("nan")
    flags = channels[channel].flagged
    k, nf = int(np.sum(flags & cond["window"])), int(np.sum(flags))
    text = cond["what"]
    if np.isfinite(ratio):
        text += (f" ({100 * share:.0f} % of the time): {channel} residual energy there "
                 f"{ratio:.1f}x the rest")
    if nf:
        text += f"; in {k} of {nf} flagged {channel} windows"
    return {"time_share": share, "energy_ratio": ratio, "flagged_with": k, "flagged": nf,
            "text": text}


def _channel_windows(r: np.ndarray, idx: list[np.ndarray], edges: np.ndarray, dt: float,
                     flag_factor: float) -> dict[str, ChannelWindows]:
    """Residual energy per window of each channel, windows above ``flag_factor`` times
    the channel's median energy flagged."""
    channels = {}
    for c, ch in enumerate(OUTPUT_NAMES):
        en = np.array([float(np.sum(r[i, c] ** 2)) * dt for i in idx])
        med = float(np.median(en)) if en.size else 0.0
        channels[ch] = ChannelWindows(ch, edges, en, en > flag_factor * med)
    return channels


def _backlash_condition(ev: Evaluation, model: DrivelineModel, values: dict, widen: int,
                        r: np.ndarray, idx: list[np.ndarray], channels: dict) -> dict:
    """Drive-shaft torque k phi + c dphi/dt near zero or changing sign (backlash, (2.53))."""
    Md = _drive_shaft_torque(ev, model, values)
    scale = max(float(np.percentile(np.abs(Md), 95)), 1e-9)
    near = np.abs(Md) < 0.1 * scale
    cross = np.zeros_like(near)
    cross[1:] = np.sign(Md[1:]) != np.sign(Md[:-1])
    mask = _dilate(near | cross, widen)
    return _condition(
        "drive_shaft_torque_zero", mask, "wheel_speed",
        f"drive-shaft torque near zero (< {0.1 * scale:.0f} Nm) or changing sign", r, idx,
        channels)


def _soft_clutch_condition(ev: Evaluation, vehicle: Vehicle, widen: int, r: np.ndarray,
                           idx: list[np.ndarray], channels: dict) -> dict:
    """Clutch torque in the soft stage k_c1 theta_c1 of the clutch spring (fig. 3.15)."""
    Mc = _clutch_torque(ev, vehicle)
    ph = vehicle.physical
    m_soft = float(ph.get("k_c1", 1500.0) * ph.get("theta_c1", 0.04))
    mask = _dilate(np.abs(Mc) < m_soft, widen)
    return _condition(
        "clutch_torque_low", mask, "engine_speed",
        f"clutch torque below {m_soft:.0f} Nm, the soft stage k_c1 theta_c1 of the clutch "
        f"spring", r, idx, channels)


def _phase_lag_condition(y: np.ndarray, yh: np.ndarray, dt: float, r: np.ndarray,
                         idx: list[np.ndarray], channels: dict) -> dict:
    """Transmission residual following -d/dt of the transmission speed: a sensor lag
    alpha gives e_t ~ -alpha dy_t/dt (fig. 3.12)."""
    dyt = np.gradient(yh[:, 1], dt)
    lag = _sensor_lag(y[:, 1], yh[:, 1], dt)
    ok = np.std(r[:, 1]) > 0 and np.std(dyt) > 0
    rr = float(np.corrcoef(r[:, 1], -dyt)[0, 1]) if ok else 0.0
    level = float(np.mean(r[:, 1]) / max(np.std(r[:, 1]), 1e-12))
    mask = np.abs(dyt) > float(np.percentile(np.abs(dyt), 67))
    return _condition(
        "phase_lag", mask, "transmission_speed",
        f"transmission residual against -d/dt of the transmission speed: r = {rr:+.2f}, "
        f"i.e. the measurement lags the model by {lag:.3f} s with levels matched (mean "
        f"residual {level:+.2f} std); fast changes", r, idx, channels,
        lag_s=lag, correlation=rr, level_offset=level)


def _air_drag_condition(y: np.ndarray, r: np.ndarray, idx: list[np.ndarray],
                        channels: dict) -> dict:
    """Wheel residual correlated with the part of w^2 that a linear drag and the load
    cannot take (quadratic air drag, (2.52))."""
    ws = y[:, 2]
    X = np.column_stack([np.ones_like(ws), ws])
    q2 = ws**2 - X @ np.linalg.lstsq(X, ws**2, rcond=None)[0]
    rw = r[:, 2]
    rq = float(np.corrcoef(rw, q2)[0, 1]) if np.std(q2) > 0 and np.std(rw) > 0 else 0.0
    hi = float(np.percentile(ws, 67))
    return _condition(
        "high_speed", ws > hi, "wheel_speed",
        f"wheel residual against wheel speed squared beyond a linear drag: r = {rq:+.2f}; "
        f"wheel speed above {hi:.1f} rad/s", r, idx, channels, correlation=rq)


def _residual_peaks(r: np.ndarray, dt: float,
                    top: float) -> tuple[dict[str, float], dict[str, float]]:
    """Per channel the frequency [Hz] of the highest peak of the residual's Welch
    spectrum between 0.3 Hz and ``top``, and its height over the band's median."""
    peaks: dict[str, float] = {}
    prominence: dict[str, float] = {}
    fs = 1.0 / dt
    for c, ch in enumerate(OUTPUT_NAMES):
        nper = min(len(r), int(round(8.0 * fs)))
        if nper < 16:
            continue
        f, P = welch_density(r[:, c] - r[:, c].mean(), fs, nper)
        band = (f > 0.3) & (f < top)
        if np.any(band):
            k = int(np.argmax(np.where(band, P, -1)))
            peaks[ch] = float(f[k])
            prominence[ch] = float(P[k] / max(np.median(P[band]), 1e-300))
    return peaks, prominence


def _resonance_condition(model: DrivelineModel, values: dict, r: np.ndarray, dt: float,
                         filter_hz: float | None, n_windows: int) -> dict:
    """A second resonance in the residual spectrum, away from the model's own
    (another flexibility: propeller shaft or clutch)."""
    res_hz = _model_resonances(model, values)
    peaks, prominence = _residual_peaks(r, dt, filter_hz or 6.0)
    peak = peaks.get("engine_speed", float("nan"))
    # a peak stands out of the residual spectrum (not the top of a noise floor) and lies
    # away from the model's own resonances
    far = bool(res_hz) and bool(np.isfinite(peak)) and \
        prominence.get("engine_speed", 0.0) > PEAK_PROMINENCE and \
        min(abs(peak - f0) for f0 in res_hz) > 0.5
    text = ("residual spectrum peaks at "
            + ", ".join(f"{n.split('_')[0]} {v:.2f} Hz" for n, v in peaks.items())
            + " (model resonance " + ", ".join(f"{v:.2f}" for v in res_hz) + " Hz)"
            + ("; a second resonance in the engine residual" if far else ""))
    return {"name": "second_resonance", "channel": "engine_speed",
            "window": np.zeros(n_windows, dtype=bool), "peaks_hz": peaks,
            "prominence": prominence,
            "model_resonances_hz": res_hz, "separate": far,
            "text": text}


def locate(ev: Evaluation, model: DrivelineModel, values: dict, vehicle: Vehicle,
           window_s: float = 2.0, flag_factor: float = 2.0, name: str = "log",
           filter_hz: float | None = 6.0) -> Location:
    """Locate the disagreement of a simulated model with one log's validation part.

    Residuals per channel and per window (``window_s``); windows above
    ``flag_factor`` times the channel's median energy are flagged. The operating
    conditions that tell effects apart (:mod:`driveline_id.diagnose`) are evaluated
    per sample (widened by 0.25 s, since a misfit follows its cause) and described by
    the share of the time they hold, the ratio of the residual energy while they hold to the rest,
    and the flagged windows they hold in (see the module docstring).
    """
    t, y, yh = ev.t, ev.y, ev.y_hat
    r = np.nan_to_num(y - yh)              # a speed the log lacks: no share
    dt = ev_dt(ev)
    # each channel's share of the cost (3.2), with its weights
    w = cost_weights(ev.i_t, ev.i_f)
    share_raw = np.sum(r * r, axis=0) * w
    share = dict(zip(OUTPUT_NAMES, (share_raw / max(share_raw.sum(), 1e-300)).tolist(),
                     strict=True))
    edges = _windows(t, window_s)
    idx = _window_index(t, edges)
    channels = _channel_windows(r, idx, edges, dt, flag_factor)
    widen = int(round(0.25 / dt))
    conds: dict[str, dict] = {}
    if "drive_shaft_torsion" in ev.state_names:
        conds["drive_shaft_torque_zero"] = _backlash_condition(ev, model, values, widen, r,
                                                               idx, channels)
    conds["clutch_torque_low"] = _soft_clutch_condition(ev, vehicle, widen, r, idx, channels)
    conds["phase_lag"] = _phase_lag_condition(y, yh, dt, r, idx, channels)
    conds["high_speed"] = _air_drag_condition(y, r, idx, channels)
    conds["second_resonance"] = _resonance_condition(model, values, r, dt, filter_hz,
                                                     len(edges))
    return Location(name, t, r, share, channels, conds)


def ev_dt(ev: Evaluation) -> float:
    return float(ev.t[1] - ev.t[0])
