"""``drvid validate``: simulate fitted models on held-out data, figures, residual tests, plots."""

from __future__ import annotations

import click

from driveline_id.params import read_params, write_yaml_atomic
from driveline_id.report import (
    ZOOM_SECONDS,
    plot_files,
    render_figures,
    write_html,
    write_plots,
)
from driveline_id.validate import (
    DEFAULT_LAGS,
    DEFAULT_LEVEL,
    classify_paths,
    format_table,
    run_validation,
    validation_document,
)

from .common import (
    columns_option,
    gear_option,
    handle_errors,
    plot_options,
    protect_outputs,
    vehicle_file,
    vehicle_option,
    verbosity_options,
)

#: the help text of ``drvid validate`` (``\b`` keeps click from rewrapping a paragraph)
VALIDATE_HELP = """Validate fitted models: simulate each on held-out data (output error: the
    parameters fixed, the initial state estimated there), print fit %, RMS error,
    cost (3.2) per sample and residual tests per speed, write plots.

    PATHS are params files and logs, told apart by name: .yaml/.yml is a params
    file, .csv/.tsv/.parquet/.pq a log; any other name is a params file if it
    holds a YAML mapping with a schema: key, else a log. Without a params file,
    params.yaml is used. Without a log, the models are validated on the
    validation part of the logs and split recorded in the first params file
    (data: files, split, resample and filter settings), with the fitted load.
    A log given is validated on as a whole, and its load is estimated too; it
    may be another trial of the params file's gear, or of any gear if the file
    holds the gear-independent physical: set of a fit over several gears (the
    gear-dependent J and b are then rebuilt for the log's ratio).

    Several params files are validated on the same data and compared side by
    side; validation.yaml then holds a models: list, one entry per file.

    \b
    Residual tests (like MATLAB resid), on the residuals where the noise is: the
    one-step prediction errors of the model's Kalman predictor at the logging
    instants (each reading compared with the model at the instant it
    describes, its time stamp minus its cog delay; the input as logged; a
    torque disturbance, a load disturbance and the sensor noise fitted by
    maximum likelihood), each divided by its predicted standard deviation.
    Whiteness: Ljung-Box test of the autocorrelation at lags 1..L.
    Independence: cross-correlation with the prewhitened u at lags -L..L. A
    test fails when p < --level; a model that explains the data passes at
    that rate. (The residual of the 100 Hz filtered grid is coloured whatever
    the model, so it is shown but not tested.)

    \b
    Plots in --plot-dir, TAG = params file name without suffix
    (TAG_LOGSTEM with several logs):
      TAG_speeds.png             drive-shaft torsion; engine, transmission,
                                 wheel speed measured vs simulated (fig. 3.9/3.11)
      TAG_transmission_zoom.png  --zoom seconds of the transmission speed (3.12)
      TAG_torsion.png            drive-shaft and (Models 2/3) clutch torsion
                                 (fig. 3.13/3.14)
      TAG_residuals.png          residuals over time: simulation on the grid and
                                 at the logging instants, one-step predictions
      TAG_correlation.png        auto- and cross-correlations with the bounds
      TAG_prediction.png         --horizon K: simulation and K-step prediction
    With several params files, all models in one plot:
      comparison_speeds.png      every speed over the whole data, fit % in
                                 the legend (comparison_LOGSTEM_speeds.png
                                 with several logs)
      comparison_prediction.png  the same for the K-step predictions
      comparison_transmission_zoom.png   the transmission-speed window

    \b
    Examples:
      drvid validate                              # params.yaml, its validation part
      drvid validate params.yaml trial2.csv       # another trial, all of it
      drvid validate m1.yaml m1_lag.yaml m2.yaml  # compare models side by side
      drvid validate m1.yaml m2.yaml --log trial2.csv --html report.html
      drvid validate m1.yaml m1_lag.yaml --horizon 10   # 0.1 s ahead at 100 Hz

"""


