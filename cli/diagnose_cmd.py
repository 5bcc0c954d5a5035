"""``drvid diagnose``: find the physical effect a fitted model is missing."""

from __future__ import annotations

from pathlib import Path

import click

from driveline_id.diagnose import DiagnoseOptions, account, write_report
from driveline_id.diagnose.run import diagnose_logs, final_params
from driveline_id.diagnose.setup import data_settings, default_sensors, logs_of, prepare_parts
from driveline_id.models import EFFECTS, describe_models
from driveline_id.params import ParamsFile, read_params, write_yaml_atomic

from .common import (
    columns_option,
    gear_option,
    handle_errors,
    plot_options,
    protect_outputs,
    recording_options,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)

DEFAULT_PARAMS = "params.yaml"


def _is_params(path: str) -> bool:
    return Path(path).suffix.lower() in (".yaml", ".yml")


@click.command("diagnose")
@click.argument("inputs", nargs=-1, type=click.Path(dir_okay=False), metavar="[PARAMS] [LOG]...")
@click.option("--model", "model", default=None,
              help="Fit this model first instead of reading PARAMS (all INPUTS are logs). "
                   + describe_models())
@gear_option
@vehicle_option
@columns_option
@click.option("--split", type=click.FloatRange(0.05, 0.95), default=None,
              help="Fraction of each log used for estimation; the rest validates "
                   "[default: the params file's, else 0.5].")
@click.option("--split-time", type=float, default=None, help="Split at this time [s].")
@click.option("--rate", "rate_hz", type=click.FloatRange(1.0, 10000.0), default=None,
              help="Uniform grid rate [Hz] [default: the params file's, else 100 for a "
                   "truck and the log's median logging rate for a bench].")
@click.option("--filter-hz", type=click.FloatRange(0.0, 5000.0), default=None,
              help="Zero-phase low-pass cutoff [Hz] [default: the params file's, else 6 for "
                   "a truck and 5 x the shaft resonance (at most 0.8 x Nyquist) for a "
                   "bench].")
@click.option("--discretisation", type=click.Choice(["rk4", "euler"]), default="rk4",
              show_default=True)
@click.option("--max-steps", type=click.IntRange(1, len(EFFECTS)), default=3, show_default=True,
              help="Most effects added.")
@click.option("--effects", "effects", default=None, metavar="E1,E2,...",
              help="Effects to test (comma-separated) [default: every effect the vehicle "
                   "config can build; coulomb_friction only for a bench or speeds that "
                   "cross zero].")
@click.option("--min-reduction", type=click.FloatRange(0.0, 100.0), default=10.0,
              show_default=True,
              help="Smallest validation-gap reduction [%] that counts as a finding.")
@click.option("--min-channel-reduction", type=click.FloatRange(0.0, 100.0), default=25.0,
              show_default=True,
              help="Or: smallest reduction [%] of one channel's part of the gap (with the "
                   "total shrinking too).")
@click.option("--time-limit", "time_limit", type=click.FloatRange(0.0, None), default=None,
              help="Time for testing candidates after the first fit [s] (0: none); "
                   "candidates not reached are listed as not tested [default: 480; for a "
                   "bench scaled by the estimation samples over 6000].")
@click.option("--alpha-level", type=click.FloatRange(1e-12, 0.5), default=0.01,
              show_default=True,
              help="Significance level of the test of a candidate's predictive gain.")
@click.option("--test-all-candidates", "test_all", is_flag=True,
              help="Run the test of the predictive gain for every candidate (default: only "
                   "for one whose gap shrinks by the practical floor; the others are "
                   "rejected either way, their p-values left empty).")
@click.option("--sensors", type=click.Choice(["estimate", "config"]), default=None,
              help="[default: estimate for a truck, config for a bench] estimate: the "
                   "speed sensors' cogs estimated before the search and "
                   "free in every model where the data determine them; config: the "
                   "vehicle config's cogs, and cog_wheel_averaging tested like any effect.")
@click.option("--jobs", "-j", type=click.IntRange(1, 256), default=None,
              help="Candidates refitted at once, each in its own process (1: one after the "
                   "other) [default: one per core, at most the candidates of a step].")
@click.option("--one-way", is_flag=True,
              help="Fit on the estimation part and validate on the validation part only "
                   "(default: both ways).")
@click.option("--out", "out", type=click.Path(dir_okay=False), default="diagnosis.yaml",
              show_default=True, help="Diagnosis YAML (drvid.diagnosis/1) to write.")
@click.option("--out-params", "out_params", type=click.Path(dir_okay=False),
              default="diagnosis_params.yaml", show_default=True,
              help="Params file of the final model.")
@plot_options("diagnosis_report", "the plots and the self-contained HTML report "
                                  "(index.html)")
@click.option("--report-dir", "report_dir", type=click.Path(file_okay=False), default=None,
              hidden=True)
@click.option("--no-report", is_flag=True, hidden=True)
@click.option("--no-cog-correction", "no_cog", is_flag=True,
              help="Take speed time stamps as logged (as drvid fit --no-cog-correction) "
                   "[default: the params file's setting, else on].")
