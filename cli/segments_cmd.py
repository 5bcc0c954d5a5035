"""``drvid segments``: the stretches of a whole drive that a fit can use."""

from __future__ import annotations

import click

from cli.common import (
    columns_option,
    handle_errors,
    protect_outputs,
    recording_options,
    speaker,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)


@click.command("segments")
@click.argument("log_file", metavar="LOG", type=click.Path())
@vehicle_option
@columns_option
@recording_options
@click.option("--min-duration", type=click.FloatRange(2.0, None), default=10.0,
              show_default=True, metavar="S", help="Shortest stretch kept [s].")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE.png", help="Write a PNG: speeds, gear and the usable stretches.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE.yaml", help="Write the table as YAML.")
@verbosity_options
@handle_errors
def segments(log_file: str, vehicle: str | None, columns_file: str | None, j1939: bool,
             dbc: str | None, min_duration: float, plot_file: str | None,
             out_file: str | None, quiet: bool) -> None:
    """List the stretches of a whole drive usable for identification.

    A stretch is usable in one gear, with the clutch closed, the vehicle
    moving, and enough torque excitation (score: RMS of u = M_m - M_fr:m in
    0.1-6 Hz, at least 1 % of the vehicle's u_max). Each dropped stretch says
    why. `drvid fit LOG` on a drive whose gear changes fits the usable
    stretches together (same gear: all parameters shared; different gears:
    the physical set).

    \b
    Examples:
      drvid segments data/drive_j1939.mf4 --j1939
      drvid segments drive.csv --plot segments.png
    """
    from driveline_id.atomic import atomic_write_text
    from driveline_id.drive import read_drive
    from driveline_id.logs import RecordingOptions, _complete_columns, read_column_map
    from driveline_id.segments import find_segments, segment_table
    from driveline_id.vehicle import load_vehicle

    say = speaker(quiet)
    protect_outputs([("--plot", plot_file), ("--out", out_file)],
                    [log_file, columns_file, vehicle_file(vehicle), dbc])
    veh = load_vehicle(vehicle)
    cmap = _complete_columns(read_column_map(columns_file) if columns_file else veh.columns,
                             "column map")
    drive = read_drive(log_file, veh, cmap, RecordingOptions(dbc, j1939))
    segs = find_segments(drive, veh, min_duration=min_duration)
    say(f"{log_file}: {drive.span[1] - drive.span[0]:.1f} s")
    say("\n".join(segment_table(segs)))
    if out_file:
        import yaml

        doc = {"schema": "drvid.segments/1", "file": log_file, "sha256": drive.sha256,
               "segments": [{"start": round(s.start, 3), "end": round(s.end, 3),
                             "gear": s.gear, "score_Nm": round(s.score, 1),
                             "usable": s.usable, "reason": s.reason,
                             "fitted": [round(s.fit_start, 3), round(s.fit_end, 3)]}
                            for s in segs]}
        atomic_write_text(out_file, yaml.safe_dump(doc, sort_keys=False))
        say(f"wrote {out_file}")
    if plot_file:
        _plot(plot_file, drive, segs)
        say(f"wrote {plot_file}")


def _plot(path: str, drive, segs) -> None:
    import io

    from driveline_id.atomic import atomic_write
    from driveline_id.plotting import pyplot

    plt = pyplot()

    fig, (ax, axg) = plt.subplots(2, 1, sharex=True, figsize=(11, 5.5),
                                  gridspec_kw={"height_ratios": [3, 1]})
    for name, label in (("engine_speed", "engine"), ("transmission_speed", "transmission"),
                        ("wheel_speed", "wheel")):
        c = drive.channels.get(name)
        if c is not None and len(c):
            ax.plot(c.time, c.value, lw=0.8, label=label)
    for s in segs:
        if s.usable:
            ax.axvspan(s.fit_start, s.fit_end, color="tab:green", alpha=0.12)
            ax.text(0.5 * (s.start + s.end), ax.get_ylim()[1] * 0.95, f"gear {s.gear}",
                    ha="center", va="top", fontsize=8)
    ax.set_ylabel("speed [rad/s]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{drive.path}: usable stretches shaded")
    g = drive.channels.get("gear")
    if g is not None and len(g):
        axg.step(g.time, g.value, where="post", color="0.3")
    axg.set_ylabel("gear [-]")
    axg.set_xlabel("time [s]")
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write(path, lambda tmp: open(tmp, "wb").write(buf.getvalue()))
