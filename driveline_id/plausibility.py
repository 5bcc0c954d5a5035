"""The pre-fit gate: is a log a driving truck in the stated gear, excited enough to fit?

A fit of nonsense does not fail quickly: IPOPT wanders for minutes on a log with a
constant torque, a standing vehicle or a wrong gear before it gives up. The
checks here take a few milliseconds per log on the prepared data (the 100 Hz,
6 Hz low-passed grid of :mod:`driveline_id.preprocess`) and run before any NLP
is built; each failure is one :class:`~driveline_id.errors.InputError` that
names the file, the signal, the measure and its threshold. The thresholds are
physical, not tuned to the sample logs:

Size (:func:`check_size`)
    The multiple-shooting NLP holds every grid sample's states and their
    derivative blocks: measured 6-14 KB per 100 Hz sample (:data:`FIT_BYTES_PER_SAMPLE_STATE`
    per sample and state, a margin included). A fit that would need more than
    :data:`MAX_FIT_BYTES` (2 GiB) is refused before the data are even resampled,
    with the length that fits (``--max-duration``).

The vehicle moves (:data:`MOVING_SPEED`, :data:`MIN_MOVING_FRACTION`)
    Every speed must exceed 0.5 rad/s in at least half of the log. Model 1-3
    describe a driving truck with the gear engaged; 0.5 rad/s at the wheel is
    0.26 m/s (1 km/h) for the thesis truck, and below it a cog-wheel sensor gives
    no reading (a cog every second or more). One speed at zero while the others
    turn is a dead sensor or a wrong column.

The speed ratios are those of the gear (:func:`gear_tolerance`, :data:`FINAL_DRIVE_TOLERANCE`)
    In an engaged gear engine/transmission speed is i_t and transmission/wheel
    speed is i_f, up to the drive-shaft torsion and wheel slip (a few per cent)
    and the transmission sensor lag (zero on the median). The median ratio over
    the moving samples must lie within half the (logarithmic) step to the
    neighbouring gear's i_t: beyond it the data imply another gear, which is
    named; the final drive has no neighbour and gets 10 %. A mismatch is
    explained if it can be: a speed logged in rpm (a factor 60/2 pi = 9.55),
    two speed columns swapped, another gear.

The input excites the driveline (:data:`EXCITATION_BAND_HZ`, :data:`MIN_EXCITATION_FRACTION`)
    The model's parameters show only in the response to torque changes: the
    drive-shaft resonance of a truck lies between about 0.5 Hz (first gear)
    and 6 Hz (top gear), the band the data are filtered to. The measure is the
    RMS of u = M_m - M_fr:m after removing its 10 s moving mean (the band from
    0.1 Hz up to the filter cutoff); it must reach 1 % of the vehicle's torque
    range ``limits.u_max`` (23 Nm for the thesis truck), the resolution of an
    engine torque signal on the CAN bus (SAE J1939 sends it in steps of 1 % of
    the reference torque). Below that the torque is constant up to its
    quantisation.

The speeds respond to the input (:data:`MIN_RESPONSE_R2`)
    Models 1-3 are linear (up to backlash) from u to the speeds, so a finite
    impulse response of u over :data:`RESPONSE_SECONDS` (2 s) explains most of the
    variance of each speed's acceleration when u drives them. The measure is the
    best adjusted R^2 over the three speeds of that least-squares FIR fit at
    10 Hz; it must reach 0.5: with the load nearly constant over a log (the
    road slope changes slowly), u must explain at least half of some speed's
    acceleration. If u and the speeds do not belong together the adjusted R^2
    is far lower (another log's torque: 0.03, a random torque: below 0.04, the
    torque shifted by 5 s: 0.13, by 10 s in a 20 s log: 0.35), while drives of
    every gear, slope and sensor tested give above 0.95 on the best speed (the
    engine speed alone drops to 0.3 in the top gears, where the engine's
    sensor noise outweighs its small accelerations).

The logs are distinct (:func:`check_distinct`)
    A log given twice (the same bytes, or the same samples in another file
    format) would count its data twice and halve the standard deviations.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError
from .logs import Log
from .vehicle import Vehicle

#: a speed above this [rad/s] turns (0.26 m/s at the thesis truck's wheel)
MOVING_SPEED = 0.5
#: at least this share of the samples must have every speed turning
MIN_MOVING_FRACTION = 0.5
#: tolerance of the transmission/wheel speed ratio on the final drive i_f (relative)
FINAL_DRIVE_TOLERANCE = 0.10
#: bounds of the tolerance of engine/transmission speed on a gear's i_t (relative)
GEAR_TOLERANCE_RANGE = (0.03, 0.25)
#: rpm -> rad/s
RPM = 2.0 * math.pi / 60.0
#: band of the excitation measure [Hz]: from 1 / (moving-mean window) up to the filter
EXCITATION_BAND_HZ = (0.1, 6.0)
#: RMS of u in the band, as a share of the vehicle's u_max, a fit needs
MIN_EXCITATION_FRACTION = 0.01
#: length of the FIR response of the response measure [s], and its sampling rate [Hz]
RESPONSE_SECONDS = 2.0
RESPONSE_RATE_HZ = 10.0
#: smallest adjusted R^2 of the FIR response (best speed): u explains half the acceleration
MIN_RESPONSE_R2 = 0.5
#: memory of the fit's NLP per grid sample and state [bytes] (measured 1.6-3 KB)
FIT_BYTES_PER_SAMPLE_STATE = 3072
#: largest memory a fit may need [bytes]
MAX_FIT_BYTES = 2 << 30
#: largest grid a log may be resampled to [samples] (about 1 GB while filtering)
MAX_GRID_SAMPLES = 3_000_000

_SPEEDS = ("engine_speed", "transmission_speed", "wheel_speed")


def _fmt_s(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    if seconds >= 120:
        return f"{seconds / 60:.0f} min"
    return f"{seconds:.0f} s"


def fit_bytes(samples: int, n_states: int) -> float:
    """Estimated memory [bytes] of a fit's NLP over ``samples`` grid samples."""
    return float(samples) * (n_states + 2) * FIT_BYTES_PER_SAMPLE_STATE