@verbosity_options
@recording_options
@handle_errors
def diagnose(inputs, model, gear, vehicle, columns_file, split, split_time, rate_hz, filter_hz,
             discretisation, max_steps, effects, min_reduction, min_channel_reduction,
             time_limit, alpha_level, test_all, sensors, jobs, one_way, out, out_params,
             plot_dir,
             no_plots, report_dir, no_report, no_cog, quiet, j1939, dbc):
    """Find the physical effect a model is missing, add it, and show the gap shrink.

    Locates where the model disagrees with the validation part of each log
    (channel, 2 s windows, operating condition), refits the model with every
    effect it lacks (transmission_sensor_lag, propeller_shaft_flexibility,
    clutch_flexibility, clutch_nonlinearity, drive_shaft_backlash,
    quadratic_air_drag) on each part of every log, validates it on the other
    part, keeps the best one that is significant and worthwhile, and repeats.
    Significant: the one-step predictions of the readings at the logging
    instants gain log-likelihood (one-sided t-test over 2 s windows, p <
    --alpha-level). Worthwhile: the validation gap (cost (3.2) per sample)
    shrinks by at least --min-reduction % in total or --min-channel-reduction
    % on one channel; this is checked first, and the test is run only for a
    candidate that passes it (--test-all-candidates: for all). A log with
    nothing missing gives no finding. The speed
    sensors' cogs are estimated first and reported (--sensors estimate); every
    model of the search then carries the cog-wheel reading model with the cogs
    these data determine free, so a vehicle config with other sensors than the
    logs' does not decide the findings.

    Without INPUTS it reads params.yaml and the logs and split recorded there;
    with --model it fits that model to the LOGs first.

    \b
    Examples:
      drvid diagnose                                # params.yaml and its logs
      drvid diagnose params.yaml trial2.csv         # another log for the same truck
      drvid diagnose --model model1 trial1.csv      # fit Model 1 first
      drvid diagnose --model model1 t1.csv --gear 12 --max-steps 2 --out diag.yaml
      drvid diagnose --jobs 1                       # one candidate after the other
      drvid diagnose --model model1 data/bench1.csv --vehicle bench_two_mass
    """
    inputs = list(inputs)
    # the earlier names of --plot-dir and --no-plots still work
    report_dir = report_dir or plot_dir
    no_report = no_report or no_plots
    protect_outputs([("--out", out), ("--out-params", out_params)],
                    [*inputs, DEFAULT_PARAMS if not inputs and model is None else None,
                     columns_file, vehicle_file(vehicle), dbc])
    logs, start_model, pf = _start(inputs, model, quiet)
    settings, veh = data_settings(
        start_model, pf, gear=gear, vehicle=vehicle, split=split, split_time=split_time,
        rate_hz=rate_hz, filter_hz=filter_hz, discretisation=discretisation,
        columns=columns_file, dbc=dbc, j1939=j1939, cog_correction=False if no_cog else None)
    prepared = prepare_parts(logs, settings, veh, "use --split below 1 or --split-time")
    progress = None if quiet else (lambda msg: click.echo(msg, err=True))
    opts = DiagnoseOptions(max_steps=max_steps, candidates=_effects(effects),
                           discretisation=discretisation,
                           min_reduction_percent=min_reduction,
                           min_channel_reduction_percent=min_channel_reduction,
                           alpha_level=alpha_level,
                           time_budget_s=480.0 if time_limit is None else time_limit,
                           scale_time=time_limit is None,
                           filter_hz=settings.filter_hz, progress=progress,
                           sensors=sensors or default_sensors(veh),
                           cross_validate=not one_way, jobs=jobs,
                           test_below_floor=test_all)
    if not quiet:
        for lg in prepared:
            for w in lg.warnings:
                click.echo(f"warning: {w}", err=True)
    diag, doc = diagnose_logs(start_model, pf, prepared, settings, veh, opts)
    doc["params_file"] = out_params
    write_yaml_atomic(out, doc, header=f"drvid diagnose: {diag.start_model} -> "
                                       f"{diag.final_model}")
    pdoc = final_params(diag, prepared, veh, settings)
    write_yaml_atomic(out_params, pdoc, header=f"drvid diagnose: final model "
                                               f"{diag.final_model}")
    files = [] if no_report else write_report(diag, report_dir)
    if not quiet:
        click.echo(account(diag))
        click.echo(f"wrote {out}, {out_params}"
                   + (f", {Path(report_dir) / 'index.html'}" if files else ""))


def _start(inputs: list[str], model: str | None,
           quiet: bool) -> tuple[list[str], str, ParamsFile | None]:
    """The logs, the start model and the params file (None with --model or logs alone)
    that INPUTS and --model name."""
    if model is not None:
        if not inputs:
            raise click.UsageError("--model needs at least one LOG to fit")
        if any(_is_params(p) for p in inputs):
            raise click.UsageError("with --model all INPUTS are logs; drop the params file "
                                   "or --model")
        return inputs, model, None
    if inputs and not _is_params(inputs[0]):
        if not quiet:
            click.echo("no params file given: starting from model1", err=True)
        return inputs, "model1", None
    pf = read_params(inputs[0] if inputs else DEFAULT_PARAMS)
    return logs_of(pf, inputs[1:]), pf.model_name, pf


def _effects(effects: str | None) -> tuple[str, ...] | None:
    """The effects --effects names (None: the plant's rule, diagnose.candidates)."""
    if not effects:
        return None
    cands = tuple(e.strip() for e in effects.split(",") if e.strip())
    bad = [e for e in cands if e not in EFFECTS]
    if bad:
        raise click.UsageError(f"unknown effect {bad[0]!r} in --effects; known: "
                               f"{', '.join(EFFECTS)}")
    return cands
