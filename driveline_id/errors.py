"""Errors that the command line turns into one message and an exit code.

Exit codes (docs/commands.md, "Exit codes"): 0 success, 1 the files given cannot
serve the request (bad data, a params file of another gear, a solver failure),
2 usage (a malformed option, an output that would overwrite an input),
130 interrupted (Ctrl-C).

Messages print plain numbers (:func:`plain`) and never carry binary garbage
from a file (:func:`clean_message`).
"""

from __future__ import annotations

import math
import re
from typing import Any

#: exit code of an interrupted command (128 + SIGINT)
EXIT_INTERRUPTED = 130
#: longest message printed; longer ones are cut in the middle
MAX_MESSAGE_CHARS = 2000
#: longest quoted value from a file shown in a message
MAX_VALUE_CHARS = 60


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


class UsageError(DrvidError):
    """A malformed or contradictory command line (an option value, an output path)."""

    exit_code = 2


class SolverError(DrvidError):
    """The optimiser or integrator failed (no convergence, NaN, infeasible)."""

    exit_code = 1


class CyclingError(SolverError):
    """A fit gave up where its iterates cycled without progress (IPOPT status
    ``Stopped_Cycling``, only for a fit that another constraint-curvature setting
    follows): that setting, not another start under this one, is the remedy."""


def plain(value: Any, digits: int = 6) -> str:
    """A number as a user reads it: ``inf``, ``nan``, ``1.5`` (never ``np.float64(inf)``).

    Parameters
    ----------
    value
        A Python or NumPy number; anything else is shown as a short, cleaned string.
    digits
        Significant digits of a float.
    """
    if isinstance(value, bool):
        return str(value).lower()
    if hasattr(value, "item") and callable(value.item):
        try:
            value = value.item()
        except (TypeError, ValueError):
            pass
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return f"{value:.{digits}g}"
    return shorten(str(value))


def shorten(text: str, limit: int = MAX_VALUE_CHARS) -> str:
    """``text`` with control characters escaped, cut to ``limit`` characters."""
    text = _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", text)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")
# a run of escaped or replacement characters: binary data read as text
_GARBAGE = re.compile(r"(?:\\x[0-9a-f]{2}|\ufffd){8,}")


def clean_message(text: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    """A message fit for a terminal: control characters escaped, binary runs collapsed,
    at most ``limit`` characters (cut in the middle, with the count of what was cut)."""
    text = _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", text.replace("\r\n", "\n"))
    text = _GARBAGE.sub("[binary data cut]", text)
    if len(text) > limit:
        keep = limit // 2 - 20
        text = f"{text[:keep]} ... [{len(text) - 2 * keep} characters cut] ... {text[-keep:]}"
    return text
