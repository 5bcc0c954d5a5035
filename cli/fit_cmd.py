"""``drvid fit``: estimate driveline parameters from logs."""

from __future__ import annotations

import click

from driveline_id.errors import UsageError
from driveline_id.estimate import stderr_progress
from driveline_id.models import build_model, describe_models
from driveline_id.params import check_parameter_values, read_params, write_yaml_atomic
from driveline_id.pipeline import (
    DEFAULT_MODEL,
    Settings,
    params_document,
    parse_assignments,
    run_fit,
)
from driveline_id.sensors import sensor_lines

from .common import (
    columns_option,
    gear_option,
    handle_errors,
    protect_outputs,
    recording_options,
    vehicle_file,
    vehicle_option,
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
        v, s = e["value"], e.get("std", 0.0)
        rel = _relative(v, s) if not e.get("fixed") else ""
        note = "fixed" if e.get("fixed") else e.get("flag", "")
        sd = f"{s:12.4g}" if not e.get("fixed") else ""
        lines.append(f"{name:<{w}} {v:14.6g} {sd:>12} {rel:>8}  {e['unit']:<10} {note}")
    for name, e in (doc.get("physical") or {}).items():
        v, s = e["value"], e["std"]
        note = "gear-independent" + (f"; {e['flag']}" if e.get("flag") else "")
        lines.append(f"{name:<{w}} {v:14.6g} {s:12.4g} {_relative(v, s):>8}  "
                     f"{e['unit']:<10} {note}")
    trials = doc.get("trials") or [{"file": doc["data"]["files"][0], "load": doc["load"],
                                    "road_slope_percent": doc["road_slope_percent"],
                                    "fit": doc["fit"], "gear": doc["gear"]}]
    lines.append("")
    for tr in trials:
        ld = tr["load"]
        lines.append(f"{tr['file']} (gear {tr['gear']}): load {ld['value']:.1f} +- "
                     f"{ld['std']:.1f} Nm, road slope {tr['road_slope_percent']:.2f} %")
        for part in ("estimation", "validation"):
            f = tr["fit"].get(part)
            if f:
                fp = f["nrmse_fit_percent"]
                lines.append(f"  {part:<10} fit %: engine {fp['engine_speed']:5.1f}  "
                             f"transmission {fp['transmission_speed']:5.1f}  wheel "
                             f"{fp['wheel_speed']:5.1f}   cost/sample {f['cost_per_sample']:.4g}")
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
@click.option("--model", "model", default=DEFAULT_MODEL, show_default=True,
              help="Model and effects, e.g. model1, model2, model1+drive_shaft_backlash. "
                   + describe_models())
@gear_option
@vehicle_option
@columns_option
@click.option("--discretisation", type=click.Choice(["rk4", "euler"]), default="rk4",
              show_default=True, help="Integration scheme of the shooting intervals.")
@click.option("--substeps", type=click.IntRange(1, 1000), default=None,
              help="Integration sub-steps per grid interval [default: enough for stability].")
@click.option("--split", type=click.FloatRange(0.05, 1.0), default=0.5, show_default=True,
              help="Fraction of each log used for estimation; the rest validates (1 = all).")
@click.option("--split-time", type=float, default=None,
              help="Split at this time [s] instead of a fraction.")
@click.option("--rate", "rate_hz", type=click.FloatRange(1.0, 10000.0), default=100.0,
              show_default=True, help="Uniform grid rate [Hz] (the thesis used 1000 with Euler).")
@click.option("--filter-hz", type=click.FloatRange(0.0, 1000.0), default=6.0,
              show_default=True, help="Zero-phase low-pass cutoff [Hz]; 0 = no filter.")
@click.option("--fix", "fix", multiple=True, metavar="NAME=VALUE",
              help="Fix a parameter (repeatable), e.g. --fix b1=0.43.")
@click.option("--free", "free", multiple=True, metavar="NAME",
              help="Estimate a parameter that is fixed by default (e.g. k_c for model2).")
@click.option("--init", "init", type=click.Path(dir_okay=False), default=None,
              help="Start from the values in a params file (e.g. a simpler model's fit).")
@click.option("--max-iter", type=click.IntRange(1, 10000), default=200, show_default=True)
@click.option("--max-time", "max_time", type=click.FloatRange(0.0, None),
              default=DEFAULT_MAX_TIME, show_default=True,
              help="Stop the solver after this many seconds [s] (0: no limit).")
@click.option("--max-duration", "max_duration", type=click.FloatRange(5.0, None), default=None,
              metavar="S", help="Fit only the first S seconds of each log (a long log that "
                                "would not fit into memory).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default="params.yaml",
              show_default=True, help="Params file to write.")
@click.option("--no-cog-correction", "no_cog", is_flag=True,
              help="Take speed time stamps as logged instead of moving each sample back by "
                   "the cog-wheel sensor's mean delay (vehicle config 'sensors').")
@recording_options
@click.option("--segments", "segments", default=None, metavar="1,3-4",
              help="Of a whole drive, fit only these usable stretches (numbered as `drvid "
                   "segments` lists them) [default: all].")
@click.option("--quiet", is_flag=True, help="Print nothing but errors.")
@handle_errors
def fit(logs, model, gear, vehicle, columns_file, discretisation, substeps, split, split_time,
        rate_hz, filter_hz, fix, free, init, max_iter, max_time, max_duration, out, no_cog,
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
    """
    protect_outputs([("--out", out)], [*logs, init, columns_file, vehicle_file(vehicle), dbc])
    target = build_model(model, gear=gear or 1, vehicle=vehicle)
    fixed = parse_assignments(fix, "--fix")
    unknown = [n for n in fixed if n not in target.param_names and n not in _SPLIT_NAMES]
    if unknown:
        raise UsageError(f"--fix {unknown[0]}: {target.name} has no parameter {unknown[0]!r} "
                         f"(it has {', '.join(target.param_names)})")
    check_parameter_values(fixed, target, "--fix", error=UsageError)
    init_values, init_notes, init_gear = (_init_values(init, target, gear) if init
                                          else ({}, [], None))
    settings = Settings(model=model, gear=gear, vehicle=vehicle, discretisation=discretisation,
                        substeps=substeps, split=split, split_time=split_time, rate_hz=rate_hz,
                        filter_hz=filter_hz or None, fix=fixed,
                        free=tuple(free), init=init_values, columns=columns_file,
                        max_iter=max_iter, cog_correction=not no_cog,
                        max_duration=max_duration, max_time=max_time or None,
                        dbc=dbc, j1939=j1939, segments=_selection(segments))
    progress = None if quiet else stderr_progress(2.0)
    if not quiet:
        for note in init_notes:
            click.echo(f"warning: {note}", err=True)
        click.echo(f"fitting {model} to {len(logs)} log(s) ...", err=True)
    res, prepared, vals, veh = run_fit(list(logs), settings, progress)
    if init and not quiet:
        gears = sorted({lg.gear for lg in prepared})
        if init_gear is not None and gears != [init_gear] and gear is None:
            click.echo(f"warning: --init {init} is a fit in gear {init_gear}, the log(s) "
                       f"in gear {', '.join(map(str, gears))}: the gear-dependent values "
                       f"(J1, b1) started from the other gear's", err=True)
    doc = params_document(res, prepared, vals, veh, settings)
    write_yaml_atomic(out, doc, header=f"drvid fit: {res.model_name} on "
                                       f"{', '.join(str(p) for p in logs)}")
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


#: parameters that mean the same in Model 1 and in the clutch models (effects)
_SHARED_ACROSS_FAMILIES = ("alpha", "alpha_b", "c_w")
#: gear-independent parameters of a joint fit over gears (--fix J_in=...)
_SPLIT_NAMES = ("J_in", "J_out", "J_t1", "b_in", "b_out", "b_t1")


def _init_values(path: str, target, gear: int | None
                 ) -> tuple[dict[str, float], list[str], int]:
    """Starting values from an ``--init`` params file, only those of the ``target`` model.

    Returns the values, warnings (another model, another gear) that name the
    file, and the file's gear.
    """
    pf = read_params(path)
    # J1, J2, b1, b2 mean other inertias in Model 1 than in the clutch models 2 and 3: across
    # the families only the effects' parameters carry over
    source = build_model(pf.model_name, i_t=pf.ratios["i_t"], i_f=pf.ratios["i_f"])
    same_family = source.structure["clutch"] == target.structure["clutch"]
    usable = set(target.param_names) if same_family else set(_SHARED_ACROSS_FAMILIES)
    values = {k: v for k, v in pf.values.items() if k != "l" and k in usable}
    dropped = sorted(k for k in pf.values if k != "l" and k not in values)
    notes = []
    if pf.model_name != target.name or dropped:
        used = ", ".join(sorted(values)) or "none"
        notes.append(f"--init {path} is a fit of {pf.model_name}, not of {target.name}: "
                     f"starting values taken for {used}"
                     + (f"; ignored {', '.join(dropped)}" if dropped else ""))
    if gear is not None and pf.gear != gear:
        notes.append(f"--init {path} is a fit in gear {pf.gear}, not gear {gear}: the "
                     f"gear-dependent values (J1, b1) start from gear {pf.gear}'s")
    return values, notes, pf.gear

