"""``drvid inspect``: check a log before fitting it."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import click
import numpy as np

from cli.common import (
    columns_option,
    gear_option,
    handle_errors,
    protect_outputs,
    recording_options,
    speaker,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)
from driveline_id import rates
from driveline_id.atomic import atomic_write
from driveline_id.logs import SPEEDS, TORQUES, Log, RecordingOptions, read_column_map, read_log
from driveline_id.plausibility import check_grid
from driveline_id.preprocess import Prepared, preprocess, resample
from driveline_id.sensors import check_sensor_timing, is_determined, sensor_lines
from driveline_id.vehicle import ColumnSpec, Vehicle, load_vehicle

#: sampling intervals of the thesis logs [s] (section 3.2)
THESIS_DT = (0.05, 0.11)
#: tolerated mismatch between logged speed ratios and the vehicle's gear ratios
RATIO_TOLERANCE = 0.05
#: length of the zoomed panels of the plot [s]
ZOOM_SECONDS = 3.0

_LABELS = {
    "engine_speed": "engine speed",
    "transmission_speed": "transmission speed",
    "wheel_speed": "wheel speed",
    "u": "u = M_m - M_fr:m",
}
#: a bench's channels by where the sensor sits (driveline_id.plant)
_BENCH_LABELS = {
    "engine_speed": "motor speed (J1)",
    "transmission_speed": "shaft input (J1/i)",
    "wheel_speed": "load speed (J2)",
    "engine_torque": "torque",
    "friction_torque": "friction torque",
    "u": "u = torque - friction",
}


# --------------------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------------------
def _median_ratio(num: np.ndarray, den: np.ndarray, min_den: float) -> float | None:
    """Median of num/den where den is clearly moving; None if it never is."""
    moving = (den > min_den) & np.isfinite(num)
    if moving.sum() < 10:
        return None                    # never moving, or a channel the log lacks
    return float(np.median(num[moving] / den[moving]))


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
    # a recording with its own clocks: the intervals of the engine speed's own readings
    t_s = log.time[np.isfinite(log.engine_speed)] if log.own_clocks else log.time
    dt = np.diff(t_s)
    outside = float(np.mean((dt < THESIS_DT[0] - 1e-9) | (dt > THESIS_DT[1] + 1e-9)))
    if log.own_clocks:
        outside = 0.0          # a CAN recording's rates are its messages', not a logger's
    notes: list[str] = list(log.warnings)

    signals: dict[str, Any] = {}
    for sig in (*SPEEDS, *TORQUES):
        x = getattr(log, sig)
        spec = columns[sig]
        if sig in vehicle.optional_signals and spec.column not in log.sources \
                and not np.isfinite(x).any() or (sig == "friction_torque" and sig in
                                                 vehicle.optional_signals and not x.any()):
            continue                   # an optional channel the log lacks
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
    if u.min() < vehicle.limits["u_min"] or u.max() > vehicle.limits["u_max"]:
        notes.append(
            f"u leaves the vehicle's control range {vehicle.limits['u_min']:g} to "
            f"{vehicle.limits['u_max']:g} Nm ({u.min():.0f} to {u.max():.0f} Nm)"
        )

    i_t, i_f = vehicle.transmission_ratio(log.gear), vehicle.i_f
    # the logged speeds should be in the ratio of the engaged gear (stiff driveline)
    # (on the grid for a recording whose channels have their own instants)
    speeds = prep.y.T if log.own_clocks else (log.engine_speed, log.transmission_speed,
                                              log.wheel_speed)
    r_t = _median_ratio(speeds[0], speeds[1], 1.0)
    r_f = _median_ratio(speeds[1], speeds[2], 0.5)
    if r_t is not None and abs(r_t / i_t - 1) > RATIO_TOLERANCE:
        near = int(np.argmin(np.abs(np.log(np.asarray(vehicle.i_t) / r_t)))) + 1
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

    median_dt = float(np.median(dt))
    # half the highest sampling rate that is common in the log (5 % of the intervals)
    top_nyquist = 0.5 / float(np.percentile(dt, 5))
    if prep.filter_hz is None:
        notes.append("no low-pass filter: the interpolation's kinks stay in the data")
    elif prep.filter_hz > top_nyquist:
        notes.append(
            f"the filter cutoff {prep.filter_hz:g} Hz is above half the log's sampling rate "
            f"({top_nyquist:.1f} Hz), so interpolation artefacts pass the filter; the thesis "
            f"filters at about half the sampling rate (6 Hz for 9-20 Hz logs)"
        )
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
            "min": float(dt.min()), "median": median_dt, "max": float(dt.max()),
            "fraction_outside": outside,
            **({"thesis_range": list(THESIS_DT)} if vehicle.is_truck else {}),
        },
        "plant": vehicle.kind,
        "gear": {"value": log.gear, "source": gear_source, "vehicle": vehicle.name,
                 "i_t": i_t, "i_f": i_f, "lumped_ratio": vehicle.lumped_ratio(log.gear),
                 "logged_ratio_engine_transmission": r_t,
                 "logged_ratio_transmission_wheel": r_f},
        "signals": signals,
        "warnings": notes,
        "recording": list(log.notes),
        "preprocessing": {
            "rate_hz": prep.rate_hz, "dt_s": prep.dt, "samples": len(prep),
            "grid_start": float(prep.t[0]), "grid_end": float(prep.t[-1]),
            "filter_hz": prep.filter_hz,
            "filter": (None if prep.filter_hz is None else
                       "zero-phase Butterworth low-pass, order 4 run forwards and backwards "
                       "(scipy.signal.sosfiltfilt), on the speeds and on u"),
        },
    }


def _interval(seconds: float) -> str:
    """A logging interval with the digits it needs (ms below 10 ms: a bench's 0.4 ms)."""
    if seconds < 0.01:
        return f"{seconds * 1e3:.4g} ms"
    return f"{seconds:.3f} s"


def format_summary(s: dict[str, Any]) -> str:
    """The summary as text for the terminal."""
    si, g, pp = s["sampling_interval_s"], s["gear"], s["preprocessing"]
    lines = [
        f"File          {s['file']}",
        f"sha256        {s['sha256']}",
        f"Rows          {s['rows']}",
        f"Duration      {s['time']['duration']:.2f} s  "
        f"(time {s['time']['start']:.3f} to {s['time']['end']:.3f} s)",
        f"Sampling      interval min {_interval(si['min'])}, median {_interval(si['median'])}, "
        f"max {_interval(si['max'])}"
        + (f"; {100 * si['fraction_outside']:.1f} % outside "
           f"{si['thesis_range'][0]:g}-{si['thesis_range'][1]:g} s" if si.get("thesis_range")
           else f" ({1.0 / si['median']:.4g} Hz)"),
        (f"Gear          {g['value']} (from {g['source']}); vehicle {g['vehicle']}: "
         f"i_t = {g['i_t']:g}, i_f = {g['i_f']:g}, lumped ratio i = i_t i_f = "
         f"{g['lumped_ratio']:.2f}" if s.get("plant", "truck") == "truck" else
         f"Plant         {s['plant']} {g['vehicle']}: ratio i = {g['lumped_ratio']:g}"),
    ]
    labels = _LABELS if s.get("plant", "truck") == "truck" else {**_LABELS, **_BENCH_LABELS}
    logged = []
    if g["logged_ratio_engine_transmission"] is not None:
        logged.append(f"engine/transmission {g['logged_ratio_engine_transmission']:.2f}")
    if g["logged_ratio_transmission_wheel"] is not None:
        logged.append(f"transmission/wheel {g['logged_ratio_transmission_wheel']:.2f}")
    if logged:
        lines.append(f"              logged speed ratios (median): {', '.join(logged)}")
    lines.append("Signals                    min         max        mean  unit    "
                 "from column (unit)")
    for sig, v in s["signals"].items():
        label = labels.get(sig, sig.replace("_", " "))
        src = (v["column"] if sig == "u" or not v["logged_unit"]
               else f"{v['column']!r} ({v['logged_unit']})")
        lines.append(f"  {label:<20} {v['min']:>10.3f}  {v['max']:>10.3f}  {v['mean']:>10.3f}  "
                     f"{v['unit']:<6}  {src}")
    if s.get("recording"):
        lines.append("Recording     (each signal on its own clock; engine-speed intervals above)")
        lines.extend(f"  {x}" for x in s["recording"] if x)
    if s["warnings"]:
        lines.append("Warnings")
        lines.extend(f"  - {w}" for w in s["warnings"])
    else:
        lines.append("Warnings      none")
    lines.append("Preprocessing")
    lines.append(f"  resample    linear interpolation onto a {pp['rate_hz']:g} Hz grid "
                 f"(dt {pp['dt_s']:g} s): {pp['samples']} uniform samples, "
                 f"{pp['grid_start']:.3f} to {pp['grid_end']:.3f} s")
    if pp.get("cog_timing"):
        lines.append(f"  cog timing  {pp['cog_timing']}")
    if pp["filter_hz"] is None:
        lines.append("  filter      none")
    else:
        lines.append(f"  filter      {pp['filter_hz']:g} Hz {pp['filter']}")
    timing = s.get("sensor_timing")
    if timing:
        lines.append("Sensors       cogs per revolution the data imply")
        if "error" in timing:
            lines.append(f"  {timing['error']}")
        else:
            lines.extend(f"  {x}" for x in sensor_lines(timing))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# outputs, written atomically
# --------------------------------------------------------------------------------------
def write_parquet(path: str | os.PathLike[str], prep: Prepared) -> None:
    """Save preprocessed data: columns time, engine_speed, transmission_speed, wheel_speed, u.

    Units are s, rad/s and Nm; the file's metadata records the source log, its
    SHA-256, the gear, the grid rate and the filter cutoff.
    """
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({
        "time": prep.t, "engine_speed": prep.y[:, 0], "transmission_speed": prep.y[:, 1],
        "wheel_speed": prep.y[:, 2], "u": prep.u,
    })
    meta = {"source": prep.source, "sha256": prep.sha256, "gear": prep.gear,
            "rate_hz": prep.rate_hz, "filter_hz": prep.filter_hz,
            "units": {"time": "s", "engine_speed": "rad/s", "transmission_speed": "rad/s",
                      "wheel_speed": "rad/s", "u": "Nm"}}
    table = table.replace_schema_metadata({b"drvid": json.dumps(meta).encode()})
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def write_yaml(path: str | os.PathLike[str], data: dict[str, Any]) -> None:
    """Write ``data`` as YAML, atomically."""
    import yaml

    text = yaml.safe_dump(data, sort_keys=False)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def _zoom_window(prep: Prepared) -> tuple[float, float]:
    """A few seconds around the fastest change of the filtered engine speed."""
    t = prep.t
    if t[-1] - t[0] <= ZOOM_SECONDS:
        return float(t[0]), float(t[-1])
    rate = np.abs(np.gradient(prep.y[:, 0], t))
    edge = min(len(t) // 4, int(prep.rate_hz))  # filter edge effects are not interesting
    centre = t[edge + int(np.argmax(rate[edge:len(t) - edge]))] if len(t) > 2 * edge else t[0]
    t0 = min(max(t[0], centre - ZOOM_SECONDS / 2), t[-1] - ZOOM_SECONDS)
    return float(t0), float(t0 + ZOOM_SECONDS)


def write_plot(path: str | os.PathLike[str], log: Log, prep: Prepared) -> None:
    """PNG like thesis fig. 3.4: raw samples, linear interpolation, filtered; per signal.

    Left column: the whole log; right column: a few seconds around the fastest
    change of the engine speed, where the three curves can be told apart.
    """
    from driveline_id.plotting import pyplot

    plt = pyplot()
    raw = np.column_stack([log.engine_speed, log.transmission_speed, log.wheel_speed, log.u])
    t_lin, lin = resample(log.time, raw, prep.rate_hz)
    filt = np.column_stack([prep.y, prep.u])
    names = [*SPEEDS, "u"]
    units = ["rad/s"] * 3 + ["Nm"]
    z0, z1 = _zoom_window(prep)
    # the overview need not draw every sample of a long log
    stride = max(1, len(prep) // 20000)
    raw_stride = max(1, len(log) // 20000)

    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex="col",
                             gridspec_kw={"width_ratios": [2, 1]})
    for k, (name, unit) in enumerate(zip(names, units, strict=True)):
        ax, axz = axes[k]
        ax.plot(log.time[::raw_stride], raw[::raw_stride, k], ".", ms=2, color="0.5",
                label="samples")
        ax.plot(prep.t[::stride], filt[::stride, k], "-", lw=1, color="C0",
                label=_filter_label(prep))
        ax.axvspan(z0, z1, color="C1", alpha=0.15, lw=0)
        ax.set_ylabel(f"{_LABELS[name]} [{unit}]")
        zs = (log.time >= z0) & (log.time <= z1)
        zl = (t_lin >= z0) & (t_lin <= z1)
        zf = (prep.t >= z0) & (prep.t <= z1)
        axz.plot(log.time[zs], raw[zs, k], "o", ms=3, color="0.3", label="samples")
        axz.plot(t_lin[zl], lin[zl, k], ":", lw=1.2, color="k", label="linear interpolation")
        axz.plot(prep.t[zf], filt[zf, k], "-", lw=1.5, color="C0", label=_filter_label(prep))
        axz.grid(alpha=0.3)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(f"{Path(log.path).name}: gear {log.gear}, whole log")
    axes[0, 1].set_title(f"zoom {z0:.1f}-{z1:.1f} s")
    axes[0, 1].legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.tight_layout()
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    finally:
        plt.close(fig)


def _filter_label(prep: Prepared) -> str:
    return "resampled" if prep.filter_hz is None else f"filtered {prep.filter_hz:g} Hz"


# --------------------------------------------------------------------------------------
# command
# --------------------------------------------------------------------------------------
_EPILOG = """\b
Example:
  drvid inspect trial1.csv
  drvid inspect trial1.csv --gear 1 --plot trial1.png --write trial1_prepared.parquet
  drvid inspect log_rpm.csv --columns columns.yaml   # columns.yaml:
                                                     #   engine_speed: {column: n_eng, unit: rpm}
"""


@click.command("inspect", epilog=_EPILOG)
@click.argument("log_file", metavar="LOG", type=click.Path())
@gear_option
@vehicle_option
@columns_option
@click.option("--rate", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Rate of the uniform grid [Hz] [default: 100 for a truck; for a bench "
                   "the log's median logging rate].")
@click.option("--filter-hz", type=click.FloatRange(min=0), default=None,
              help="Cutoff of the zero-phase low-pass filter [Hz]; 0 = no filter [default: "
                   "6 for a truck; for a bench 5 x the shaft resonance, at most 0.8 x "
                   "Nyquist].")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE.png",
              help="Write a PNG: raw samples, linear interpolation and filtered signal.")
@click.option("--write", "write_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE.parquet",
              help="Write the preprocessed data (time, engine_speed, transmission_speed, "
                   "wheel_speed, u; s, rad/s, Nm) as Parquet.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE.yaml", help="Write the summary as YAML (machine-readable).")
@click.option("--no-cog-correction", "no_cog", is_flag=True,
              help="Take speed time stamps as logged (as drvid fit --no-cog-correction).")
@click.option("--no-sensor-check", "no_sensor_check", is_flag=True,
              help="Skip the estimate of the speed sensors' cogs (a fit of a few seconds).")
@recording_options
@verbosity_options
@handle_errors
def inspect(log_file: str, gear: int | None, vehicle: str | None, columns_file: str | None,
            rate: float | None, filter_hz: float | None, plot_file: str | None,
            write_file: str | None, out_file: str | None, no_cog: bool,
            no_sensor_check: bool, j1939: bool, dbc: str | None, quiet: bool) -> None:
    """Check a log before fitting: rows, sampling, gear, signal ranges, preprocessing.

    Reads LOG (CSV with a header row, or Parquet), validates it as `drvid fit`
    does, and prints what was found and what preprocessing will do. Bad input
    stops with one message naming the file, column and row. It also estimates
    the cogs per revolution of the three speed sensors from the first minute of
    the log (Model 1 with the sensor filter, read through cog-wheel sensors) and
    warns where they disagree with the vehicle config's sensors: section.
    """
    say = speaker(quiet)
    protect_outputs([("--write", write_file), ("--plot", plot_file), ("--out", out_file)],
                    [log_file, columns_file, vehicle_file(vehicle), dbc])
    veh = load_vehicle(vehicle)
    columns = (read_column_map(columns_file, veh.extra_units, not veh.is_truck)
               if columns_file else veh.columns)
    log = read_log(log_file, vehicle=veh, columns=columns, gear=gear,
                   recording=RecordingOptions(dbc, j1939))
    rate = rate or rates.grid_rate(veh, log.time)
    filter_hz = rates.filter_cutoff(veh, rate) if filter_hz is None else filter_hz
    if not veh.is_truck and not veh.sensor_cogs:
        no_sensor_check = True         # encoders: no cog delay to estimate
    check_grid(log.path, log.duration, rate)
    # the data as fit prepares them: each speed sample moved back by its sensor's cog
    # interval (the config's counts; below, the counts the data imply where they tell)
    cogs = None if no_cog else ({k: float(v) for k, v in veh.sensor_cogs.items()} or None)
    prep = preprocess(log, rate_hz=rate, filter_hz=filter_hz or None, cogs=cogs)
    gear_source = ("--gear" if gear is not None else log.sources.get("gear")
                   or f"column {columns['gear'].column!r}")
    summary = summarize(log, prep, veh, columns, gear_source)
    if not no_sensor_check:
        say("estimating the speed sensors' cogs from the log (a few seconds; "
                   "--no-sensor-check skips it) ...", err=True)
        summary["sensor_timing"] = check_sensor_timing(log, veh, rate, filter_hz or None)
        summary["warnings"] += [
            f"the data imply {e['estimated_cogs']:.4g} cogs per revolution for the "
            f"{sig.replace('_', ' ')} sensor, the vehicle config says {e['config_cogs']}: "
            f"fit with cog_wheel_averaging (the default model) or state the sensor in the "
            f"config" for sig, e in summary["sensor_timing"].items()
            if isinstance(e, dict) and e.get("disagrees_with_config")]
        implied = {sig: float(e["estimated_cogs"]) for sig, e in summary["sensor_timing"].items()
                   if isinstance(e, dict) and is_determined(e)}
        if cogs is not None and implied:
            cogs = {**cogs, **implied}
            prep = preprocess(log, rate_hz=rate, filter_hz=filter_hz or None, cogs=cogs)
    summary["preprocessing"]["cog_timing"] = (
        "none (the config states no cog-wheel sensors)" if cogs is None and not veh.sensor_cogs
        else "none (--no-cog-correction)" if cogs is None else
        "each speed sample moved back by its sensor's cog interval: " + ", ".join(
            f"{k.replace('_speed', '')} {v:.4g} cogs" for k, v in cogs.items()))
    say(format_summary(summary))
    # every check has passed: only now write files
    if write_file:
        write_parquet(write_file, prep)
        say(f"wrote {write_file} ({len(prep)} samples at {prep.rate_hz:g} Hz)")
    if plot_file:
        write_plot(plot_file, log, prep)
        say(f"wrote {plot_file}")
    if out_file:
        write_yaml(out_file, _plain(summary))
        say(f"wrote {out_file}")


def _plain(obj: Any) -> Any:
    """Round floats to 10 significant digits so the YAML stays readable."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, float) and math.isfinite(obj):
        return float(f"{obj:.10g}")
    return obj
