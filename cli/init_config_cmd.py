"""``drvid init-config``: write a commented plant config to edit."""

from __future__ import annotations

import click

from .common import handle_errors, protect_outputs, verbosity_options


@click.command("init-config")
@click.option("--kind", type=click.Choice(["truck", "bench"]), default="truck",
              show_default=True,
              help="truck: the thesis truck's config (road load, gears, physical split); "
                   "bench: any two-inertia driveline (inertias, shaft, one ratio, torque "
                   "scale, signed speeds; nothing about roads).")
@click.option("--out", "out", type=click.Path(dir_okay=False), required=True,
              help="Config file to write (YAML).")
@verbosity_options
@handle_errors
def init_config(kind: str, out: str, quiet: bool) -> None:
    """Write a commented vehicle (plant) config template to edit.

    The template is a working config: the bundled truck (scania_144l530) or the
    bundled two-inertia bench (bench_two_mass). Edit the values and the column
    names, then pass it with --vehicle FILE.

    \b
    Examples:
      drvid init-config --kind bench --out my_bench.yaml
      drvid fit bench_log.csv --vehicle my_bench.yaml
      drvid init-config --kind truck --out my_truck.yaml
    """
    from driveline_id.atomic import atomic_write_text
    from driveline_id.plant import config_template

    protect_outputs([("--out", out)])
    atomic_write_text(out, config_template(kind))
    if not quiet:
        click.echo(f"wrote {out} ({kind} config; edit it, then --vehicle {out})")