def check_grid(path: str, duration: float, rate_hz: float) -> None:
    """Refuse to resample a log onto more than :data:`MAX_GRID_SAMPLES` grid samples.

    Raises
    ------
    InputError
        The grid would be too large; the message gives the length that fits.
    """
    samples = duration * rate_hz
    if samples > MAX_GRID_SAMPLES:
        raise InputError(
            f"{path}: {_fmt_s(duration)} at {rate_hz:g} Hz are {samples:.3g} grid samples, more "
            f"than the {MAX_GRID_SAMPLES:.3g} drvid resamples in one piece; cut the log to at "
            f"most {_fmt_s(MAX_GRID_SAMPLES / rate_hz)} (--max-duration for fit) or lower "
            f"--rate"
        )


def check_size(path: str, duration: float, rate_hz: float, n_states: int,
               fraction: float = 1.0, total_samples: float | None = None) -> None:
    """Refuse a fit whose NLP would need more than :data:`MAX_FIT_BYTES`.

    Parameters
    ----------
    path
        The log (or ``"the logs"`` for a joint fit), for the message.
    duration
        Length of the log [s].
    rate_hz
        Grid rate [Hz].
    n_states
        States of the model.
    fraction
        Share of the log in the largest NLP (the estimation part's fit or the
        validation part's simulation).
    total_samples
        Grid samples of a joint fit over several logs (default ``duration * rate_hz``).

    Raises
    ------
    InputError
        With the estimate, the limit and the longest duration that fits.
    """
    samples = duration * fraction * rate_hz if total_samples is None else total_samples
    need = fit_bytes(int(samples), n_states)
    if need <= MAX_FIT_BYTES:
        return
    fits = MAX_FIT_BYTES / ((n_states + 2) * FIT_BYTES_PER_SAMPLE_STATE) / rate_hz
    longest = fits / fraction if total_samples is None else fits * duration / (
        samples / rate_hz)
    raise InputError(
        f"{path}: fitting {_fmt_s(samples / rate_hz)} of data at {rate_hz:g} Hz "
        f"({samples:.3g} grid samples, {n_states} states) would need about "
        f"{need / 2**30:.1f} GB, more than the {MAX_FIT_BYTES / 2**30:g} GB a fit may take; "
        f"cut the log{'s' if total_samples is not None else ''} to at most "
        f"{_fmt_s(longest)} with --max-duration {math.floor(longest)} (or split "
        f"{'them' if total_samples is not None else 'it'} into parts), or lower --rate"
    )


