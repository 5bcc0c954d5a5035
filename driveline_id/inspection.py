"""What ``drvid inspect`` finds in a log before a fit, as plain data.

The checks a user makes before fitting (thesis section 3.2-3.3): the logging
intervals against the thesis logs' 0.05-0.11 s, the signal ranges and the
control range of u = M_m - M_fr:m, the logged speed ratios against the engaged
gear's i_t and the final drive's i_f (a stiff driveline turns in their ratio),
and the filter cutoff against half the sampling rate (the Nyquist frequency:
above it the interpolation's kinks pass the filter). The speed sensors' cogs
are estimated from the log and compared with the vehicle config
(:func:`driveline_id.sensors.check_sensor_timing`); the data are then prepared
with the counts the data imply, as ``drvid fit`` prepares them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from . import rates
from .logs import SPEEDS, TORQUES, Log
from .plausibility import check_grid
from .preprocess import Prepared, preprocess
from .sensors import check_sensor_timing, is_determined
from .vehicle import ColumnSpec, Vehicle

#: sampling intervals of the thesis logs [s] (section 3.2)
THESIS_DT = (0.05, 0.11)
#: tolerated mismatch between logged speed ratios and the vehicle's gear ratios
RATIO_TOLERANCE = 0.05
#: length of the zoomed panels of the plot [s]
ZOOM_SECONDS = 3.0


def median_ratio(num: np.ndarray, den: np.ndarray, min_den: float) -> float | None:
    """Median of num/den where den is clearly moving; None if it never is."""
    moving = (den > min_den) & np.isfinite(num)
    if moving.sum() < 10:
        return None                    # never moving, or a channel the log lacks
    return float(np.median(num[moving] / den[moving]))


def nearest_gear(vehicle: Vehicle, ratio: float) -> int:
    """The gear (1-based) whose transmission ratio i_t is nearest ``ratio`` (in log scale)."""
    return int(np.argmin(np.abs(np.log(np.asarray(vehicle.i_t) / ratio)))) + 1


def logging_times(log: Log) -> np.ndarray:
    """The logging instants [s]; for a recording with its own clocks those of the engine
    speed's own readings."""
    return log.time[np.isfinite(log.engine_speed)] if log.own_clocks else log.time


def fraction_outside_thesis(log: Log, dt: np.ndarray) -> float:
    """Share of the logging intervals ``dt`` [s] outside :data:`THESIS_DT`; 0 for a CAN
    recording, whose rates are its messages', not a logger's."""
    outside = float(np.mean((dt < THESIS_DT[0] - 1e-9) | (dt > THESIS_DT[1] + 1e-9)))
    return 0.0 if log.own_clocks else outside


def _lacks(log: Log, vehicle: Vehicle, sig: str, spec: ColumnSpec, x: np.ndarray) -> bool:
    """Whether ``sig`` is an optional channel the log lacks."""
    return (sig in vehicle.optional_signals and spec.column not in log.sources
            and not np.isfinite(x).any()) or (sig == "friction_torque" and sig in
                                              vehicle.optional_signals and not x.any())


def signal_ranges(log: Log, vehicle: Vehicle,
                  columns: dict[str, ColumnSpec]) -> dict[str, Any]:
    """Min, max and mean of every logged signal (rad/s, Nm) and of u, with the column
    and unit it was read from."""
    signals: dict[str, Any] = {}
    for sig in (*SPEEDS, *TORQUES):
        x = getattr(log, sig)
        spec = columns[sig]
        if _lacks(log, vehicle, sig, spec, x):
            continue
        signals[sig] = {"min": float(np.nanmin(x)), "max": float(np.nanmax(x)),
                        "mean": float(np.nanmean(x)),
                        "unit": "rad/s" if sig in SPEEDS else "Nm",
                        "column": spec.column, "logged_unit": spec.unit}
        if sig in log.sources:
            signals[sig].update(column=log.sources[sig], logged_unit="")
    u = log.u
    signals["u"] = {"min": float(u.min()), "max": float(u.max()), "mean": float(u.mean()),
                    "unit": "Nm", "column": "engine_torque - friction_torque",
                    "logged_unit": "Nm"}
    return signals


def control_range_notes(log: Log, vehicle: Vehicle) -> list[str]:
    """A warning when u leaves the vehicle's control range."""
    u, lim = log.u, vehicle.limits
    if u.min() < lim["u_min"] or u.max() > lim["u_max"]:
        return [f"u leaves the vehicle's control range {lim['u_min']:g} to "
                f"{lim['u_max']:g} Nm ({u.min():.0f} to {u.max():.0f} Nm)"]
    return []


