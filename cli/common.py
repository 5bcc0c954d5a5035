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

    return wrapper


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