# --------------------------------------------------------------------------------------
# per log
# --------------------------------------------------------------------------------------
@dataclass
class Measures:
    """What the gate measured on one log (for messages, tests and ``inspect``)."""

    moving_fraction: dict[str, float]
    ratio_engine_transmission: float
    ratio_transmission_wheel: float
    excitation_rms: float
    excitation_threshold: float
    response_r2: dict[str, float]


def gear_tolerance(ratios: Sequence[float], gear: int) -> float:
    """Relative tolerance of engine/transmission speed on ``i_t`` of ``gear``.

    Half the logarithmic distance to the nearest other gear's ratio (a ratio
    beyond it is nearer another gear), within :data:`GEAR_TOLERANCE_RANGE`.
    """
    i_g = ratios[gear - 1]
    steps = [abs(math.log(i_g / r)) for k, r in enumerate(ratios) if k != gear - 1 and r > 0]
    half = 0.5 * min(steps) if steps else math.log(1 + GEAR_TOLERANCE_RANGE[1])
    lo, hi = GEAR_TOLERANCE_RANGE
    return min(max(math.exp(half) - 1.0, lo), hi)


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    n = max(1, min(n, x.size))
    c = np.concatenate(([0.0], np.cumsum(x)))
    half = n // 2
    idx = np.arange(x.size)
    lo = np.clip(idx - half, 0, x.size)
    hi = np.clip(idx - half + n, 0, x.size)
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def excitation(u: np.ndarray, rate_hz: float) -> float:
    """RMS [Nm] of ``u`` minus its moving mean over 1 / EXCITATION_BAND_HZ[0] seconds."""
    n = int(round(rate_hz / EXCITATION_BAND_HZ[0]))
    return float(np.sqrt(np.mean((u - _moving_mean(u, n)) ** 2)))


def response_r2(y: np.ndarray, u: np.ndarray, rate_hz: float) -> float | None:
    """Adjusted R^2 of a least-squares FIR model of ``y``'s acceleration on ``u``.

    ``y`` and ``u`` are sampled at ``rate_hz``; they are taken at about
    :data:`RESPONSE_RATE_HZ`, and the FIR spans :data:`RESPONSE_SECONDS`. Returns
    0 for a constant ``y`` and None when the log is too short to tell (fewer
    than four samples per coefficient).
    """
    step = max(1, int(round(rate_hz / RESPONSE_RATE_HZ)))
    dt = step / rate_hz
    ud, yd = u[::step], y[::step]
    taps = max(2, int(round(RESPONSE_SECONDS / dt)) + 1)
    n = ud.size - taps + 1
    p = taps + 1
    if n < 4 * p:
        return None
    a = np.gradient(yd, dt)[taps - 1:]
    va = float(np.var(a))
    if not va > 1e-12 * max(1.0, float(np.mean(np.abs(yd)))) ** 2:
        return 0.0
    X = np.empty((n, p))
    for j in range(taps):
        X[:, j] = ud[taps - 1 - j: taps - 1 - j + n]
    X[:, -1] = 1.0
    X[:, :-1] -= X[:, :-1].mean(axis=0)
    coef, *_ = np.linalg.lstsq(X, a - a.mean(), rcond=None)
    r2 = 1.0 - float(np.var(a - a.mean() - X @ coef)) / va
    return 1.0 - (1.0 - r2) * (n - 1) / (n - p)


