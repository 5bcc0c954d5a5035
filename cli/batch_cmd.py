"""``drvid fit-batch`` and ``drvid summarize``: fits of a fleet's logs and their spread."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from driveline_id.api.options import resolve_fit_options
from driveline_id.batch import (
    SUMMARY_CSV,
    SUMMARY_PARQUET,
    GroupBy,
    Progress,
    fleet_statistics,
    format_fleet,
    plot_fleet,
    read_summary,
    run_batch,
    write_fleet,
)
from driveline_id.errors import DrvidError
from driveline_id.pipeline import DEFAULT_MODEL

from .common import (
    columns_option,
    estimation_options,
    gear_option,
    handle_errors,
    protect_outputs,
    vehicle_option,
    verbosity_options,
)

BAR_WIDTH = 28


def _group_by(ctx, param, value):
    if value is None:
        return None
    try:
        return GroupBy.parse(value)
    except DrvidError as exc:
        raise click.BadParameter(str(exc).removeprefix(f"--group-by {value!r}: ")) from None


class ProgressLine:
    """A text progress bar over logs on stderr (one updating line on a terminal,
    one line per finished fit otherwise)."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width = 0

    def __call__(self, p: Progress) -> None:
        if self.tty:
            self._line(p)
        elif p.last is not None:
            r = p.last
            what = r["name"] if len(r["files"]) > 1 else r["files"][0]
            tail = "ok" if r["status"] == "ok" else f"FAILED: {r['error']}"
            wall = f" {r['wall_s']:.1f} s" if r.get("wall_s") is not None else ""
            self.stream.write(f"[{p.done}/{p.total}] {what}{wall} {tail}\n")
            self.stream.flush()

    def _line(self, p: Progress) -> None:
        n = max(1, p.total)
        ok = round(BAR_WIDTH * (p.ok) / n)
        bad = round(BAR_WIDTH * (p.done) / n) - ok
        run = max(0, round(BAR_WIDTH * (p.done + p.running) / n) - ok - bad)
        bar = "#" * ok + "x" * bad + ">" * run
        bar += "." * max(0, BAR_WIDTH - len(bar))
        text = (f"\r[{bar}] {p.done}/{p.total} done: {p.ok} ok, {p.failed} failed "
                f"({p.cached} unchanged); {p.running} running, {p.queued} queued "
                f"{p.elapsed_s:5.0f} s")
        pad = max(0, self.width - len(text))
        self.width = len(text)
        self.stream.write(text + " " * pad)
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()


@click.command("fit-batch")
@click.argument("inputs", nargs=-1, required=True, metavar="PATH_OR_GLOB...")
@click.option("--model", "model", default=None,
              help=f"Model and effects, as for drvid fit [default: {DEFAULT_MODEL}; a bench "
                   f"config's model].")
@gear_option
@vehicle_option
@columns_option
@estimation_options
@click.option("--group-by", "group_by", default=None, metavar="COLUMN|REGEX",
              callback=_group_by,
              help="Fit the logs of one group jointly: a column constant per log (e.g. "
                   "truck_id) or a file-name regex with one group, e.g. '^(truck\\d+)_'.")
@click.option("--out-dir", "out_dir", type=click.Path(file_okay=False), default="batch_out",
              show_default=True, help="Folder of the params files and the summary table.")
@click.option("--jobs", "-j", type=click.IntRange(1, 1024), default=2, show_default=True,
              help="Worker processes on this machine (1: one fit after the other in this "
                   "process).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Use a running dask scheduler, e.g. tcp://10.0.0.5:8786 (the workers "
                   "must see the logs and --out-dir under the same paths); --jobs is ignored.")
