"""Stopping the worker processes of a process pool at once."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor


def terminate_workers(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool``'s worker processes now; the pool breaks and fails every future it
    still holds (``BrokenProcessPool``).

    For a Ctrl-C. ``pool.shutdown(cancel_futures=True)`` alone does not stop the queued
    tasks: a second shutdown (a ``with`` block's) resets the request before the pool's
    manager thread reads it, and the process then waited at its exit for every queued
    task to run to its end. Cancelling the futures here instead could meet the pool's
    own failing of them (``InvalidStateError`` in its manager thread, which then hung the
    exit: 1 in 9 Ctrl-Cs on a loaded machine).
    """
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()
