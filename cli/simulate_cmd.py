"""``drvid simulate``: a synthetic, seeded drive log and its true parameters."""

from __future__ import annotations

import math
from pathlib import Path

import click

from cli.common import (
    handle_errors,
    protect_outputs,
    speaker,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)
from driveline_id.errors import InputError, UsageError

#: longest simulated drive [s]: the 1 kHz simulation takes about 0.3 MB per second of
#: drive besides the program's 0.5 GB, so 30 min stay near 1 GB
MAX_DURATION = 1800.0
#: steepest road [%]: the steepest public roads have about 35 %; a loaded truck climbs
#: far less, and beyond it the load model (small angles, rolling resistance) is void
MAX_SLOPE = 35.0

_EPILOG = """\b
Example:
  drvid simulate --model model1+transmission_sensor_lag --gear 1 --duration 120 \\
      --seed 1 --set alpha=0.12 --out trial1.csv
  # -> trial1.csv (time, engine_speed, transmission_speed, wheel_speed [rad/s],
  #    engine_torque, friction_torque [Nm], gear) and trial1.truth.yaml
  drvid simulate --gear 5 --slope 16 --seed 3 --out uphill.parquet --truth uphill_true.yaml
  drvid simulate --gear 1 --seed 4 --out drive.mf4
  # -> drive.mf4: raw J1939 CAN frames as a CAN logger records them (EEC1, EEC3,
  #    EC1, ETC1, ETC2, CCVS1 at their own rates); fit with drvid fit drive.mf4 --j1939
  drvid simulate --gears 2,3,4,5,6 --duration 30 --seed 5 --out whole.mf4
  # -> a whole drive: idle, launch, 30 s in each gear, shifts; drvid segments whole.mf4 --j1939
"""


def parse_set(items: tuple[str, ...]) -> dict[str, float]:
    """``("alpha=0.12", "k=7e4")`` -> ``{"alpha": 0.12, "k": 70000.0}``.

    A malformed item is a usage error (exit code 2).
    """
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise click.BadParameter(f"{item!r} is not NAME=VALUE (e.g. alpha=0.12)",
                                     param_hint="--set")
        try:
            value = float(text)
        except ValueError:
            raise click.BadParameter(f"{item!r}: {text!r} is not a number",
                                     param_hint="--set") from None
        if not math.isfinite(value):
            raise click.BadParameter(f"{item!r}: the value must be finite", param_hint="--set")
        if name in out:
            raise click.BadParameter(f"parameter {name!r} set twice", param_hint="--set")
        out[name] = value
    return out


def _check_set(values: dict[str, float], model: str, gear: int, vehicle: str | None) -> None:
    """``--set`` values must be parameters of the model, in their physical range."""
    from driveline_id.models import build_model
    from driveline_id.params import check_parameter_values

    m = build_model(model, gear=gear, vehicle=vehicle)
    lumped = {k: v for k, v in values.items() if k != "l"}
    unknown = [k for k in lumped if k not in m.param_names]
    if unknown:
        raise UsageError(f"--set {unknown[0]}: {m.name} has no parameter {unknown[0]!r} (it "
                         f"has {', '.join(m.param_names)})")
    check_parameter_values(lumped, m, "--set", error=UsageError)


def default_truth_path(out: str) -> Path:
    """``trial1.csv`` -> ``trial1.truth.yaml`` (next to the log)."""
    p = Path(out)
    return p.with_name(p.stem + ".truth.yaml")


@click.command("simulate", epilog=_EPILOG)
@click.option("--model", default="model1", show_default=True, metavar="MODEL",
              help="Model that generates the data: model1, model2, model3, optionally with "
                   "+effect (e.g. model1+transmission_sensor_lag).")
@click.option("--gear", type=click.IntRange(1, 99), default=1, show_default=True,
              help="Engaged gear.")
@click.option("--slope", type=click.FloatRange(-MAX_SLOPE, MAX_SLOPE), default=0.0,
              show_default=True, metavar="PCT",
              help=f"Road slope in percent (sets the load l), at most {MAX_SLOPE:g} % "
                   f"either way.")
@click.option("--duration", type=click.FloatRange(min=0, max=MAX_DURATION, min_open=True),
              default=60.0, show_default=True, metavar="S",
              help=f"Length of the log [s], at most {MAX_DURATION:g} s.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Random seed: the same seed gives the same file.")
@click.option("--set", "set_items", multiple=True, metavar="NAME=VALUE",
              help="True value of a lumped model parameter (repeatable), e.g. --set "
                   "alpha=0.12; l=LOAD [Nm] overrides --slope.")
@click.option("--initial-speed", type=click.FloatRange(min=0, min_open=True), default=None,
              metavar="W", help="Initial wheel speed [rad/s] [default: engine at 120 rad/s].")
@click.option("--gears", "gears", default=None, metavar="G,G,...",
              help="A whole drive (with --out FILE.mf4): idle, a launch, a --duration "
                   "stretch in each of these gears, shifts with the clutch open, e.g. "
                   "--gears 2,3,4,5,6.")