@click.option("--force", is_flag=True, help="Refit logs whose params file is up to date.")
@verbosity_options
@handle_errors
def fit_batch(inputs, model, gear, vehicle, columns_file, discretisation, substeps, split,
              split_time, rate_hz, filter_hz, fix, free, init, max_iter, no_cog, group_by,
              out_dir, jobs, scheduler, force, quiet):
    """Fit every log (or every group of logs) of a fleet, in parallel.

    One params file per log or group in --out-dir (named after it), and a table
    of all fits, summary.parquet and summary.csv, one row per log: parameters
    and std devs, load, road slope, fit %, solver status, wall time, log and
    settings hashes. A log that fails is a row with status `failed` and its
    message; the others go on, and the exit code is 1. A second run skips the
    logs whose params file records the same log hash and settings (and logs
    that failed on bad data with the same hash and settings), so an interrupted
    batch resumes where it stopped; --force refits all.

    \b
    Examples:
      drvid fit-batch logs/*.csv --model model1 --gear 1
      drvid fit-batch 'fleet/**/*.parquet' --jobs 8 --out-dir fleet_fit
      drvid fit-batch fleet/ --group-by truck_id        # joint fit per truck
      drvid fit-batch fleet/ --group-by '^(truck\\d+)_'  # group by file name
      drvid fit-batch fleet/ --scheduler tcp://10.0.0.5:8786
      drvid summarize batch_out
    """
    resolved = resolve_fit_options(
        model=model, gear=gear, vehicle=vehicle, fix=fix, init=init, rate_hz=rate_hz,
        filter_hz=filter_hz, no_cog=no_cog, discretisation=discretisation, substeps=substeps,
        split=split, split_time=split_time, free=tuple(free), columns=columns_file,
        max_iter=max_iter)
    settings = resolved.settings
    for note in resolved.notes if not quiet else []:
        click.echo(f"warning: {note}", err=True)
    bar = None if quiet else ProgressLine()
    try:
        res = run_batch(list(inputs), settings, out_dir, group_by=group_by, force=force,
                        jobs=jobs, scheduler=scheduler, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    for note in res.notes if not quiet else []:
        click.echo(f"warning: {note}", err=True)
    df = res.summary
    failed = df[df["status"] == "failed"]
    if len(failed):
        click.echo("failed logs:", err=True)
        for _, r in failed.iterrows():
            msg = str(r["error"])
            click.echo(f"  {msg}" if msg.startswith(str(r["file"])) else
                       f"  {r['file']}: {msg}", err=True)
    out = Path(out_dir)
    if not quiet:
        click.echo(f"{len(df)} log(s): {res.n_ok} ok, {res.n_failed} failed; {res.fits_run} "
                   f"fit(s) run" + (f" on {res.workers} worker(s)" if res.fits_run else "")
                   + f", {res.n_cached} log(s) unchanged; {res.wall_s:.1f} s; summary in "
                   f"{out / SUMMARY_CSV} and {out / SUMMARY_PARQUET}")
    if res.n_failed:
        sys.exit(1)


@click.command("summarize")
@click.argument("source", required=False, default="batch_out",
                type=click.Path(exists=True), metavar="[DIR]")
@click.option("--by", "by", multiple=True, metavar="COLUMN",
              help="Summary columns that form the groups (repeatable) [default: vehicle, "
                   "gear]; e.g. --by group --by gear for the spread within each truck.")
@click.option("--plot", "plot", type=click.Path(dir_okay=False), default=None,
              help="PNG of the parameter distributions [default: DIR/summary.png].")
@click.option("--no-plots", "no_plots", is_flag=True, help="Write no plot.")
@click.option("--no-plot", "no_plot", is_flag=True, hidden=True)
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Write the fleet table as CSV (.csv) or YAML (.yaml).")
@verbosity_options
@handle_errors
def summarize(source, by, plot, no_plots, no_plot, out, quiet):
    """Parameter spread of a fleet from a fit-batch summary (DIR, default batch_out).

    Per vehicle and gear: median, IQR, min and max of each parameter over the
    fits (a group fitted jointly counts once), and the outliers, with the log
    named, by a robust rule: |x - median| > 3.5 * sqrt((1.4826 MAD)^2 + std^2),
    the modified z-score with the estimate's own std dev added (groups of 5
    fits or more). Writes a plot of the distributions (outliers in red).

    \b
    Examples:
      drvid summarize                       # batch_out/
      drvid summarize fleet_fit --out fleet.yaml
      drvid summarize fleet_fit --by group --by gear --plot trucks.png
    """
    folder = Path(source) if Path(source).is_dir() else Path(source).parent
    plot_path = None if (no_plots or no_plot) else str(plot or folder / "summary.png")
    sources = ([folder / SUMMARY_PARQUET, folder / SUMMARY_CSV] if Path(source).is_dir()
               else [source])
    protect_outputs([("--out", out), ("--plot", plot_path)], [str(p) for p in sources])
    df = read_summary(source)
    st = fleet_statistics(df, by=list(by) or ("vehicle", "gear"))
    if not quiet:
        click.echo(format_fleet(st))
    if plot_path:
        path = plot_fleet(st, plot_path)
        if not quiet:
            click.echo(f"wrote {path}")
    if out:
        write_fleet(st, out, str(source))
        if not quiet:
            click.echo(f"wrote {out}")
