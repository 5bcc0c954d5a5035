"""Reports of a fit's progress, and the stop at its cost floor."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import casadi as ca
import numpy as np

#: iterations of met constraints and a cost constant to within the tolerance below after
#: which the fit has reached its cost floor along a direction the data leave flat
FLAT_COST_ITERATIONS = 30
#: the smallest relative tolerance of that cost
FLAT_COST_CHANGE = 1e-6
#: log-likelihood units within which the cost counts as constant: for Gaussian
#: residuals a relative change dV/V of the cost per sample moves the log-likelihood of
#: N samples by (N/2) dV/V, and a tenth of a unit decides no test (N counts the grid's
#: samples, more than the independent ones, so the tolerance is on the strict side)
FLAT_COST_LOGLIK = 0.1
#: largest continuity-constraint violation of a settled iterate (IPOPT can cycle there
#: with violations of 1e-6, a millionth of the states' scale)
FLAT_COST_FEASIBLE = 1e-5
#: iterations without progress after which a fit that another setting follows gives up
#: as cycling (``stop_cycling``): progress is a constraint violation a tenth of the one
#: at the last progress, or an iterate within FLAT_COST_FEASIBLE whose cost betters the
#: best such cost by the flat-cost tolerance. Longer than FLAT_COST_ITERATIONS, so that
#: a fit about to settle at its best iterate mostly does so first: with 30 one
#: exact-curvature backlash refit that settled at its 98th iteration was given up at its
#: 93rd
CYCLING_ITERATIONS = 40
CYCLING_FEASIBILITY_GAIN = 10.0
#: ... and a cycle, not a slow convergence, only where at least this many of those
#: iterations raised the violation tenfold over the one before (traced in 18 diagnoses:
#: of 223 first settings that converged or settled, the rule without this condition
#: would have given up 3, two of them converging slowly, with it 1; of 19 that ran to
#: their iteration limit it gives up 12, 335 iterations before it)
CYCLING_JUMPS = 3
#: successive iterations whose cost is at least DIVERGING_COST_FACTOR times the cost at
#: the start while the constraint violation stays above DIVERGING_VIOLATION_SHARE of the
#: start's, after which a fit gives up as diverging (``stop_diverging``): moving away
#: from the data without meeting the constraints. Traced over 1442 fits of 18 diagnoses
#: (907 distinct): none of the 1366 that converged had more than 3 such iterations in a
#: row (a cold Model 3 fit whose cost passed 6e25 and converged in 31 iterations), and 22
#: of the 76 failures had 10, 695 of their iterations after it, mostly cold Model 3 fits
#: in the top gears; the exact curvature there diverged at up to 13 s per iteration (the
#: cost 350 times its start, the Hessian's regularisation 1e10, MUMPS reallocating its
#: workspace) to the time limit, and stops at its 17th
DIVERGING_ITERATIONS = 10
DIVERGING_COST_FACTOR = 30.0
DIVERGING_VIOLATION_SHARE = 0.1


def flat_cost_tolerance(n_samples: int | None) -> float:
    """Relative cost change below which a fit of ``n_samples`` samples (None: unknown)
    has settled: ``max(FLAT_COST_CHANGE, 2 FLAT_COST_LOGLIK / n_samples)``."""
    if not n_samples:
        return FLAT_COST_CHANGE
    return max(FLAT_COST_CHANGE, 2.0 * FLAT_COST_LOGLIK / n_samples)


class _FlatCost:
    """Per-iteration check that stops a fit at its cost floor.

    Where the data leave a direction of the parameters flat (b1 i^2 + b2 in the top
    gears), IPOPT's dual infeasibility stays near 1e-5 while it walks along that
    direction and the cost no longer changes: the point reached is a least-squares
    optimum whose undetermined combination the covariance shows; the walk is not.

    With ``stop_cycling``, a fit gives up (:attr:`cycling`) when for
    ``CYCLING_ITERATIONS`` iterations neither its constraint violation fell to a tenth of
    the one at its last progress nor an iterate within ``FLAT_COST_FEASIBLE`` bettered the
    best such cost by the tolerance, and the violation jumped tenfold in at least
    ``CYCLING_JUMPS`` of them (a cycle, not a slow convergence): Gauss-Newton can cycle
    at the knees of a two-stage clutch spring (a warm-started refit in gear 1: the cost
    within 1e-4 of its value, violations between 1e-6 and 0.1, to the iteration limit
    of 100, where the exact curvature converged in 26), and a fit another setting
    follows only delays that one.

    With ``stop_diverging``, a fit gives up (:attr:`diverging`) when for
    ``DIVERGING_ITERATIONS`` successive iterations its cost was at least
    ``DIVERGING_COST_FACTOR`` times the cost at its start and its constraint violation
    at least ``DIVERGING_VIOLATION_SHARE`` of the start's.

    With ``settle_on_best``, a fit also stops when for ``FLAT_COST_ITERATIONS``
    iterations (half of them feasible) no iterate that meets the constraints has
    bettered the best such cost by the tolerance, and the fit ends at that best
    iterate (:attr:`best_x`): IPOPT can cycle around a floor it does not converge to
    (a sensor lag refitted beside estimated cogs: second-order-correction steps, cost
    spikes of 40x between visits to the floor, dual infeasibility 0.06 for hundreds of
    iterations). For a refit that is only compared with the model it extends, the
    best iterate is a fit at least that good, so the comparison stays conservative.
    """

    def __init__(self, report: Callable[[int, float, float], bool | None] | None,
                 n_samples: int | None = None, settle_on_best: bool = False,
                 stop_cycling: bool = False, stop_diverging: bool = False) -> None:
        self.report = report
        self.tolerance = flat_cost_tolerance(n_samples)
        self.settle_on_best = settle_on_best
        self.stop_cycling = stop_cycling
        self.stop_diverging = stop_diverging
        self.reached = False
        self.cycling = False
        self.diverging = False
        self._reset()

    def _reset(self) -> None:
        self.history: list[tuple[float, float]] = []
        #: the best iterate that met the constraints: cost, decision vector, and the
        #: iteration at which the best last improved by more than the tolerance
        self.best_cost: float | None = None
        self.best_x: np.ndarray | None = None
        self._anchor: tuple[float, int] | None = None
        self.stalled_at_best = False
        #: the violation and the feasible cost at the last progress, and its iteration
        self._progress: tuple[float | None, float | None, int] = (None, None, 0)
        #: successive iterations far worse than the start in cost, the constraints unmet
        self._worse_run = 0

    def __call__(self, it: int, cost: float, viol: float, x: np.ndarray | None = None) -> bool:
        stop = bool(self.report(it, cost, viol)) if self.report is not None else False
        if it == 0:
            self._reset()
        self.history.append((float(cost), float(viol)))
        window = self.history[-FLAT_COST_ITERATIONS - 1:]
        if stop:
            return True
        if len(window) > FLAT_COST_ITERATIONS:
            costs = [c for c, _ in window]
            if (max(v for _, v in window) < FLAT_COST_FEASIBLE and np.all(np.isfinite(costs))
                    and max(costs) - min(costs) <= self.tolerance * max(abs(cost), 1e-300)):
                self.reached = True
                return True
        if self.settle_on_best and self._stalled(it, float(cost), float(viol), x, window):
            self.reached = self.stalled_at_best = True
            return True
        if self.stop_cycling and self._cycles(it, float(cost), float(viol)):
            self.reached = self.cycling = True
            return True
        if self.stop_diverging and self._diverges(float(cost), float(viol)):
            self.reached = self.diverging = True
            return True
        return False

    def _diverges(self, cost: float, viol: float) -> bool:
        cost0, viol0 = self.history[0]
        worse = len(self.history) > 1 and np.isfinite(cost) and cost0 > 0.0 and \
            cost >= DIVERGING_COST_FACTOR * cost0 and viol >= DIVERGING_VIOLATION_SHARE * viol0
        self._worse_run = self._worse_run + 1 if worse else 0
        return self._worse_run >= DIVERGING_ITERATIONS

    def _cycles(self, it: int, cost: float, viol: float) -> bool:
        v_ref, c_ref, last = self._progress
        gained = v_ref is None or viol < v_ref / CYCLING_FEASIBILITY_GAIN
        if gained:
            v_ref = viol
        if viol <= FLAT_COST_FEASIBLE and np.isfinite(cost) and \
                (c_ref is None or cost < c_ref - self.tolerance * abs(c_ref)):
            c_ref, gained = cost, True
        self._progress = (v_ref, c_ref, it if gained else last)
        if it - self._progress[2] < CYCLING_ITERATIONS:
            return False
        viols = [v for _, v in self.history[-CYCLING_ITERATIONS - 1:]]
        jumps = sum(b > CYCLING_FEASIBILITY_GAIN * a
                    for a, b in zip(viols[:-1], viols[1:], strict=True))
        return jumps >= CYCLING_JUMPS

    def _stalled(self, it: int, cost: float, viol: float, x: np.ndarray | None,
                 window: list[tuple[float, float]]) -> bool:
        if viol < FLAT_COST_FEASIBLE and np.isfinite(cost) and x is not None:
            if self.best_cost is None or cost < self.best_cost:
                self.best_cost, self.best_x = cost, np.array(x, dtype=float)
            if self._anchor is None or \
                    cost < self._anchor[0] - self.tolerance * max(abs(self._anchor[0]), 1e-300):
                self._anchor = (cost, it)
        if self._anchor is None or it - self._anchor[1] < FLAT_COST_ITERATIONS:
            return False
        feasible = sum(v < FLAT_COST_FEASIBLE for _, v in window[-FLAT_COST_ITERATIONS:])
        return 2 * feasible >= FLAT_COST_ITERATIONS


class _Progress(ca.Callback):
    """IPOPT iteration callback: reports (iteration, objective, constraint violation,
    primal iterate)."""

    def __init__(self, nx: int, ng: int, report: Callable[..., bool]):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.report, self.it = nx, ng, report, 0
        self.construct("progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n in ("f",):
            return ca.Sparsity.scalar()
        # only what eval reads: CasADi passes an input declared empty as nothing, where
        # the multipliers would cost two more copies of the iterate's size per iteration
        if n == "x":
            return ca.Sparsity.dense(self.nx)
        if n == "g":
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel() if self.ng else np.zeros(1)
        f = float(arg[ca.nlpsol_out().index("f")])
        x = np.asarray(arg[ca.nlpsol_out().index("x")]).ravel()
        stop = self.report(self.it, f, float(np.max(np.abs(g))) if g.size else 0.0, x)
        self.it += 1
        return [1 if stop else 0]   # a true report stops IPOPT (a watchdog)


def stderr_progress(after_s: float = 2.0) -> Callable[[int, float, float], None]:
    """A progress reporter that prints to stderr once a fit has run ``after_s`` seconds."""
    t0 = time.perf_counter()

    def report(it: int, cost: float, viol: float) -> None:
        if time.perf_counter() - t0 >= after_s:
            print(f"  iter {it:3d}  cost/sample {cost:11.5g}  constraint violation "
                  f"{viol:9.2e}", file=sys.stderr, flush=True)

    return report
