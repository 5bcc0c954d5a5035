"""The ``drvid`` command group."""

from __future__ import annotations

import importlib
import logging
import os
import sys

import click

from driveline_id import __version__

#: subcommand name -> (module:attribute, the line ``drvid --help`` shows); imported only
#: when run or asked for its own help, so that ``drvid --help`` stays fast
_COMMANDS = {
    "inspect": ("cli.inspect_cmd:inspect",
                "Check a log before fitting: rows, sampling, gear, signal ranges."),
    "segments": ("cli.segments_cmd:segments",
                 "List the stretches of a whole drive usable for identification."),
    "simulate": ("cli.simulate_cmd:simulate",
                 "Write a synthetic drive log and its true parameters."),
    "fit": ("cli.fit_cmd:fit", "Estimate the parameters of a driveline model from LOGS."),
    "validate": ("cli.validate_cmd:validate",
                 "Simulate fitted models on held-out data: fit %, residual tests, plots."),
    "diagnose": ("cli.diagnose_cmd:diagnose",
                 "Find the effect a model is missing, add it, show the gap shrink."),
    "synth": ("cli.synth_cmd:synth", "Design speed and gear-shift controllers."),
    "fit-batch": ("cli.batch_cmd:fit_batch", "Fit every log of a fleet, in parallel."),
    "summarize": ("cli.batch_cmd:summarize", "Parameter spread of a fleet from fit-batch."),
    "show": ("cli.show_cmd:show", "Show a params, validation, diagnosis or controller file."),
    "init-config": ("cli.init_config_cmd:init_config",
                    "Write a commented truck or bench config template to edit."),
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported only when used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(_COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        return self._load(cmd_name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # the listing from the table: importing every command would take seconds
        rows = [(name, line) for name, (_, line) in _COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    @staticmethod
    def _load(name: str) -> click.Command | None:
        entry = _COMMANDS.get(name)
        if entry is None:
            return None
        module, attr = entry[0].split(":")
        return getattr(importlib.import_module(module), attr)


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


def run() -> None:
    """The ``drvid`` executable: :func:`main`, then the process ends at once.

    A command has written, synced and closed every output file when it returns
    (:mod:`driveline_id.atomic`); what is left is the interpreter's teardown, which
    frees CasADi's functions and every imported module one by one: 0.04 s of a 1.1 s
    ``drvid fit`` on an idle machine, 0.2 s of 1.8 s on a busy one. The normal exit is
    kept where something may still need it: child processes alive, or a dask client or
    cluster imported (its own exit handlers).
    """
    try:
        main(prog_name="drvid")
        code: int = 0
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:                                    # sys.exit("message")
            print(exc.code, file=sys.stderr)
            code = 1
    if not _may_end_at_once():
        sys.exit(code)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):            # a closed pipe (`drvid show ... | head`)
            pass
    logging.shutdown()
    os._exit(code)


def _may_end_at_once() -> bool:
    """Whether nothing but the interpreter's teardown is left to do."""
    if "distributed" in sys.modules:
        return False
    mp = sys.modules.get("multiprocessing")
    return mp is None or not mp.active_children()