def logged_ratios(log: Log, prep: Prepared) -> tuple[float | None, float | None]:
    """The median logged speed ratios engine/transmission and transmission/wheel (on the
    grid for a recording whose channels have their own instants)."""
    speeds = prep.y.T if log.own_clocks else (log.engine_speed, log.transmission_speed,
                                              log.wheel_speed)
    return median_ratio(speeds[0], speeds[1], 1.0), median_ratio(speeds[1], speeds[2], 0.5)


def ratio_notes(log: Log, vehicle: Vehicle, r_t: float | None,
                r_f: float | None) -> list[str]:
    """Warnings where the logged speed ratios are off the engaged gear's i_t or the final
    drive's i_f by more than :data:`RATIO_TOLERANCE` (a stiff driveline turns in them)."""
    i_t, i_f = vehicle.transmission_ratio(log.gear), vehicle.i_f
    notes = []
    if r_t is not None and abs(r_t / i_t - 1) > RATIO_TOLERANCE:
        near = nearest_gear(vehicle, r_t)
        notes.append(
            f"engine/transmission speed ratio {r_t:.2f} does not match gear {log.gear} "
            f"(i_t = {i_t:g}); the nearest gear is {near} (i_t = {vehicle.i_t[near - 1]:g}): "
            f"check the gear and the speed columns"
        )
    if r_f is not None and abs(r_f / i_f - 1) > RATIO_TOLERANCE:
        notes.append(
            f"transmission/wheel speed ratio {r_f:.2f} does not match the final drive "
            f"i_f = {i_f:g}: check the vehicle config and the speed columns"
        )
    return notes


def filter_notes(prep: Prepared, dt: np.ndarray) -> list[str]:
    """A warning without a low-pass filter, or with a cutoff above the Nyquist frequency
    of the log's common sampling rate (half the rate of its shortest 5 % of intervals)."""
    top_nyquist = 0.5 / float(np.percentile(dt, 5))
    if prep.filter_hz is None:
        return ["no low-pass filter: the interpolation's kinks stay in the data"]
    if prep.filter_hz > top_nyquist:
        return [
            f"the filter cutoff {prep.filter_hz:g} Hz is above half the log's sampling rate "
            f"({top_nyquist:.1f} Hz), so interpolation artefacts pass the filter; the thesis "
            f"filters at about half the sampling rate (6 Hz for 9-20 Hz logs)"
        ]
    return []


def _preprocessing(prep: Prepared) -> dict[str, Any]:
    """The grid and the filter the data are prepared with."""
    return {
        "rate_hz": prep.rate_hz, "dt_s": prep.dt, "samples": len(prep),
        "grid_start": float(prep.t[0]), "grid_end": float(prep.t[-1]),
        "filter_hz": prep.filter_hz,
        "filter": (None if prep.filter_hz is None else
                   "zero-phase Butterworth low-pass, order 4 run forwards and backwards "
                   "(scipy.signal.sosfiltfilt), on the speeds and on u"),
    }


def summarize(log: Log, prep: Prepared, vehicle: Vehicle, columns: dict[str, ColumnSpec],
              gear_source: str) -> dict[str, Any]:
    """What a user checks before fitting, as plain data (also written by ``--out``).

    Parameters
    ----------
    log, prep
        The log as read and as preprocessed.
    vehicle
        The vehicle the log was read for.
    columns
        The column map used.
    gear_source
        Where the gear came from ("--gear" or the gear column).
    """
    t_s = logging_times(log)
    dt = np.diff(t_s)
    outside = fraction_outside_thesis(log, dt)
    notes: list[str] = list(log.warnings)
    signals = signal_ranges(log, vehicle, columns)
    notes += control_range_notes(log, vehicle)
    r_t, r_f = logged_ratios(log, prep)
    notes += ratio_notes(log, vehicle, r_t, r_f)
    notes += filter_notes(prep, dt)
    note = rates.downsampling_warning(t_s, prep.rate_hz)
    if note:
        notes.append(note)
    if outside > 0 and vehicle.is_truck:
        notes.append(
            f"{100 * outside:.1f} % of the sampling intervals are outside "
            f"{THESIS_DT[0]:g}-{THESIS_DT[1]:g} s"
        )
    return {
        "schema": "drvid.inspect/1",
        "file": log.path,
        "sha256": log.sha256,
        "rows": len(log),
        "time": {"start": float(log.time[0]), "end": float(log.time[-1]),
                 "duration": log.duration},
        "sampling_interval_s": {
            "min": float(dt.min()), "median": float(np.median(dt)), "max": float(dt.max()),
            "fraction_outside": outside,
            **({"thesis_range": list(THESIS_DT)} if vehicle.is_truck else {}),
        },
        "plant": vehicle.kind,
        "gear": {"value": log.gear, "source": gear_source, "vehicle": vehicle.name,
                 "i_t": vehicle.transmission_ratio(log.gear), "i_f": vehicle.i_f,
                 "lumped_ratio": vehicle.lumped_ratio(log.gear),
                 "logged_ratio_engine_transmission": r_t,
                 "logged_ratio_transmission_wheel": r_f},
        "signals": signals,
        "warnings": notes,
        "recording": list(log.notes),
        "preprocessing": _preprocessing(prep),
    }


