"""``drvid inspect``: check a log before fitting it."""

from __future__ import annotations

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
from driveline_id.atomic import atomic_write
from driveline_id.inspection import (  # noqa: F401  (names this module has always offered)
    RATIO_TOLERANCE,
    THESIS_DT,
    ZOOM_SECONDS,
    inspect_log,
    summarize,
)
from driveline_id.inspection import median_ratio as _median_ratio  # noqa: F401
from driveline_id.inspection import zoom_window as _zoom_window
from driveline_id.logs import SPEEDS, Log, RecordingOptions, read_column_map, read_log
from driveline_id.preprocess import Prepared, resample
from driveline_id.sensors import sensor_lines
from driveline_id.vehicle import load_vehicle
from driveline_id.yamlio import yaml_ready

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
# summary (computed in driveline_id.inspection)
# --------------------------------------------------------------------------------------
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
    gear_source = ("--gear" if gear is not None else log.sources.get("gear")
                   or f"column {columns['gear'].column!r}")
    summary, prep = inspect_log(log, veh, columns, gear_source, rate, filter_hz,
                                cog_correction=not no_cog, sensor_check=not no_sensor_check,
                                progress=lambda msg: say(msg, err=True))
    say(format_summary(summary))
    # every check has passed: only now write files
    if write_file:
        write_parquet(write_file, prep)
        say(f"wrote {write_file} ({len(prep)} samples at {prep.rate_hz:g} Hz)")
    if plot_file:
        write_plot(plot_file, log, prep)
        say(f"wrote {plot_file}")
    if out_file:
        write_yaml(out_file, yaml_ready(summary, digits=10))
        say(f"wrote {out_file}")
