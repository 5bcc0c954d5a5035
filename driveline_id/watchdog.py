"""A watchdog on the solver: stop a fit that diverges, stalls, runs too long or is interrupted.

The watchdog is the progress callback of :class:`~driveline_id.estimate.FitOptions`
(IPOPT calls it after every iteration with the iteration, the objective and the
constraint violation; a true return value stops IPOPT). It passes the values on
to the user's progress display and stops the solver when

* **time**: the fit has run longer than ``max_time`` seconds (``drvid fit
  --max-time``); IPOPT's own ``max_wall_time`` is set a little later as a
  safety net, for an iteration that takes long;
* **divergence**: the constraint violation (the continuity defects of the
  multiple shooting, in scaled states) rises above :data:`DIVERGED_VIOLATION`
  times its starting value and above :data:`DIVERGED_VIOLATION_ABS`. A fit
  starts from node states on the measured speeds, so the start is
  nearly continuous; a violation thousands of times larger means the model
  cannot follow the data and IPOPT is lost;
* **no progress**: after :data:`STALL_ITERATIONS` iterations the violation has
  not come down by a factor :data:`STALL_FACTOR` within the last
  :data:`STALL_ITERATIONS` and still exceeds :data:`FEASIBLE`. On data the
  model explains the continuity constraints, nearly linear in the node
  states, are met to 1e-6 in a handful of Newton steps; a violation that stays
  at 1e-2 for dozens of iterations means the data carry no consistent
  trajectory of the model (wrong gear, units, columns, or parameters held at
  impossible values);
* **a wandering cost**: for :data:`STALL_ITERATIONS` iterations the cost of the
  iterates that meet the constraints (violation below :data:`RESULT_FEASIBLE`)
  has not got below the best such cost before them (by :data:`WANDER_GAIN`),
  while it moved by more than :data:`WANDER_RANGE` (relative): IPOPT goes back
  and forth without converging. Converging fits improve or settle: a
  backlash fit in gear 12 bounced by 1e-4 of its cost for a hundred iterations
  before IPOPT accepted it, fits held at impossible values by several per cent;
* **NaN evaluations**: the model's equations gave NaN or inf in
  :data:`NAN_EVALUATIONS` evaluations (CasADi's warnings, which are kept off
  the terminal and counted): the solver is trying values at which the model is
  undefined or its integration unstable (no evaluation of the fits of the
  sample and simulated logs gave one);
* **interrupt**: Ctrl-C was pressed (see :meth:`Watchdog.interruptible`): the
  solver stops at the end of the iteration and the command exits with 130.

A cost that no longer changes while the constraints are met is not a failure: the
fit ends there with its covariance (``Solved_To_Flat_Cost``, see
``estimate.FLAT_COST_ITERATIONS``).

The reason is put into the :class:`~driveline_id.errors.SolverError` that the
fit raises (:meth:`Watchdog.run`), with the likely cause.
"""

from __future__ import annotations

import contextlib
import io
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

from .errors import SolverError

#: violation this many times the start's, and above DIVERGED_VIOLATION_ABS: diverged
DIVERGED_VIOLATION = 1e3
DIVERGED_VIOLATION_ABS = 10.0
#: iterations over which the violation must come down by STALL_FACTOR
STALL_ITERATIONS = 25
STALL_FACTOR = 10.0
#: violation below which the constraints count as met (scaled states)
FEASIBLE = 1e-3
#: a cost that moves by more than WANDER_RANGE without improving by WANDER_GAIN
WANDER_RANGE = 1e-2
WANDER_GAIN = 1e-6
#: constraint violation below which an iterate's cost counts as a result
RESULT_FEASIBLE = 1e-6
#: NaN/inf evaluation warnings after which the fit is stopped
NAN_EVALUATIONS = 10
#: IPOPT's own wall-time limit is set this much later than max_time [s]
WALL_TIME_MARGIN = 5.0

T = TypeVar("T")

