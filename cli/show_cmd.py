"""``drvid show``: a drvid output file as a table."""

from __future__ import annotations

import click

from cli.common import handle_errors


@click.command("show")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False),
                metavar="FILE...")
@click.option("--format", "fmt", type=click.Choice(["text", "csv", "json", "markdown"]),
              default="text", show_default=True, help="How to print each table.")
@handle_errors
def show(files: tuple[str, ...], fmt: str) -> None:
    """Show a params, validation, diagnosis or controller file as a table.

    Params: parameter, value, std, relative std, unit and flags (and the
    gear-independent physical set); validation: fit %, RMS and residual tests
    per speed; diagnosis: every candidate effect with its gap reduction,
    p-value and reason; controller: gains, margins, closed-loop poles.

    \b
    Examples:
      drvid show params.yaml
      drvid show validation.yaml --format markdown
      drvid show params.yaml --format csv > params.csv
    """
    from driveline_id.present import render, table

    for k, path in enumerate(files):
        schema, cols, rows = table(path)
        if fmt == "text":
            if k:
                click.echo("")
            click.echo(f"{path} ({schema})")
        click.echo(render(cols, rows, fmt))
