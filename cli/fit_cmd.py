"""``drvid fit``: estimate driveline parameters from logs."""

from __future__ import annotations

import click

from driveline_id.api.fitting import fit_settings
from driveline_id.api.options import resolve_fit_options
from driveline_id.estimate import stderr_progress
from driveline_id.models import describe_models
from driveline_id.params import entry_value
from driveline_id.pipeline import (
    DEFAULT_MODEL,
)
from driveline_id.sensors import sensor_lines

from .common import (
    columns_option,
    estimation_options,
    gear_option,
    handle_errors,
    protect_outputs,
    recording_options,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)

#: default of --max-time [s]: a 600 s log fits in 10 s, a joint fit of model3 in a minute
DEFAULT_MAX_TIME = 300.0


def _relative(value: float, std: float) -> str:
    """Relative std as a percentage, capped for print (a value at zero has none)."""
    if not value:
        return "-"
    r = 100.0 * std / abs(value)
    return ">1000%" if r > 1000 else f"{r:.1f}%"


def format_table(doc: dict) -> str:
    """A readable parameter table: name, value +- std, unit, relative std, flag."""
    w = max(10, *(len(n) for n in doc["parameters"]))
    lines = []
    if doc.get("physical"):
        lines.append(f"lumped parameters of gear {doc['gear']} (the first log's); the "
                     f"gear-independent physical set below holds for every gear")
    lines += [f"{'parameter':<{w}} {'value':>14} {'std':>12} {'rel':>8}  {'unit':<10} note",
              "-" * (59 + w)]
    for name, e in doc["parameters"].items():
        v, s = entry_value(e), e.get("std", 0.0)
        rel = _relative(v, s) if not e.get("fixed") else ""
        note = "fixed" if e.get("fixed") else e.get("flag", "")
        sd = f"{s:12.4g}" if not e.get("fixed") else ""
        lines.append(f"{name:<{w}} {v:14.6g} {sd:>12} {rel:>8}  {e['unit']:<10} {note}")
    for name, e in (doc.get("physical") or {}).items():
        v, s = entry_value(e), e["std"]
        note = "gear-independent" + (f"; {e['flag']}" if e.get("flag") else "")
        lines.append(f"{name:<{w}} {v:14.6g} {s:12.4g} {_relative(v, s):>8}  "
                     f"{e['unit']:<10} {note}")
    trials = doc.get("trials") or [{"file": doc["data"]["files"][0], "load": doc["load"],
                                    "road_slope_percent": doc.get("road_slope_percent"),
                                    "fit": doc["fit"], "gear": doc["gear"]}]
    lines.append("")
    truck = "plant" not in doc
    names = (("engine", "transmission", "wheel") if truck
             else ("motor", "shaft input", "load"))
    for tr in trials:
        ld = tr["load"]
        where = f"gear {tr['gear']}" if truck else doc["plant"]["kind"]
        slope = (f", road slope {tr['road_slope_percent']:.2f} %" if truck else "")
        # a bench's load is a small torque: significant digits, not tenths of N m
        fmt = ".1f" if truck else ".4g"
        lines.append(f"{tr['file']} ({where}): load {entry_value(ld):{fmt}} +- "
                     f"{ld['std']:{fmt}} Nm{slope}")
        for part in ("estimation", "validation"):
            f = tr["fit"].get(part)
            if f:
                fp = f["nrmse_fit_percent"]
                figs = "  ".join(f"{n} {fp[k]:5.1f}" for n, k in zip(
                    names, ("engine_speed", "transmission_speed", "wheel_speed"), strict=True)
                    if truck or fp[k] == fp[k])      # a bench may lack a channel (NaN)
                lines.append(f"  {part:<10} fit %: {figs}   cost/sample "
                             f"{f['cost_per_sample']:.4g}")
    if not truck:
        d = doc["data"]
        lines.append(f"data: {d['resample_hz']:g} Hz grid, "
                     + (f"{d['filter_hz']:g} Hz filter" if d.get("filter_hz") else "no filter")
                     + f"; input in {doc['plant']['input_unit']} x "
                       f"{doc['plant']['torque_scale']:g} {doc['plant']['torque_scale_unit']}")
    s = doc["solver"]
    lines.append(f"solver: {s['status']}, {s['iterations']} iterations, "
                 f"{s['wall_s']:.2f} s ({s['discretisation']}, {s['substeps']} sub-steps)")
    if doc.get("flagged"):
        lines.append("flagged (relative std > 20 %, weakly identifiable, thesis 3.4.5): "
                     + ", ".join(doc["flagged"]))
    if doc.get("sensors"):
        lines.append("sensor timing the data imply (cog_wheel_averaging):")
        lines += ["  " + x for x in sensor_lines(doc["sensors"])]
    return "\n".join(lines)