def _ratio(num: np.ndarray, den: np.ndarray, mask: np.ndarray) -> float:
    return float(np.median(num[mask] / den[mask])) if mask.any() else math.nan


def _nearest_gear(r_t: float, ratios: Sequence[float]) -> tuple[int, float]:
    k = int(np.argmin([abs(math.log(r_t / i)) for i in ratios]))
    return k + 1, abs(r_t / ratios[k] - 1.0)


def _explain_ratios(y: np.ndarray, mask: np.ndarray, vehicle: Vehicle, gear: int
                    ) -> tuple[str, list[int], tuple[str, ...], int] | None:
    """The simplest change (columns in rpm, columns swapped, another gear) that makes the
    speed ratios those of a gear: (kind, rpm columns, column order, gear); None if none."""
    ratios = list(vehicle.i_t)
    hyps = []
    for perm in itertools.permutations(range(3)):
        for rpm in itertools.product((False, True), repeat=3):
            cost = sum(rpm) + (0 if perm == (0, 1, 2) else 2)
            hyps.append((cost, perm, rpm))
    hyps.sort(key=lambda h: h[0])
    for _, perm, rpm in hyps:
        cols = [y[:, perm[k]] * (RPM if rpm[k] else 1.0) for k in range(3)]
        r_et = _ratio(cols[0], cols[1], mask)
        r_tw = _ratio(cols[1], cols[2], mask)
        if not (math.isfinite(r_et) and math.isfinite(r_tw) and r_et > 0 and r_tw > 0):
            continue
        if abs(r_tw / vehicle.i_f - 1.0) > FINAL_DRIVE_TOLERANCE:
            continue
        g, dev = _nearest_gear(r_et, ratios)
        if dev > gear_tolerance(ratios, g):
            continue
        kind = ("gear" if perm == (0, 1, 2) and not any(rpm)
                else "rpm" if perm == (0, 1, 2) else "swap")
        return kind, [k for k in range(3) if rpm[k]], tuple(_SPEEDS[k] for k in perm), g
    return None


def measure(y: np.ndarray, u: np.ndarray, rate_hz: float, vehicle: Vehicle) -> Measures:
    """The gate's measures on prepared data ``y`` (N, 3) [rad/s], ``u`` (N,) [Nm]."""
    # a plant other than a truck may reverse: its speeds count by magnitude
    turn = y if vehicle.is_truck else np.abs(y)
    moving = {s: float(np.mean(turn[:, k] > MOVING_SPEED)) for k, s in enumerate(_SPEEDS)}
    mask = np.all(turn > MOVING_SPEED, axis=1)
    r2 = {}
    for k, s in enumerate(_SPEEDS):
        v = response_r2(y[:, k], u, rate_hz)
        r2[s] = math.nan if v is None else v
    return Measures(
        moving_fraction=moving,
        ratio_engine_transmission=_ratio(y[:, 0], y[:, 1], mask),
        ratio_transmission_wheel=_ratio(y[:, 1], y[:, 2], mask),
        excitation_rms=excitation(u, rate_hz),
        excitation_threshold=MIN_EXCITATION_FRACTION * float(vehicle.limits["u_max"]),
        response_r2=r2,
    )


