"""The one way drvid gets matplotlib: the Agg backend (files, no display), imported when
a plot is drawn so that commands which draw none never pay for it."""

from __future__ import annotations

from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
