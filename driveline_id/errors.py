"""Errors that the command line turns into one message and an exit code.

Exit codes (DESIGN section 5): 0 success, 1 data or solver failure, 2 usage.
"""

from __future__ import annotations


class DrvidError(Exception):
    """Base class: a problem the user can act on; never shown as a traceback."""

    exit_code = 1


class InputError(DrvidError):
    """Bad input data or configuration (file, column, row named in the message)."""

    exit_code = 1


class ConfigError(InputError):
    """A vehicle config, column map or params file is malformed."""


class ModelError(DrvidError):
    """Unknown model or effect name, or an impossible combination."""

    exit_code = 2


class SolverError(DrvidError):
    """The optimiser or integrator failed (no convergence, NaN, infeasible)."""

    exit_code = 1