def check_prepared(path: str, t: np.ndarray, y: np.ndarray, u: np.ndarray, rate_hz: float,
                   gear: int, vehicle: Vehicle, gear_source: str = "the gear column",
                   filter_hz: float | None = None,
                   columns: dict[str, str] | None = None) -> Measures:
    """Run the gate on one prepared log; return the measures if it passes.

    Parameters
    ----------
    path
        The log file, for the messages.
    t, y, u
        Prepared grid [s], speeds (N, 3) [rad/s] and input [Nm].
    rate_hz
        Grid rate [Hz].
    gear
        The gear the log is fitted in.
    vehicle
        The vehicle (ratios, limits).
    gear_source
        Where the gear came from (``--gear`` or ``the gear column 'gear'``).
    filter_hz
        The low-pass cutoff of the data (upper edge of the excitation band).
    columns
        Signal -> log column name, for the messages.

    Raises
    ------
    InputError
        One message naming the file, the measure, its value and its threshold.
    """
    if not np.isfinite(y[:, 1]).any():
        # a log without transmission speed: the gate checks engine over wheel speed
        y = y.copy()
        y[:, 1] = y[:, 2] * vehicle.i_f
    m = measure(y, u, rate_hz, vehicle)
    span = f"time {t[0]:.2f}-{t[-1]:.2f} s"
    _check_moving(path, m, span)
    _check_gear_ratios(path, y, m, gear, vehicle, gear_source, columns)
    _check_excitation(path, m, vehicle, filter_hz)
    _check_response(path, m, span)
    return m


def _check_moving(path: str, m: Measures, span: str) -> None:
    """Gate 1: the vehicle moves, and every speed sensor sees it."""
    low = [s for s, f in m.moving_fraction.items() if f < MIN_MOVING_FRACTION]
    if len(low) == 3:
        share = 100 * max(m.moving_fraction.values())
        raise InputError(
            f"{path}: the vehicle stands: the speeds exceed {MOVING_SPEED:g} rad/s in only "
            f"{share:.0f} % of the log ({span}), and a fit needs a driving truck with the gear "
            f"engaged in at least {100 * MIN_MOVING_FRACTION:.0f} %. Cut the log to the part "
            f"where it drives."
        )
    if low:
        others = [s for s in _SPEEDS if s not in low]
        raise InputError(
            f"{path}: {' and '.join(low)} stays below {MOVING_SPEED:g} rad/s in "
            f"{100 * (1 - m.moving_fraction[low[0]]):.0f} % of the log while "
            f"{' and '.join(others)} turn{'s' if len(others) == 1 else ''} ({span}): a dead "
            f"sensor or the wrong column. "
            f"Check the column (or the column map, --columns)."
        )


def _check_gear_ratios(path: str, y: np.ndarray, m: Measures, gear: int, vehicle: Vehicle,
                       gear_source: str, columns: dict[str, str] | None) -> None:
    """Gate 2: the speed ratios are those of the gear i_t and the final drive i_f."""
    i_t, i_f = vehicle.transmission_ratio(gear), vehicle.i_f
    r_et, r_tw = m.ratio_engine_transmission, m.ratio_transmission_wheel
    ok_t = abs(r_et / i_t - 1.0) <= gear_tolerance(list(vehicle.i_t), gear)
    ok_f = abs(r_tw / i_f - 1.0) <= FINAL_DRIVE_TOLERANCE
    if not (ok_t and ok_f):
        _ratio_error(path, y, vehicle, gear, gear_source, r_et, r_tw, ok_t, ok_f, columns)


def _check_excitation(path: str, m: Measures, vehicle: Vehicle,
                      filter_hz: float | None) -> None:
    """Gate 3: the input u varies enough in the analysis band to tell the parameters apart."""
    band = (EXCITATION_BAND_HZ[0], filter_hz or EXCITATION_BAND_HZ[1])
    if m.excitation_rms < m.excitation_threshold:
        what = "is constant" if m.excitation_rms < 1e-6 else "hardly varies"
        raise InputError(
            f"{path}: the input u = engine_torque - friction_torque {what}: its RMS variation "
            f"in the band {band[0]:g}-{band[1]:g} Hz, where the driveline's resonances lie, is "
            f"{m.excitation_rms:.1f} Nm, below the {m.excitation_threshold:.0f} Nm a fit needs "
            f"(1 % of the vehicle's u_max {vehicle.limits['u_max']:g} Nm, the resolution of a "
            f"CAN torque signal). Without torque changes the parameters cannot be told apart; "
            f"use a log with accelerator presses and releases."
        )


