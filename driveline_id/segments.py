"""Whole drives: the stretches of a recording that a driveline fit can use.

A test drive idles, launches with the clutch slipping, shifts with the clutch
open, and drives in one gear in between. A stretch is *usable* when, at every
instant of a 10 Hz scan of the recording,

* the gear is constant and known: from the gear signal (0 or a gear the vehicle
  lacks is neutral), or, without one, the gear whose lumped ratio i_t i_f is
  nearest engine over wheel speed;
* the clutch is closed: engine over transmission speed, both averaged over
  :data:`RATIO_SECONDS`, is the gear's i_t within :data:`CLUTCH_SLIP` (clutch and
  gearbox are stiff: their twist moves the ratio far less than a slipping
  clutch), or, without a transmission speed, engine over wheel speed over i_f
  within :func:`~driveline_id.plausibility.gear_tolerance` (the drive shafts'
  twist swings that ratio; half the distance to the neighbouring gears, 3-25 %);
* the vehicle moves: the wheel turns faster than :data:`MOVING_WHEEL_SPEED`;
* no brake is applied, where the recording has a brake signal (J1939 CCVS1 SPN
  597, or a ``brake`` column or signal: above 0.5 is braking): the brakes' torque
  is an input the model does not have.

A run of usable instants loses :data:`EDGE_SECONDS` at each end (the shift's
transient) and is kept when it lasts at least ``min_duration`` seconds and its
torque excites the driveline: the **score** is the RMS of u = M_m - M_fr:m in
the 0.1-6 Hz band (:func:`~driveline_id.plausibility.excitation`), and at least
1 % of the vehicle's u_max (23 Nm for the default truck) is needed, the gate a
single log passes before a fit. Each dropped stretch says why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .drive import Drive
from .plausibility import MIN_EXCITATION_FRACTION, excitation, gear_tolerance
from .vehicle import Vehicle

#: rate of the scan [Hz]
SCAN_RATE = 10.0
#: wheel speed above which the vehicle moves [rad/s] (1 km/h at r_w = 0.52 m)
MOVING_WHEEL_SPEED = 0.5
#: time cut from each end of a usable run [s]
EDGE_SECONDS = 0.5
#: largest relative slip of engine over transmission speed with the clutch closed, on
#: speeds averaged over RATIO_SECONDS (a lagging transmission sensor, 0.1 s, moves the
#: instantaneous ratio by 2-3 % in the top gears' oscillations; a slipping clutch by tens)
CLUTCH_SLIP = 0.05
RATIO_SECONDS = 1.0
#: shortest stretch kept [s]
MIN_SEGMENT_SECONDS = 10.0


@dataclass
class Segment:
    """A stretch of a recording: usable for a fit, or dropped with the reason."""

    start: float              # s, the stretch as detected (gear, clutch, moving)
    end: float
    gear: int | None
    score: float              # Nm, RMS of u in the excitation band
    usable: bool
    reason: str
    fit_start: float = 0.0    # s, the part fitted: EDGE_SECONDS in from each end
    fit_end: float = 0.0

    @property
    def duration(self) -> float:
        return self.end - self.start


def _scan(drive: Drive) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    a, b = drive.span
    t = np.arange(a, b, 1.0 / SCAN_RATE)
    out = {}
    for name, c in drive.channels.items():
        if name == "gear" or not len(c):
            continue
        out[name] = np.interp(t, c.time, c.value, left=np.nan, right=np.nan)
    out["gear"] = drive.gear_at(t)
    return t, out


def _states(t: np.ndarray, x: dict[str, np.ndarray], vehicle: Vehicle
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per scan instant: the gear (0: none), whether the clutch is closed, whether moving."""
    n = int(round(RATIO_SECONDS * SCAN_RATE))
    w_e, w_w = _mean(x["engine_speed"], n), _mean(x["wheel_speed"], n)
    w_t = _mean(x["transmission_speed"], n) if "transmission_speed" in x else None
    i_t = np.asarray(vehicle.i_t)
    g = x["gear"]
    if np.isfinite(g).any():
        g = np.where(np.isfinite(g) & np.isin(g, np.arange(1, len(i_t) + 1)), g, 0).astype(int)
    else:
        # no gear signal: the nearest lumped ratio
        with np.errstate(divide="ignore", invalid="ignore"):
            r = w_e / (w_w * vehicle.i_f)
        g = np.where(np.isfinite(r) & (r > 0),
                     np.argmin(np.abs(np.log(np.maximum(r, 1e-9))[:, None] - np.log(i_t)),
                               axis=1) + 1, 0)
    closed = np.zeros(t.size, bool)
    for gear in np.unique(g[g > 0]):
        sel = g == gear
        with np.errstate(divide="ignore", invalid="ignore"):
            if w_t is not None and np.isfinite(w_t[sel]).any():
                r, tol = w_e[sel] / w_t[sel], CLUTCH_SLIP
            else:
                r = w_e[sel] / (w_w[sel] * vehicle.i_f)
                tol = gear_tolerance(list(i_t), int(gear))
        closed[sel] = np.isfinite(r) & (np.abs(r / i_t[gear - 1] - 1.0) <= tol)
    moving = np.isfinite(w_w) & (w_w > MOVING_WHEEL_SPEED)
    return g, closed, moving


