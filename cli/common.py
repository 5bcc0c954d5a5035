"""Shared pieces of the click commands: error handling, common options."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any

import click

from driveline_id.errors import DrvidError


def handle_errors(func: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a DrvidError into one message on stderr and its exit code, no traceback."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except DrvidError as exc:
            click.echo(f"Error: {exc}", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("Interrupted.", err=True)
            sys.exit(130)

    return wrapper


vehicle_option = click.option(
    "--vehicle", "vehicle", default=None, metavar="NAME|FILE",
    help="Vehicle config: a bundled name or a YAML file [default: scania_144l530].",
)
gear_option = click.option(
    "--gear", type=click.IntRange(1, 99), default=None,
    help="Engaged gear; overrides the log's gear column.",
)
columns_option = click.option(
    "--columns", "columns_file", type=click.Path(dir_okay=False), default=None,
    help="YAML column map {signal: {column: NAME, unit: UNIT}} for logs with other names/units.",
)