def _check_response(path: str, m: Measures, span: str) -> None:
    """Gate 4: the speeds respond to u (the impulse-response fit of :func:`response_r2`)."""
    known = {s: v for s, v in m.response_r2.items() if math.isfinite(v)}
    if known and max(known.values()) < MIN_RESPONSE_R2:
        best = max(known, key=known.get)
        if all(v == 0.0 for v in known.values()):
            raise InputError(
                f"{path}: the speeds are constant over the log ({span}) although u varies "
                f"by {m.excitation_rms:.0f} Nm RMS: they do not respond to the torque. Check "
                f"the speed columns (a filled or frozen signal?)."
            )
        raise InputError(
            f"{path}: the speeds do not respond to the input u: a {RESPONSE_SECONDS:g} s "
            f"impulse response of u explains {100 * max(0.0, known[best]):.0f} % of the "
            f"variance of the acceleration of {best} (adjusted R^2 {known[best]:.2f}, the best "
            f"of the three speeds), below the {100 * MIN_RESPONSE_R2:.0f} % a linear driveline "
            f"driven by u shows. u and the speeds do not belong together: check the torque "
            f"columns, the time base and that all columns come from the same drive."
        )


def _ratio_error(path: str, y: np.ndarray, vehicle: Vehicle, gear: int, gear_source: str,
                 r_et: float, r_tw: float, ok_t: bool, ok_f: bool,
                 columns: dict[str, str] | None = None) -> None:
    i_t, i_f = vehicle.transmission_ratio(gear), vehicle.i_f
    mask = np.all((y if vehicle.is_truck else np.abs(y)) > MOVING_SPEED, axis=1)
    logged = (f"engine/transmission speed {r_et:.3g} and transmission/wheel speed "
              f"{r_tw:.3g} (medians over the moving samples)")
    expect = (f"gear {gear} ({gear_source}) of vehicle {vehicle.name!r} has i_t = {i_t:g} and "
              f"i_f = {i_f:g}, tolerances {100 * gear_tolerance(list(vehicle.i_t), gear):.0f} % "
              f"(half the step to the next gear) and {100 * FINAL_DRIVE_TOLERANCE:.0f} %")
    exp = _explain_ratios(y, mask, vehicle, gear)
    if exp is not None and exp[0] == "gear":
        g = exp[3]
        raise InputError(
            f"{path}: the speed ratios are those of gear {g}, not of gear {gear}: logged "
            f"{logged}; gear {g} has i_t = {vehicle.transmission_ratio(g):g}, {expect}. "
            f"Pass --gear {g} or fix the gear column."
        )
    if exp is not None and exp[0] == "rpm":
        cols = [_SPEEDS[k] for k in exp[1]]
        lines = "; ".join(f"'{c}: {{column: {(columns or {}).get(c, c)}, unit: rpm}}'"
                          for c in cols)
        raise InputError(
            f"{path}: {' and '.join(cols)} look{'s' if len(cols) == 1 else ''} like rpm, not "
            f"rad/s: with {'it' if len(cols) == 1 else 'them'} converted from rpm the speed "
            f"ratios are those of gear {exp[3]}; logged {logged}, {expect}. Declare the unit in "
            f"a column map (--columns FILE with {lines})."
        )
    if exp is not None and exp[0] == "swap":
        order = exp[2]
        swapped = [f"{s} holds {t}" for s, t in zip(_SPEEDS, order, strict=True) if s != t]
        raise InputError(
            f"{path}: the speed columns seem swapped ({'; '.join(swapped)}): so the ratios "
            f"are those of gear {exp[3]}; logged {logged}, {expect}. Fix the columns or the "
            f"column map (--columns)."
        )
    if not ok_f:
        what = (f"the transmission/wheel speed ratio {r_tw:.3g} is not the final drive's "
                f"i_f = {i_f:g}")
    else:
        what = (f"the engine/transmission speed ratio {r_et:.3g} is that of no gear (i_t = "
                f"{', '.join(f'{r:g}' for r in vehicle.i_t)})")
    raise InputError(
        f"{path}: {what}, nor do columns in rpm or swapped columns explain it: logged "
        f"{logged}, {expect}. Check the speed columns, their units and the vehicle config "
        f"(--vehicle)."
    )


