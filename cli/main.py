"""The ``drvid`` command group."""

from __future__ import annotations

import importlib

import click

from driveline_id import __version__

#: subcommand name -> module:attribute; imported lazily so --help stays fast
_COMMANDS = {
    "inspect": "cli.inspect_cmd:inspect",
    "segments": "cli.segments_cmd:segments",
    "simulate": "cli.simulate_cmd:simulate",
    "fit": "cli.fit_cmd:fit",
    "validate": "cli.validate_cmd:validate",
    "diagnose": "cli.diagnose_cmd:diagnose",
    "synth": "cli.synth_cmd:synth",
    "fit-batch": "cli.batch_cmd:fit_batch",
    "summarize": "cli.batch_cmd:summarize",
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported only when used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [n for n in _COMMANDS if self._load(n) is not None]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        return self._load(cmd_name)

    @staticmethod
    def _load(name: str) -> click.Command | None:
        target = _COMMANDS.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                return None
            raise
        return getattr(mod, attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="drvid")
def main() -> None:
    """drvid: estimate driveline parameters of trucks from logged drives, validate
    the models, find what they miss, and design speed and gear-shift controllers.

    \b
    Typical session:
      drvid inspect trial1.csv          # check a log before fitting
      drvid fit trial1.csv              # -> params.yaml
      drvid validate                    # fit figures and plots on held-out data
      drvid synth speed --gear 1        # LQG/LTR speed controller
    """
