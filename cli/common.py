"""Shared pieces of the click commands: error handling, common options, output checks."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Iterable
from typing import Any

import click

from driveline_id.atomic import check_outputs, input_scope
from driveline_id.errors import EXIT_INTERRUPTED, DrvidError, clean_message

#: what to do when memory runs out (a log too long for one fit)
_MEMORY_HINT = ("ran out of memory; the data are too large for one fit on this machine: cut "
                "the log (drvid fit --max-duration S) or fit its parts separately")


def handle_errors(func: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a DrvidError into one message on stderr and its exit code, no traceback.

    Exit codes: 1 data or solver failure, 2 usage, 130 interrupted (Ctrl-C). The
    command runs in an :func:`~driveline_id.atomic.input_scope`, so that no output
    replaces a file the command read.
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with input_scope():
                return func(*args, **kwargs)
        except DrvidError as exc:
            click.echo(f"Error: {clean_message(str(exc))}", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("Interrupted.", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except MemoryError:
            click.echo(f"Error: {_MEMORY_HINT}", err=True)
            sys.exit(1)
        except RuntimeError as exc:
            # CasADi reports a failed C++ allocation as a RuntimeError
            if "bad_alloc" not in str(exc):
                raise
            click.echo(f"Error: {_MEMORY_HINT}", err=True)
            sys.exit(1)
        finally:
            _reset_verbosity()

    return wrapper


def _reset_verbosity() -> None:
    import logging

    logger = logging.getLogger("driveline_id")
    for h in [h for h in logger.handlers if getattr(h, "_drvid", False)]:
        logger.removeHandler(h)
    logger.setLevel(logging.WARNING)


def protect_outputs(outputs: Iterable[tuple[str, str | None]],
                    inputs: Iterable[str | None] = ()) -> None:
    """Refuse, before any work, outputs that are inputs, not regular files or unwritable.

    ``outputs`` are ``(option, path)`` pairs; see
    :func:`driveline_id.atomic.check_outputs`. An output file that exists gets a
    one-line note on stderr: it will be replaced.
    """
    outputs = list(outputs)
    check_outputs(outputs, [p for p in inputs if p])
    ctx = click.get_current_context(silent=True)
    if ctx is not None and ctx.params.get("quiet"):
        return
    for option, path in outputs:
        if path and os.path.isfile(path):
            click.echo(f"note: {path} exists and will be replaced ({option})", err=True)


def vehicle_file(vehicle: str | None) -> str | None:
    """The vehicle config file named by ``--vehicle`` (None for a bundled name)."""
    if vehicle and (vehicle.endswith((".yaml", ".yml")) or "/" in vehicle):
        return vehicle
    return None


vehicle_option = click.option(
    "--vehicle", "vehicle", default=None, metavar="NAME|FILE",
    help="Vehicle config: a bundled name or a YAML file [default: scania_144l530].",
)
gear_option = click.option(
    "--gear", type=click.IntRange(1, 99), default=None,
    help="Engaged gear; overrides the log's gear column.",
)
def _set_verbosity(ctx: click.Context, _param: click.Parameter, value: bool) -> bool:
    if value:
        import logging

        logger = logging.getLogger("driveline_id")
        if not any(getattr(h, "_drvid", False) for h in logger.handlers):
            handler = logging.StreamHandler(sys.stderr)
            handler.setFormatter(logging.Formatter("[%(relativeCreated)6.0f ms] %(message)s"))
            handler._drvid = True  # type: ignore[attr-defined]
            logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    return value


def verbosity_options(f):
    """``--quiet`` (nothing but errors) and ``--verbose`` (each stage on stderr, timed):
    the same two switches on every command."""
    f = click.option("--verbose", "-v", "verbose", is_flag=True, expose_value=False,
                     is_eager=True, callback=_set_verbosity,
                     help="Report each stage on stderr (data read, solver, timings).")(f)
    return click.option("--quiet", "-q", "quiet", is_flag=True,
                        help="Print nothing but errors.")(f)


def speaker(quiet: bool) -> Callable[..., None]:
    """``click.echo`` unless ``--quiet`` (errors go through :func:`handle_errors`)."""
    return (lambda *a, **k: None) if quiet else click.echo


def plot_options(default_dir: str | None, what: str = "the PNG plots"):
    """``--plot-dir DIR`` and ``--no-plots``: where a command's plots go, or none."""
    def deco(f):
        f = click.option("--no-plots", "no_plots", is_flag=True, help="Write no plots.")(f)
        return click.option("--plot-dir", "plot_dir", type=click.Path(file_okay=False),
                            default=default_dir, show_default=default_dir is not None,
                            help=f"Folder for {what}.")(f)
    return deco


def recording_options(f):
    """``--j1939`` and ``--dbc FILE``: how to decode a raw CAN recording (MDF4)."""
    f = click.option("--dbc", "dbc", type=click.Path(dir_okay=False), default=None,
                     metavar="FILE", help="Decode the raw CAN frames of an MDF4 recording "
                     "with this DBC file (the column map names its signals).")(f)
    return click.option("--j1939", "j1939", is_flag=True,
                        help="Decode the raw CAN frames of an MDF4 recording as SAE J1939 "
                             "(engine, transmission and wheel-based speeds, percent torques; "
                             "docs/log-format.md).")(f)


columns_option = click.option(
    "--columns", "columns_file", type=click.Path(dir_okay=False), default=None,
    help="YAML column map {signal: {column: NAME, unit: UNIT}} for logs with other names/units.",
)


def estimation_options(f):
    """The options of a fit, the same for ``drvid fit`` and ``drvid fit-batch``."""
    opts = [
        click.option("--discretisation", type=click.Choice(["rk4", "euler"]), default="rk4",
                     show_default=True, help="Integration scheme of the shooting intervals."),
        click.option("--substeps", type=click.IntRange(1, 1000), default=None,
                     help="Integration sub-steps per grid interval [default: enough for "
                          "stability]."),
        click.option("--split", type=click.FloatRange(0.05, 1.0), default=0.5,
                     show_default=True,
                     help="Fraction of each log used for estimation; the rest validates "
                          "(1 = all)."),
        click.option("--split-time", type=float, default=None,
                     help="Split at this time [s] instead of a fraction."),
        click.option("--rate", "rate_hz", type=click.FloatRange(1.0, 10000.0), default=None,
                     help="Uniform grid rate [Hz] [default: 100 for a truck; for a bench "
                          "the log's median logging rate]."),
        click.option("--filter-hz", type=click.FloatRange(0.0, 5000.0), default=None,
                     help="Zero-phase low-pass cutoff [Hz]; 0 = no filter [default: 6 for "
                          "a truck; for a bench 5 x the config's shaft resonance, at most "
                          "0.8 x the grid's Nyquist]."),
        click.option("--fix", "fix", multiple=True, metavar="NAME=VALUE",
                     help="Fix a parameter (repeatable), e.g. --fix b1=0.43."),
        click.option("--free", "free", multiple=True, metavar="NAME",
                     help="Estimate a parameter that is fixed by default (e.g. k_c for "
                          "model2)."),
        click.option("--init", "init", type=click.Path(dir_okay=False), default=None,
                     help="Start from the values in a params file (e.g. a simpler model's "
                          "fit)."),
        click.option("--max-iter", type=click.IntRange(1, 10000), default=200,
                     show_default=True, help="Most solver iterations."),
        click.option("--no-cog-correction", "no_cog", is_flag=True,
                     help="Take speed time stamps as logged instead of moving each sample "
                          "back by the cog-wheel sensor's mean delay (vehicle config "
                          "'sensors')."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f