def sensor_warnings(timing: dict) -> list[str]:
    """A warning per speed sensor whose estimated cogs disagree with the vehicle config."""
    return [
        f"the data imply {e['estimated_cogs']:.4g} cogs per revolution for the "
        f"{sig.replace('_', ' ')} sensor, the vehicle config says {e['config_cogs']}: "
        f"fit with cog_wheel_averaging (the default model) or state the sensor in the "
        f"config" for sig, e in timing.items()
        if isinstance(e, dict) and e.get("disagrees_with_config")]


def implied_cogs(timing: dict) -> dict[str, float]:
    """The cogs per revolution the data determine, per speed."""
    return {sig: float(e["estimated_cogs"]) for sig, e in timing.items()
            if isinstance(e, dict) and is_determined(e)}


def cog_timing_text(cogs: dict[str, float] | None, vehicle: Vehicle) -> str:
    """How the speed samples' time stamps were moved for the cog delay."""
    if cogs is None and not vehicle.sensor_cogs:
        return "none (the config states no cog-wheel sensors)"
    if cogs is None:
        return "none (--no-cog-correction)"
    return "each speed sample moved back by its sensor's cog interval: " + ", ".join(
        f"{k.replace('_speed', '')} {v:.4g} cogs" for k, v in cogs.items())


def inspect_log(log: Log, vehicle: Vehicle, columns: dict[str, ColumnSpec], gear_source: str,
                rate: float | None, filter_hz: float | None, cog_correction: bool = True,
                sensor_check: bool = True, progress: Callable[[str], None] | None = None
                ) -> tuple[dict[str, Any], Prepared]:
    """The summary of ``log`` and the data as ``drvid fit`` prepares them.

    ``rate`` [Hz] and ``filter_hz`` [Hz] default to the plant's
    (:func:`driveline_id.rates.grid_rate`, :func:`driveline_id.rates.filter_cutoff`);
    ``filter_hz`` 0: no filter. With ``sensor_check`` the speed sensors' cogs are
    estimated (a fit of a few seconds; ``progress`` is told first) and the data
    prepared again with the counts the data imply.

    Raises
    ------
    InputError
        A grid the log cannot fill (:func:`driveline_id.plausibility.check_grid`).
    """
    rate = rate or rates.grid_rate(vehicle, log.time)
    filter_hz = rates.filter_cutoff(vehicle, rate) if filter_hz is None else filter_hz
    if not vehicle.is_truck and not vehicle.sensor_cogs:
        sensor_check = False           # encoders: no cog delay to estimate
    check_grid(log.path, log.duration, rate)
    # the data as fit prepares them: each speed sample moved back by its sensor's cog
    # interval (the config's counts; below, the counts the data imply where they tell)
    cogs = None if not cog_correction else (
        {k: float(v) for k, v in vehicle.sensor_cogs.items()} or None)
    prep = preprocess(log, rate_hz=rate, filter_hz=filter_hz or None, cogs=cogs)
    summary = summarize(log, prep, vehicle, columns, gear_source)
    if sensor_check:
        if progress is not None:
            progress("estimating the speed sensors' cogs from the log (a few seconds; "
                     "--no-sensor-check skips it) ...")
        summary["sensor_timing"] = check_sensor_timing(log, vehicle, rate, filter_hz or None)
        summary["warnings"] += sensor_warnings(summary["sensor_timing"])
        implied = implied_cogs(summary["sensor_timing"])
        if cogs is not None and implied:
            cogs = {**cogs, **implied}
            prep = preprocess(log, rate_hz=rate, filter_hz=filter_hz or None, cogs=cogs)
    summary["preprocessing"]["cog_timing"] = cog_timing_text(cogs, vehicle)
    return summary, prep


def zoom_window(prep: Prepared) -> tuple[float, float]:
    """A few seconds (:data:`ZOOM_SECONDS`) around the fastest change of the filtered
    engine speed [s]."""
    t = prep.t
    if t[-1] - t[0] <= ZOOM_SECONDS:
        return float(t[0]), float(t[-1])
    rate = np.abs(np.gradient(prep.y[:, 0], t))
    edge = min(len(t) // 4, int(prep.rate_hz))  # filter edge effects are not interesting
    centre = t[edge + int(np.argmax(rate[edge:len(t) - edge]))] if len(t) > 2 * edge else t[0]
    t0 = min(max(t[0], centre - ZOOM_SECONDS / 2), t[-1] - ZOOM_SECONDS)
    return float(t0), float(t0 + ZOOM_SECONDS)