def check_distinct(logs: Sequence[tuple[str, str, np.ndarray, np.ndarray, np.ndarray]]) -> None:
    """Refuse a log given twice: ``(path, sha256, t, y, u)`` per log.

    Raises
    ------
    InputError
        Two logs have the same bytes or the same samples.
    """
    for (a, b) in itertools.combinations(range(len(logs)), 2):
        pa, ha, ta, ya, ua = logs[a]
        pb, hb, tb, yb, ub = logs[b]
        same_bytes = ha == hb
        same_data = (ta.shape == tb.shape and np.array_equal(ta, tb)
                     and np.array_equal(ya, yb) and np.array_equal(ua, ub))
        if same_bytes or same_data:
            what = "the same file contents" if same_bytes else "the same samples"
            raise InputError(
                f"{pa} and {pb} are the same log ({what}); a log given twice counts its data "
                f"twice and halves the standard deviations. Give each log once."
            )


# --------------------------------------------------------------------------------------
# the gate as the pipeline calls it
# --------------------------------------------------------------------------------------
def limit_log(log: Log, rate_hz: float, n_states: int, max_duration: float | None = None,
              fraction: float = 1.0) -> Log:
    """Cut ``log`` to its first ``max_duration`` seconds, then check its size.

    Parameters
    ----------
    log
        A :class:`~driveline_id.logs.Log`.
    rate_hz
        Grid rate of the fit [Hz].
    n_states
        States of the model to fit.
    max_duration
        Keep only the first this many seconds (None: all).
    fraction
        Share of the log in the largest NLP (see :func:`check_size`).

    Returns
    -------
    Log
        The log, cut if asked (a warning says so).

    Raises
    ------
    InputError
        The log is too long to resample or to fit (:func:`check_grid`, :func:`check_size`).
    """
    if max_duration is not None and log.duration > max_duration:
        t0 = float(log.time[0])
        cut = log.select(t0, t0 + max_duration)
        cut.warnings.append(f"used the first {max_duration:g} s of the log (--max-duration), "
                            f"time {t0:.3f}-{cut.time[-1]:.3f} s of {log.duration:.1f} s")
        log = cut
    check_size(log.path, log.duration, rate_hz, n_states, fraction)
    check_grid(log.path, log.duration, rate_hz)
    return log


def check_logs(prepared: Sequence[Any], vehicle: Vehicle, rate_hz: float, n_states: int,
               gear_option: bool = False, columns: dict[str, str] | None = None,
               filter_hz: float | None = None) -> list[Measures]:
    """The whole gate on prepared logs (objects with ``path``, ``sha256``, ``gear``,
    ``full`` and ``estimation``, as :class:`driveline_id.pipeline.PreparedLog`).

    Raises
    ------
    InputError
        The first failed check of the first failing log, a log given twice, or a
        joint fit too large for the memory.
    """
    gear_column = (columns or {}).get("gear", "gear")
    source = "--gear" if gear_option else f"the gear column {gear_column!r}"
    label = [getattr(lg, "label", lg.path) for lg in prepared]
    out = [check_prepared(name, lg.full.t, lg.full.y, lg.full.u, rate_hz, lg.gear,
                          vehicle, source, filter_hz, columns)
           for name, lg in zip(label, prepared, strict=True)]
    # the stretches of one drive share the file's hash but not their samples
    check_distinct([(name, f"{lg.sha256}@{getattr(lg, 'segment', None)}", lg.full.t,
                     lg.full.y, lg.full.u) for name, lg in zip(label, prepared, strict=True)])
    if len(prepared) > 1:
        samples = sum(len(lg.estimation.t) for lg in prepared)
        longest = max(lg.full.t[-1] - lg.full.t[0] for lg in prepared)
        check_size("the logs together", float(longest), rate_hz, n_states,
                   total_samples=samples)
    return out