_CAUSES = (
    "The likely cause is data the model cannot follow: a wrong gear or vehicle config, "
    "speeds or torques in other units, swapped columns, or parameters fixed at impossible "
    "values (--fix). Check the log with `drvid inspect`; see README, section Robustness."
)


class Watchdog:
    """Progress callback that stops a fit that is going nowhere.

    Parameters
    ----------
    max_time
        Seconds after which the fit is stopped (None: no limit).
    progress
        The user's progress callback ``(iteration, objective, violation)``.
    stall_iterations
        Window of the no-progress rule, in iterations.
    """

    def __init__(self, max_time: float | None = None,
                 progress: Callable[[int, float, float], None] | None = None,
                 stall_iterations: int = STALL_ITERATIONS) -> None:
        self.max_time = max_time if max_time and max_time > 0 else None
        self.progress = progress
        self.stall_iterations = int(stall_iterations)
        self.t0 = time.perf_counter()
        self.reason: str | None = None
        self.interrupted = False
        self.nan_warnings = 0
        self.history: list[tuple[int, float, float]] = []

    # -- the callback -------------------------------------------------------------------
    def __call__(self, it: int, cost: float, viol: float) -> bool:
        """IPOPT's per-iteration report; returns True to stop the solver."""
        if self.progress is not None:
            with contextlib.suppress(Exception):
                self.progress(it, cost, viol)
        if it == 0:
            # a new solve (a fit of cog-wheel sensors re-prepares its data and solves
            # again): the progress rules judge each solve on its own, the time limit all
            self.history = []
        self.history.append((it, float(cost), float(viol)))
        if self.interrupted:
            self.reason = "interrupted"
            return True
        if self.reason is None:
            self.reason = self._verdict()
        return self.reason is not None

    def _verdict(self) -> str | None:
        it, cost, viol = self.history[-1]
        elapsed = time.perf_counter() - self.t0
        if self.max_time is not None and elapsed > self.max_time:
            return (f"stopped after {elapsed:.0f} s, the time limit (--max-time "
                    f"{self.max_time:g}), at iteration {it} (cost {cost:.4g}, constraint "
                    f"violation {viol:.2g}); raise --max-time, or fit a shorter part of the "
                    f"log (--max-duration)")
        if not (math.isfinite(cost) and math.isfinite(viol)):
            return (f"the solver produced a non-finite cost or constraint violation at "
                    f"iteration {it}: the model diverges on these data")
        if self.nan_warnings >= NAN_EVALUATIONS:
            return (f"the model's equations gave NaN or inf in {self.nan_warnings} "
                    f"evaluations by iteration {it}: the solver is trying parameter values "
                    f"at which the model is undefined or its integration unstable")
        v0 = self.history[0][2]
        if viol > DIVERGED_VIOLATION_ABS and viol > DIVERGED_VIOLATION * max(v0, 1e-6):
            return (f"the fit diverged: at iteration {it} the constraint violation is "
                    f"{viol:.3g}, {viol / max(v0, 1e-6):.3g} times its start {v0:.3g} (the "
                    f"model's trajectory runs away from the data)")
        n = self.stall_iterations
        if len(self.history) > n:
            before = min(v for _, _, v in self.history[:-n])
            recent = min(v for _, _, v in self.history[-n:])
            if recent > FEASIBLE and recent > before / STALL_FACTOR:
                return (f"no progress: after {it} iterations the constraint violation is "
                        f"still {recent:.3g} (it came down less than {STALL_FACTOR:g}x in the "
                        f"last {n} iterations, from {before:.3g}); the model cannot be made "
                        f"to follow the data")
        if len(self.history) > n:
            done = [c for _, c, v in self.history[:-n] if v < RESULT_FEASIBLE]
            met = [c for _, c, v in self.history[-n:] if v < RESULT_FEASIBLE]
            if done and met:
                best = min(done)
                moved = (max(met) - min(met)) / max(abs(best), 1e-300)
                if moved > WANDER_RANGE and min(met) > best - WANDER_GAIN * abs(best):
                    return (f"no progress: for {n} iterations the cost wandered between "
                            f"{min(met):.6g} and {max(met):.6g} without getting below "
                            f"{best:.6g}, reached before; the solver cannot settle on "
                            f"parameters for these data")
        return None

    def ipopt_options(self) -> dict[str, float]:
        """IPOPT options that back up the time limit."""
        if self.max_time is None:
            return {}
        return {"max_wall_time": float(self.max_time) + WALL_TIME_MARGIN}

    # -- running a fit ------------------------------------------------------------------
    @contextlib.contextmanager
    def guard(self) -> Iterator[None]:
        """Both :meth:`interruptible` and :meth:`quiet_warnings`."""
        with self.interruptible(), self.quiet_warnings():
            yield

    @contextlib.contextmanager
    def quiet_warnings(self) -> Iterator[None]:
        """Within: CasADi's evaluation warnings are counted, not printed; the rest of
        stderr (the progress display) passes."""
        stream = sys.stderr

        def seen(line: str) -> None:
            if "NaN detected" in line or "Inf detected" in line:
                self.nan_warnings += 1

        filt = _WarningFilter(stream, seen)
        sys.stderr = filt
        try:
            yield
        finally:
            filt.flush()
            if sys.stderr is filt:
                sys.stderr = stream

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        """Within: Ctrl-C stops the solver at its next iteration instead of inside it.

        A first SIGINT only sets a flag (IPOPT, inside C++, would otherwise turn it
        into a failed solve); a second one interrupts at once. On leaving, a
        recorded interrupt is raised as :class:`KeyboardInterrupt`. Outside the
        main thread (a dask worker) nothing is installed.
        """
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = signal.getsignal(signal.SIGINT)

        def handler(signum: int, frame: object) -> None:
            if self.interrupted:
                raise KeyboardInterrupt
            self.interrupted = True

        try:
            signal.signal(signal.SIGINT, handler)
        except (ValueError, OSError):
            yield
            return
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)
        if self.interrupted:
            raise KeyboardInterrupt

    def run(self, fit: Callable[[], T]) -> T:
        """Call ``fit()``; a solver failure the watchdog caused is re-raised with its reason.

        Raises
        ------
        KeyboardInterrupt
            The fit was interrupted (Ctrl-C).
        SolverError
            The fit failed; with the watchdog's reason and the likely cause if it
            stopped the solver.
        """
        try:
            return fit()
        except SolverError as exc:
            if self.interrupted:
                raise KeyboardInterrupt from None
            if self.reason is not None:
                cause = "" if self.reason.startswith("stopped after") else " " + _CAUSES
                raise SolverError(f"estimation stopped: {self.reason}.{cause}") from None
            if "Maximum_WallTime_Exceeded" in str(exc) and self.max_time is not None:
                raise SolverError(f"estimation stopped: the time limit (--max-time "
                                  f"{self.max_time:g}) ran out inside an iteration") from None
            raise


class _WarningFilter(io.TextIOBase):
    """A text stream that drops CasADi's warning lines and passes everything else."""

    def __init__(self, stream, seen: Callable[[str], None]) -> None:
        super().__init__()
        self.stream = stream
        self.seen = seen
        self.buf = ""

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self.buf += text
        while "\n" in self.buf:
            line, self.buf = self.buf.split("\n", 1)
            self._emit(line + "\n")
        return len(text)

    def _emit(self, line: str) -> None:
        if line.startswith("CasADi - ") and "WARNING" in line:
            self.seen(line)
        else:
            self.stream.write(line)

    def flush(self) -> None:
        if self.buf:
            self._emit(self.buf)
            self.buf = ""
        with contextlib.suppress(Exception):
            self.stream.flush()

    def isatty(self) -> bool:
        return bool(getattr(self.stream, "isatty", lambda: False)())