def _braking(t: np.ndarray, drive: Drive) -> np.ndarray:
    """Where a brake signal says the brakes are applied (False without one)."""
    b = drive.channels.get("brake")
    if b is None or not len(b):
        return np.zeros(t.size, bool)
    k = np.searchsorted(b.time, t, side="right") - 1
    return (k >= 0) & (b.value[np.clip(k, 0, None)] > 0.5)


def _mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over ``n`` samples (NaN where the window has none)."""
    ok = np.isfinite(x)
    k = np.ones(n)
    num = np.convolve(np.where(ok, x, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def find_segments(drive: Drive, vehicle: Vehicle,
                  min_duration: float = MIN_SEGMENT_SECONDS) -> list[Segment]:
    """The stretches of ``drive``, usable or not, in time order."""
    t, x = _scan(drive)
    if t.size < 2 or "engine_speed" not in x or "wheel_speed" not in x:
        return []
    g, closed, moving = _states(t, x, vehicle)
    braking = _braking(t, drive)
    ok = (g > 0) & closed & moving & ~braking
    u = x.get("engine_torque", np.zeros(t.size)) - x.get("friction_torque", np.zeros(t.size))
    need = MIN_EXCITATION_FRACTION * vehicle.limits["u_max"]
    out: list[Segment] = []
    # runs of constant (gear, usable)
    key = np.where(ok, g, -1 - (~moving) * 1 - (g == 0) * 2 - braking * 4)
    edges = np.flatnonzero(np.diff(key)) + 1
    for a, b in zip(np.r_[0, edges], np.r_[edges, t.size], strict=True):
        t0, t1 = float(t[a]), float(t[b - 1])
        if not ok[a]:
            why = ("braking" if braking[a:b].all() else
                   "not moving" if not moving[a:b].any() else
                   "no gear engaged (neutral or shifting)" if (g[a:b] == 0).all() else
                   "clutch open or slipping (engine speed not in the gear's ratio)")
            out.append(Segment(t0, t1, int(g[a]) or None, 0.0, False, why))
            continue
        f0, f1 = t0 + EDGE_SECONDS, t1 - EDGE_SECONDS
        sel = (t >= f0) & (t <= f1)
        score = excitation(u[sel], SCAN_RATE) if sel.sum() > 2 else 0.0
        if f1 - f0 < min_duration:
            seg = Segment(t0, t1, int(g[a]), score, False, f"shorter than {min_duration:g} s")
        elif not score >= need:
            seg = Segment(t0, t1, int(g[a]), score, False,
                          f"too little excitation (score {score:.0f} Nm < {need:.0f} Nm)")
        else:
            seg = Segment(t0, t1, int(g[a]), score, True, "usable")
        seg.fit_start, seg.fit_end = f0, f1
        out.append(seg)
    return out


def segment_table(segs: list[Segment]) -> list[str]:
    """The segments as text lines."""
    lines = [f"{'#':>3} {'start':>9} {'end':>9} {'gear':>4} {'duration':>9} {'score':>7}  "
             f"status"]
    k = 0
    for s in segs:
        gear = str(s.gear) if s.gear else "-"
        k += s.usable
        num = str(k) if s.usable else ""
        lines.append(f"{num:>3} {s.start:9.2f} {s.end:9.2f} {gear:>4} {s.duration:8.1f}s "
                     f"{s.score:6.0f}   {'usable' if s.usable else 'dropped: ' + s.reason}")
    n = sum(s.usable for s in segs)
    lines.append(f"{n} usable segment(s), {sum(s.duration for s in segs if s.usable):.1f} s "
                 f"(score: RMS of u = M_m - M_fr:m in 0.1-6 Hz [Nm]; # is what "
                 f"`drvid fit --segments` selects)")
    return lines


def parse_selection(text: str) -> tuple[int, ...]:
    """``"1,3-4"`` -> ``(1, 3, 4)``: usable segments by their number (1-based).

    Raises
    ------
    ValueError
        For anything else.
    """
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.strip().partition("-")
        lo, hi = int(a), int(b) if b else int(a)
        if lo < 1 or hi < lo:
            raise ValueError(part)
        out.extend(range(lo, hi + 1))
    return tuple(dict.fromkeys(out))