@click.command("validate", help=VALIDATE_HELP)
@click.argument("paths", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--log", "extra_logs", multiple=True, type=click.Path(dir_okay=False),
              metavar="LOG", help="A log to validate on (repeatable); same as a positional LOG.")
@click.option("--out", "out", type=click.Path(dir_okay=False), default="validation.yaml",
              show_default=True, help="Validation document to write (drvid.validation/1).")
@plot_options("validation_plots")
@click.option("--html", "html_file", type=click.Path(dir_okay=False), default=None,
              help="Also write one self-contained HTML page (figures table and plots).")
@click.option("--lags", type=click.IntRange(1, 1000), default=None,
              help=f"Largest lag L of the residual tests, in readings [default: "
                   f"{DEFAULT_LAGS} for a truck; for a bench 10 periods of the shaft "
                   f"resonance, 25-1000].")
@click.option("--level", type=click.FloatRange(1e-6, 0.5), default=DEFAULT_LEVEL,
              show_default=True, help="Significance level of each residual test.")
@click.option("--horizon", type=click.IntRange(1, 100000), default=None, metavar="K",
              help="Also predict K samples of the data grid ahead (like compare(data, sys, "
                   "K)): from the model's Kalman filter of the measured speeds, K steps "
                   "with the logged input only; fit % and plots next to the simulation's.")
@click.option("--zoom", type=click.FloatRange(0.5, 1000.0), default=ZOOM_SECONDS,
              show_default=True, help="Length [s] of the transmission-speed enlargement.")
@gear_option
@vehicle_option
@columns_option
@click.option("--no-cog-correction", "no_cog", is_flag=True,
              help="Take speed time stamps as logged (as drvid fit --no-cog-correction).")
@verbosity_options
@handle_errors
def validate(paths, extra_logs, out, plot_dir, no_plots, html_file, lags, level, horizon,
             zoom, gear, vehicle, columns_file, no_cog, quiet):
    params_paths, logs = classify_paths(list(paths))
    logs = logs + list(extra_logs)
    if not params_paths:
        params_paths = ["params.yaml"]
    protect_outputs([("--out", out), ("--html", html_file)],
                    [*params_paths, *logs, columns_file, vehicle_file(vehicle)])
    params = [read_params(p) for p in params_paths]
    result = run_validation(params, logs, vehicle=vehicle, gear=gear, columns=columns_file,
                            cog_correction=False if no_cog else None, lags=lags,
                            level=level, horizon=horizon)
    written = _write_outputs(result, params_paths, out, plot_dir=plot_dir, no_plots=no_plots,
                             html_file=html_file, zoom=zoom)
    if not quiet:
        _echo_summary(result, written, out, plot_dir, html_file)


def _write_outputs(result, params_paths: list[str], out: str, *, plot_dir: str,
                   no_plots: bool, html_file: str | None, zoom: float) -> list:
    """Plots, HTML page and validation document of ``result``; the plots written."""
    figures = render_figures(result, zoom) if (html_file or not no_plots) else {}
    per_model, comparison = plot_files(result, plot_dir) if not no_plots else ({}, {})
    doc = validation_document(result, per_model, comparison)
    written = [] if no_plots else write_plots(plot_dir, figures)
    if html_file:
        write_html(html_file, result, figures)
    write_yaml_atomic(out, doc, header="drvid validate: " + ", ".join(params_paths)
                      + " on " + ", ".join(d.path for d in result.data))
    return written


def _echo_summary(result, written: list, out: str, plot_dir: str,
                  html_file: str | None) -> None:
    """Warnings on stderr; the figures table and the files written on stdout."""
    for w in result.warnings:
        click.echo(f"warning: {w}", err=True)
    click.echo(format_table(result))
    click.echo("")
    if written:
        click.echo(f"wrote {len(written)} plots in {plot_dir}/")
    if html_file:
        click.echo(f"wrote {html_file}")
    click.echo(f"wrote {out}")