@vehicle_option
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False),
              metavar="FILE.csv|FILE.parquet|FILE.mf4",
              help="Log file to write; .mf4: a raw J1939 CAN recording (MDF4).")
@click.option("--truth", "truth_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE.yaml",
              help="Truth file to write [default: the log's name with .truth.yaml].")
@verbosity_options
@handle_errors
def simulate(model: str, gear: int, slope: float, duration: float, seed: int,
             set_items: tuple[str, ...], initial_speed: float | None, gears: str | None,
             vehicle: str | None, out_file: str, truth_file: str | None, quiet: bool) -> None:
    """Write a synthetic drive log like the thesis trials, and its true parameters.

    The truck is driven with repeated accelerator steps while the driver keeps
    the speed in a band; the chosen model is simulated at 1 kHz (RK4), the speeds
    are measured by simulated cog-wheel sensors (engine 120, transmission 40,
    wheel 100 cogs) with noise, and the logger samples every 0.05-0.11 s. The
    truth file is a drvid.params/1 file (the model's true parameters, load,
    initial state) with a synthetic: section holding the seed and settings.
    """
    say = speaker(quiet)
    from driveline_id.synthetic import DriveSpec, synthesize, write_log, write_truth

    suffix = Path(out_file).suffix.lower()
    if suffix not in (".csv", ".parquet", ".mf4"):
        raise click.BadParameter(f"{out_file!r} must end in .csv, .parquet or .mf4",
                                 param_hint="--out")
    values = parse_set(set_items)
    truth_path = Path(truth_file) if truth_file else default_truth_path(out_file)
    if truth_path.resolve() == Path(out_file).resolve():
        raise click.BadParameter("the truth file must differ from the log file",
                                 param_hint="--truth")
    protect_outputs([("--out", out_file), ("--truth", str(truth_path))],
                    [vehicle_file(vehicle)])
    for path in (Path(out_file), truth_path):
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise InputError(f"cannot write {path}: directory {parent} does not exist")
    if values:
        _check_set(values, model, gear, vehicle)
    spec = DriveSpec(model=model, gear=gear, slope_percent=slope, duration=duration, seed=seed,
                     values=values or None, initial_wheel_speed=initial_speed)
    if gears is not None and suffix != ".mf4":
        raise click.BadParameter("a whole drive is written as a raw J1939 recording: "
                                 "--out FILE.mf4", param_hint="--gears")
    if suffix == ".mf4":
        from driveline_id.can_recording import record_j1939, record_whole_drive, write_can_mf4

        if gears is not None:
            try:
                seq = tuple(int(g) for g in gears.split(","))
            except ValueError:
                raise click.BadParameter(f"{gears!r} is not a list of gears like 2,3,4",
                                         param_hint="--gears") from None
            if len(seq) < 1 or any(g < 1 for g in seq):
                raise click.BadParameter(f"{gears!r}: gears are 1 or more", param_hint="--gears")
            frames, truth = record_whole_drive(seq, seed=seed, stretch=duration, model=model,
                                               values=values or None, vehicle=vehicle)
        else:
            frames, truth = record_j1939(spec, vehicle=vehicle)
        write_can_mf4(out_file, frames)
        write_truth(truth_path, truth)
        rec = truth["synthetic"]["recording"]
        what = (f"gears {gears} ({len(truth['segments'])} stretches of {duration:g} s)"
                if gears is not None else f"gear {truth['gear']}")
        say(f"wrote {out_file}: {len(frames)} raw J1939 frames over "
                   f"{frames[-1][0]:.2f} s, {what}, seed {seed}; messages "
                   + ", ".join(f"{k} {v}" for k, v in rec["messages"].items())
                   + f"; reference torque {rec['reference_torque_Nm']:g} Nm (EC1, BAM)")
        say(f"wrote {truth_path} (true parameters, load "
                   f"{truth['load']['value']:.1f} Nm)")
        return
    log, truth = synthesize(spec, vehicle=vehicle)
    write_log(out_file, log)
    write_truth(truth_path, truth)
    say(_summary(out_file, truth_path, log, truth))


def _summary(out_file: str, truth_path: Path, log, truth: dict) -> str:
    name = "+".join([truth["model"], *truth["effects"]])
    lines = [
        f"wrote {out_file}: {len(log)} rows, {log['time'].iloc[-1]:.2f} s, {name}, "
        f"gear {truth['gear']}, slope {truth['road_slope_percent']:g} %, "
        f"seed {truth['synthetic']['seed']}",
    ]
    for col, unit in (("engine_speed", "rad/s"), ("transmission_speed", "rad/s"),
                      ("wheel_speed", "rad/s"), ("engine_torque", "Nm"),
                      ("friction_torque", "Nm")):
        lines.append(f"  {col:<19} {log[col].min():10.3f} .. {log[col].max():10.3f} {unit}")
    lines.append(f"wrote {truth_path} (true parameters, load {truth['load']['value']:.1f} Nm)")
    return "\n".join(lines)