def _selection(text: str | None) -> tuple[int, ...] | None:
    from driveline_id.segments import parse_selection

    if text is None:
        return None
    try:
        return parse_selection(text)
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a list of segment numbers like 1,3-4",
                                 param_hint="--segments") from None


@click.command("fit")
@click.argument("logs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--model", "model", default=None,
              help="Model and effects, e.g. model1, model2, model1+drive_shaft_backlash "
                   f"[default: {DEFAULT_MODEL}; a bench config's model]. "
                   + describe_models())
@gear_option
@vehicle_option
@columns_option
@estimation_options
@click.option("--max-time", "max_time", type=click.FloatRange(0.0, None),
              default=DEFAULT_MAX_TIME, show_default=True,
              help="Stop the solver after this many seconds [s] (0: no limit).")
@click.option("--max-duration", "max_duration", type=click.FloatRange(5.0, None), default=None,
              metavar="S", help="Fit only the first S seconds of each log (a long log that "
                                "would not fit into memory).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default="params.yaml",
              show_default=True, help="Params file to write.")
@recording_options
@click.option("--segments", "segments", default=None, metavar="1,3-4",
              help="Of a whole drive, fit only these usable stretches (numbered as `drvid "
                   "segments` lists them) [default: all].")
@verbosity_options
@handle_errors
def fit(logs, model, gear, vehicle, columns_file, discretisation, substeps, split, split_time,
        rate_hz, filter_hz, fix, free, init, max_iter, no_cog, max_time, max_duration, out,
        j1939, dbc, segments, quiet):
    """Estimate the parameters of a driveline model from one or more LOGS.

    Multiple shooting on the thesis's cost (3.2) with CasADi and IPOPT. Several
    logs are fitted together: same-gear logs share all parameters, logs of
    different gears share the gear-independent physical ones; each log keeps its
    own initial state and load (road slope).

    The default model reads the speeds through cog-wheel sensors whose cogs per
    revolution are estimated (cog_wheel_averaging): the table reports the counts
    the data imply, and a warning says when they disagree with the vehicle
    config's.

    \b
    Examples:
      drvid fit data/trial1.csv
      drvid fit trial1.csv --model model2 --out model2.yaml
      drvid fit trial2.csv trial3.csv --gear 5
      drvid fit t1.csv --model model1+transmission_sensor_lag --init params.yaml
      drvid fit long_drive.csv --max-duration 600 --max-time 120
      drvid fit data/j1939_gear1.mf4 --j1939       # a raw J1939 CAN recording
      drvid fit data/bench1.csv --vehicle bench_two_mass   # a two-inertia bench
    """
    protect_outputs([("--out", out)], [*logs, init, columns_file, vehicle_file(vehicle), dbc])
    resolved = resolve_fit_options(
        model=model, gear=gear, vehicle=vehicle, fix=fix, init=init, rate_hz=rate_hz,
        filter_hz=filter_hz, no_cog=no_cog, discretisation=discretisation, substeps=substeps,
        split=split, split_time=split_time, free=tuple(free), columns=columns_file,
        max_iter=max_iter, max_duration=max_duration, max_time=max_time or None, dbc=dbc,
        j1939=j1939, segments=_selection(segments))
    settings, init_notes, init_gear = resolved.settings, resolved.notes, resolved.init_gear
    model = settings.model
    progress = None if quiet else stderr_progress(2.0)
    if not quiet:
        for note in init_notes:
            click.echo(f"warning: {note}", err=True)
        click.echo(f"fitting {model} to {len(logs)} log(s) ...", err=True)
    result = fit_settings(list(logs), settings, progress)
    prepared = result.logs
    if init and not quiet:
        gears = sorted({lg.gear for lg in prepared})
        if init_gear is not None and gears != [init_gear] and gear is None:
            click.echo(f"warning: --init {init} is a fit in gear {init_gear}, the log(s) "
                       f"in gear {', '.join(map(str, gears))}: the gear-dependent values "
                       f"(J1, b1) started from the other gear's", err=True)
    doc = result.document
    result.to_yaml(out)
    if not quiet:
        for lg in prepared:
            for w in lg.warnings:
                click.echo(f"warning: {w}", err=True)
        for signal, e in (doc.get("sensors") or {}).items():
            if e.get("disagrees_with_config"):
                click.echo(f"warning: the data imply {e['estimated_cogs']:.4g} cogs for the "
                           f"{signal.replace('_', ' ')} sensor, the vehicle config says "
                           f"{e['config_cogs']} (state the logs' sensors in the config's "
                           f"sensors: section)", err=True)
        click.echo(format_table(doc))
        click.echo(f"wrote {out}")
