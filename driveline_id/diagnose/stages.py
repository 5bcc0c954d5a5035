"""A model fitted on one part of each log and validated on the other, both ways.

A *stage* of the workflow is one model fitted and validated. With
cross-validation (the default) it holds two *folds*: fitted on the estimation
part of each log and simulated on its validation part, and fitted on the
validation part and simulated on the estimation part, so that an effect that
shows only in one part's operating range (a drag at the top of the speed range)
is tested on all the data. On each validation part the model is simulated on the
100 Hz grid (output error, initial state re-estimated: the *gap*, cost (3.2)
per sample) and its readings are predicted one step ahead at the logging
instants (:mod:`driveline_id.innovations`: the residuals the significance test
uses).
"""

from __future__ import annotations

import contextlib
import io
import signal
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
from scipy import optimize

from ..errors import CyclingError, DrvidError, SolverError
from ..estimate import (
    Dataset,
    FitOptions,
    FitResult,
    continue_cog_passes,
    cost_32,
    cost_weights,
    fit,
)
from ..estimate.options import state_curvature_of
from ..innovations import NoiseModel, Readings, predict_readings
from ..models import OUTPUT_NAMES, DrivelineModel, build_model, parse_model_name
from ..pipeline import Evaluation
from ..preprocess import RawSamples
from ..simulate import discrete_step, simulate, stable_substeps
from ..vehicle import Vehicle
from ..workers import terminate_workers
from .options import REFIT_IPOPT, STAGED_HOLD, VALIDATION_MAX_ITER, WARM_IPOPT, DiagnoseOptions

#: names of the two folds of a cross-validated stage
FOLD_NAMES = ("estimation -> validation", "validation -> estimation")


@dataclass(frozen=True)
class RefitStart:
    """A start for the refit of a model plus an effect from another fit of the extended
    model: its values, and its state trajectories on the logs it was fitted on (their
    time grids beside them)."""

    values: dict[str, float]
    model_name: str = ""
    times: tuple[np.ndarray, ...] = ()
    states: tuple[np.ndarray, ...] = ()

    @classmethod
    def of_fit(cls, res: FitResult) -> RefitStart:
        """Every value of ``res`` but the loads, with its states."""
        return cls({k: float(v) for k, v in res.values[0].items() if k != "l"},
                   parse_model_name(res.model_name).canonical,
                   tuple(d.t for d in res.datasets), tuple(res.states))

    def states_for(self, model_name: str, datasets: Sequence[Dataset]
                   ) -> list[np.ndarray] | None:
        """The states as a warm start of ``model_name`` on ``datasets``: where the model is
        the fit's and the logs are those it was fitted on (the same grids), else None."""
        if parse_model_name(model_name).canonical != self.model_name or \
                len(datasets) != len(self.times):
            return None
        if not all(np.array_equal(ds.t, t) for ds, t in zip(datasets, self.times, strict=True)):
            return None
        return [np.array(s) for s in self.states]


@dataclass
class Fold:
    """A model fitted on one part of each log and simulated on the other.

    Attributes
    ----------
    name
        Which part was fitted and which validated (``FOLD_NAMES``).
    fit
        The fit on the fitted parts.
    evaluations
        Per log, the output-error simulation on the validated part (100 Hz grid).
    readings
        Per log, the one-step predictions of the readings at the logging instants of
        the validated part (None where the log's samples are not at hand).
    fitted, validated
        The parts of each log fitted on and validated on.
    """

    name: str
    fit: FitResult
    evaluations: list[Evaluation]
    readings: list[Readings | None]
    fitted: list[Dataset]
    validated: list[Dataset]

    @property
    def estimation_cost_per_sample(self) -> float:
        """Cost (3.2) per sample of the fit on the data it was fitted on."""
        return self.fit.cost / max(1, sum(len(d.t) for d in self.fit.datasets))

    @property
    def validation_cost_per_sample(self) -> float:
        return sum(e.cost for e in self.evaluations) / max(1, sum(e.n for e in self.evaluations))

    def noise_models(self) -> list[NoiseModel | None]:
        """Per log, the noise model of the readings' predictor (None: not predicted)."""
        return [r.noise if r is not None else None for r in self.readings]


@dataclass
class Stage:
    """A model fitted and validated on every fold; the first fold's fit is the model's
    reported parameter set (fitted on the estimation parts)."""

    model_name: str
    folds: list[Fold]
    wall_s: float = 0.0
    fixed: dict[str, float] = field(default_factory=dict)   # held besides the defaults
    #: further starts for the refit of the model plus an effect, by effect
    starts: dict[str, RefitStart] = field(default_factory=dict)

    @property
    def fit(self) -> FitResult:
        return self.folds[0].fit

    @property
    def evaluations(self) -> list[Evaluation]:
        """The first fold's simulations on the validation parts."""
        return self.folds[0].evaluations

    @property
    def model(self) -> DrivelineModel:
        return self.fit.models[0]

    @property
    def values(self) -> dict[str, float]:
        return self.fit.values[0]

    def all_evaluations(self) -> list[Evaluation]:
        return [e for f in self.folds for e in f.evaluations]

    @property
    def cost(self) -> float:
        """Validation cost (3.2), summed over the folds and logs."""
        return float(sum(e.cost for e in self.all_evaluations()))

    @property
    def n(self) -> int:
        return int(sum(e.n for e in self.all_evaluations()))

    @property
    def gap(self) -> float:
        """Validation cost (3.2) per sample, over every fold."""
        return self.cost / max(1, self.n)

    @property
    def channel_cost(self) -> dict[str, float]:
        """Validation cost (3.2) per sample, split by channel (weighted as in (3.2))."""
        tot = np.zeros(3)
        for e in self.all_evaluations():
            r = e.y - e.y_hat
            tot += np.sum(r * r, axis=0) * cost_weights(e.i_t, e.i_f)
        return dict(zip(OUTPUT_NAMES, (tot / max(1, self.n)).tolist(), strict=True))

    @property
    def fit_percent(self) -> dict[str, float]:
        """Validation fit % per channel over every fold and log."""
        evs = self.all_evaluations()
        if len(evs) == 1:
            return evs[0].fit_percent
        num = np.zeros(3)
        den = np.zeros(3)
        for e in evs:
            num += np.sum((e.y - e.y_hat) ** 2, axis=0)
            den += np.sum((e.y - e.y.mean(axis=0)) ** 2, axis=0)
        return dict(zip(OUTPUT_NAMES, (100 * (1 - np.sqrt(num / den))).tolist(), strict=True))

    @property
    def free_count(self) -> int:
        return len(self.fit.free_names)

    def noise_models(self) -> list[list[NoiseModel | None]]:
        """Per fold and log, the noise model of the readings' predictor."""
        return [f.noise_models() for f in self.folds]


def fold_parts(est: Sequence[Dataset], val: Sequence[Dataset], cross_validate: bool
               ) -> list[tuple[str, list[Dataset], list[Dataset]]]:
    """(name, parts fitted on, parts validated on) of every fold."""
    folds = [(FOLD_NAMES[0], list(est), list(val))]
    if cross_validate:
        folds.append((FOLD_NAMES[1], list(val), list(est)))
    return folds


def fit_model(model_name: str, est: Sequence[Dataset], vehicle: Vehicle,
              init: dict[str, float] | None = None, options: DiagnoseOptions | None = None,
              ratios: Sequence[dict] | None = None, fix: dict[str, float] | None = None,
              initial_states: Sequence[np.ndarray] | None = None,
              max_iter: int | None = None, limit: RefitLimit | None = None,
              state_curvature: bool | None = None, cog_passes: int | None = None,
              settle_on_best: bool = False, stop_cycling: bool = False,
              resume: FitResult | None = None) -> FitResult:
    """Fit ``model_name`` on the estimation parts ``est`` (warm start ``init``,
    parameters ``fix`` held), stopped where ``limit`` is spent (None: no limit; its
    iterations are counted at every IPOPT iteration).

    A model with cog-wheel sensors re-prepares its data with its own cogs up to
    ``cog_passes`` times (default ``options.cog_passes``, :func:`driveline_id.estimate.fit`).
    ``settle_on_best``: end at the best feasible iterate where the cost stalls
    (``FitOptions.settle_on_best``; for a candidate's refit, which is only compared
    with the model it extends). ``stop_cycling``: give up where the iterates cycle
    without progress (``FitOptions.stop_cycling``; for a fit that another curvature
    setting follows). ``resume``: a fit of ``model_name`` on ``est`` with these arguments
    and fewer cog passes, whose sensor-timing alternation goes on from where it ended
    (:func:`~driveline_id.estimate.continue_cog_passes`). Every fit gives up where its
    cost stays far above its start's while the constraints stay unmet
    (``FitOptions.stop_diverging``): a search fit's failure has a remedy that follows.

    A fit that does not converge is repeated in two stages: with the
    drive-shaft damping (``STAGED_HOLD``) held at its starting value, then
    with everything free from that solution (in the top gears the damping is
    poorly conditioned and IPOPT otherwise wanders around the optimum). Not a fit
    given up as cycling (:class:`~driveline_id.errors.CyclingError`): the next
    curvature setting follows it."""
    opts = options or DiagnoseOptions()
    m = build_model(model_name, gear=est[0].gear, vehicle=vehicle,
                    i_t=ratios[0]["i_t"] if ratios else None,
                    i_f=ratios[0]["i_f"] if ratios else None)
    init = {k: float(v) for k, v in (init or {}).items() if k in m.param_names and k != "l"}
    fix = {k: float(v) for k, v in (fix or {}).items() if k in m.param_names and k != "l"}
    def late() -> bool:
        return limit is not None and limit.spent()

    def watch(it: int, cost: float, viol: float) -> None:
        # IPOPT calls this every iteration; an exception stops it (User_Requested_Stop)
        if _INTERRUPT.is_set():
            raise _OverTimeError("interrupted")
        if limit is not None:
            limit.used += 1
        if late():
            raise _OverTimeError(limit.reason())

    def fit_options(ini: dict, fx: dict, states) -> FitOptions:
        ip = dict(REFIT_IPOPT)
        if states is not None:
            # a warm start sits near the optimum: a large barrier parameter would push
            # parameters that rest on a bound (a drag near 0) far inside and lose it
            ip.update(WARM_IPOPT)
        if limit is not None and limit.deadline is not None:
            # a safety net beside the per-iteration check
            ip["max_wall_time"] = max(1.0, limit.deadline - time.perf_counter())
        fo = FitOptions(discretisation=opts.discretisation, init=ini, fix=fx,
                        max_iter=max_iter or opts.max_iter, progress=watch,
                        state_curvature=state_curvature,
                        initial_states=list(states) if states else None, ipopt=ip,
                        cog_passes=cog_passes or opts.cog_passes,
                        settle_on_best=settle_on_best, stop_cycling=stop_cycling,
                        stop_diverging=True)
        return fo

    def run(ini: dict, fx: dict, states) -> FitResult:
        return fit(model_name, list(est), vehicle=vehicle, options=fit_options(ini, fx, states),
                   ratios=list(ratios) if ratios else None)

    # CasADi prints the traceback of a stopped callback on stderr: keep it out of
    # the user's terminal
    with contextlib.redirect_stderr(io.StringIO()):
        try:
            if resume is not None:
                return continue_cog_passes(model_name, resume, vehicle=vehicle,
                                           options=fit_options(init, fix, initial_states),
                                           ratios=list(ratios) if ratios else None)
            return _with_staged_start(run, m, init, fix, initial_states, late)
        except SolverError as exc:
            check_interrupt()
            if late():
                raise SolverError(f"estimation stopped: {limit.reason()} ({exc})") from None
            raise


def _with_staged_start(run: Callable, m: DrivelineModel, init: dict, fix: dict,
                       initial_states, late: Callable[[], bool]) -> FitResult:
    """``run(init, fix, initial_states)``, and where it fails (not by cycling, nor out of
    time) the staged start: the drive-shaft damping, poorly conditioned in the top
    gears, held first, then freed from that solution."""
    try:
        return run(init, fix, initial_states)
    except CyclingError:
        # the next curvature setting is the remedy for a cycle: traced, the staged start
        # after one failed in 6 of 7 cases, 100-200 iterations each
        raise
    except SolverError:
        check_interrupt()
        if late():
            raise
        held = {n: init.get(n, m.default_values()[n]) for n in STAGED_HOLD
                if n in m.param_names and n not in fix}
        if not held:
            raise
        first = run(init, {**fix, **held}, initial_states)
        ini2 = {k: v for k, v in first.values[0].items() if k != "l"}
        return run(ini2, fix, first.states)


def distinct_curvatures(tries: Sequence[bool | None], model) -> list[bool]:
    """The constraint-curvature settings of ``tries`` as the estimator applies them to
    ``model`` (None: exact for a nonlinear model, Gauss-Newton for a linear one), each
    once: a linear model's (False, None) is one setting, and a second identical refit
    only repeats the first's iterations."""
    out: list[bool] = []
    for c in (state_curvature_of(t, model) for t in tries):
        if c not in out:
            out.append(c)
    return out


def start_curvatures(model: DrivelineModel, opts: DiagnoseOptions) -> list[bool]:
    """The constraint-curvature settings a start fit of ``model`` tries in turn: those a
    candidate refit of its nonlinear effect tries (``candidate_curvature``, else
    ``state_curvature_tries``); one setting for a linear model."""
    own = [e for e in parse_model_name(model.name).effects if e in opts.candidate_curvature]
    tries = opts.candidate_curvature[own[0]] if own else opts.state_curvature_tries
    return distinct_curvatures(tries, model)


def fit_start_model(model_name: str, est: Sequence[Dataset], vehicle: Vehicle,
                    init: dict[str, float] | None = None,
                    options: DiagnoseOptions | None = None,
                    ratios: Sequence[dict] | None = None, fix: dict[str, float] | None = None,
                    max_iter: int | None = None, cog_passes: int | None = None) -> FitResult:
    """A fit the search starts from (the sensors' timing, the start model on one fold):
    :func:`fit_model` with the settings of :func:`start_curvatures` in turn until one
    converges, each stopped after ``candidate_time_s`` (0: no limit). An exact-curvature
    setting that Gauss-Newton follows (the backlash) gives up where its iterates cycle
    (``stop_cycling``); Gauss-Newton (the clutch's first setting) runs to its own end and
    the staged start, as the last setting does.

    A nonlinear model's fit with the curvature that does not suit it can turn
    pathological rather than fail: Model 3's sensor-timing fit in gear 12 with the exact
    curvature took 13 s per iteration from the 45th on (the regularised KKT matrix
    filling in), where Gauss-Newton converged in 13 s. Its start fits in gears 12 and 14
    with the exact curvature diverged (a fold in gear 12: the cost 0.26 to 8.6 per
    sample in 20 iterations, the constraint violation 0.49 to 1.3, the Hessian's
    regularisation 1e10), and ran to the time limit before the divergence stop
    (``FitOptions.stop_diverging``); where Gauss-Newton looked like cycling there, its
    staged start converged, so a start fit does not hand it over early."""
    opts = options or DiagnoseOptions()
    m = build_model(model_name, gear=est[0].gear, vehicle=vehicle,
                    i_t=ratios[0]["i_t"] if ratios else None,
                    i_f=ratios[0]["i_f"] if ratios else None)
    errors: list[str] = []
    curvatures = start_curvatures(m, opts)
    for n_curv, curv in enumerate(curvatures):
        seconds = opts.candidate_time_s or None
        limit = RefitLimit(None, time.perf_counter() + seconds if seconds else None, seconds)
        try:
            # the exact curvature gives up where it cycles when Gauss-Newton follows
            return fit_model(model_name, est, vehicle, init, opts, ratios, fix,
                             max_iter=max_iter, limit=limit, state_curvature=curv,
                             cog_passes=cog_passes,
                             stop_cycling=curv and n_curv < len(curvatures) - 1)
        except SolverError as exc:
            check_interrupt()
            errors.append(str(exc))
    raise SolverError("; ".join(errors))


class _OverTimeError(Exception):
    """Raised in the IPOPT iteration callback when a refit runs over its limit."""


@dataclass
class RefitLimit:
    """What one candidate's refits may spend in all (folds, starts, curvature settings,
    staged retries, cog passes): IPOPT iterations, counted, so that a log gives the
    same findings on a slower machine, and, if set, wall-clock time.

    Each fold gets an equal share of the iterations (:meth:`begin_fold`), whatever the
    folds before it used, so that a first fold that does not converge leaves the second
    its part, and a fold takes the same iterations whether the folds run one after the
    other or at once in worker processes."""

    iterations: int | None = None      # None or 0: no limit
    deadline: float | None = None      # a time.perf_counter() value; None: no limit
    seconds: float | None = None       # the time limit the deadline stands for
    used: int = 0
    _fold_end: int | None = None

    def begin_fold(self, folds: int) -> None:
        """Start one of ``folds`` folds: its share is an equal part of the iterations."""
        if self.iterations:
            self._fold_end = self.used + max(1, self.iterations // folds)

    def spent(self) -> bool:
        if self.iterations and self.used >= (self._fold_end or self.iterations):
            return True
        return self.deadline is not None and time.perf_counter() > self.deadline

    def reason(self) -> str:
        if self.iterations and self.used >= self.iterations:
            return f"iteration limit of {self.iterations} reached"
        if self.iterations and self.used >= (self._fold_end or self.iterations):
            return f"this fold's share of the iteration limit of {self.iterations} reached"
        return f"time limit of {self.seconds or 0:.3g} s reached"


#: set by the first Ctrl-C during a diagnosis (:func:`interruptible`); every fit stops at
#: its next iteration and the diagnosis ends with KeyboardInterrupt
_INTERRUPT = threading.Event()


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed during the diagnosis."""
    if _INTERRUPT.is_set():
        raise KeyboardInterrupt


def pool_result(fut: Future, pool, fallback: Callable[[], object]):
    """The result of ``fut``, a task of ``pool``'s worker processes, or of
    ``fallback()`` run here if a worker died (memory, a signal). A Ctrl-C that reached
    this process only stops the workers too (KeyboardInterrupt)."""
    try:
        while not fut.done():
            if _INTERRUPT.is_set():
                terminate_workers(pool)
                raise KeyboardInterrupt
            wait([fut], timeout=0.2)
        return fut.result()
    except BrokenProcessPool:
        return fallback()


@contextlib.contextmanager
def interruptible():
    """Within: a first Ctrl-C stops the running fits at their next iteration (inside
    IPOPT it would otherwise turn into a failed fit, which the search takes for a
    candidate that did not converge) and ends the diagnosis with KeyboardInterrupt; a
    second one interrupts at once. Worker processes forked inside inherit the handler.
    Outside the main thread nothing is installed."""
    _INTERRUPT.clear()
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame) -> None:
        if _INTERRUPT.is_set():
            raise KeyboardInterrupt
        _INTERRUPT.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
        check_interrupt()
    finally:
        signal.signal(signal.SIGINT, previous)
        _INTERRUPT.clear()


def validate_fold(name: str, res: FitResult, fitted: Sequence[Dataset],
                  validated: Sequence[Dataset], vehicle: Vehicle,
                  options: DiagnoseOptions | None = None,
                  noise_start: Sequence[NoiseModel | None] | None = None,
                  readings: bool = True) -> Fold:
    """Simulate a fit on the parts ``validated`` (output error, x0 re-estimated) and,
    with ``readings``, predict its readings there one step ahead (else they are left
    for :func:`predict_fold_readings`).

    If the multiple-shooting evaluation fails, the state at the end of the fitted part
    (when the validated part follows it) or at its start (when it precedes it) is the
    guess that single shooting refines."""
    opts = options or DiagnoseOptions()
    evals = []
    for d, ds in enumerate(validated):
        try:
            ev = simulate_validation(res.model_name, res.values[d], ds, vehicle,
                                     res.models[d].ratios, opts)
        except SolverError:
            follows = float(ds.t[0]) >= float(fitted[d].t[-1]) - 1e-9
            x0 = (_state_at_start(res, d, fitted[d], ds, opts.discretisation) if follows
                  else res.states[d][0])
            ev = simulate_single_shooting(res.models[d], res.values[d], ds, x0,
                                          opts.discretisation)
        evals.append(ev)
    fold = Fold(name, res, evals, [None] * len(evals), list(fitted), list(validated))
    if readings:
        predict_fold_readings(fold, noise_start)
    return fold


def predict_fold_readings(fold: Fold,
                          noise_start: Sequence[NoiseModel | None] | None = None) -> None:
    """Predict the readings of ``fold``'s validated parts one step ahead (those
    :func:`validate_fold` left out), its fit started at each simulation's state."""
    fold.readings = [_readings(fold.fit, d, ds, ev, noise_start[d] if noise_start else None)
                     for d, (ds, ev) in enumerate(zip(fold.validated, fold.evaluations,
                                                      strict=True))]


def readings_at_hand(fold: Fold) -> bool:
    """Whether the logged samples of every validated part are at hand (else the
    readings cannot be predicted)."""
    return all(_logged_samples(ds) is not None for ds in fold.validated)


def _logged_samples(ds: Dataset) -> RawSamples | None:
    return ds.prepared.raw if ds.prepared is not None else None


def _readings(res: FitResult, d: int, ds: Dataset, ev: Evaluation,
              noise_start: NoiseModel | None) -> Readings | None:
    raw = _logged_samples(ds)
    if raw is None:
        return None
    m = res.models[d]
    vals = {**res.values[d], "l": ev.load}
    try:
        return predict_readings(m, vals, raw, ev.x0, float(ev.t[0]), float(ev.t[-1]),
                                ds.cog_shift, noise_start=noise_start)
    except (DrvidError, RuntimeError):
        return None


def simulate_validation(model_name: str, values: dict[str, float], ds: Dataset,
                        vehicle: Vehicle, ratios: dict[str, float] | None = None,
                        options: DiagnoseOptions | None = None) -> Evaluation:
    """Output-error simulation of a fitted model on validation data, as
    :func:`driveline_id.pipeline.evaluate` (parameters and load fixed, the
    initial state re-estimated), with the first constraint-curvature setting of
    ``state_curvature_tries`` (the nonlinear clutch needs Gauss-Newton), given up where
    its iterates cycle (``FitOptions.stop_cycling``)."""
    opts = options or DiagnoseOptions()
    m = build_model(model_name, gear=ds.gear, vehicle=vehicle,
                    i_t=ratios["i_t"] if ratios else None, i_f=ratios["i_f"] if ratios else None)
    fix = {k: float(v) for k, v in values.items() if k != "l" and k in m.param_names}
    load = float(values.get("l", vehicle.load_from_slope(0.0)))
    cogs = {out: fix[name] for out, name in m.cog_parameters.items() if name in fix}
    if cogs and ds.can_reshift:
        # the cogs are fixed: the data prepared with them at once settle the timing (the
        # fit's second pass, with its NLP built again, is not needed)
        ds = ds.reshifted(cogs)
    # single shooting follows a failure (validate_fold), so a cycling fit gives up: in
    # the traces of 18 diagnoses, of the nonlinear models' fits from a cold start 108
    # converged, none of which it would have stopped, and 15 ran to their limit, 5 of
    # which it stops, 83 iterations early
    fo = FitOptions(discretisation=opts.discretisation, fix=fix, estimate_load=False,
                    cog_passes=2,
                    fixed_loads=[load], state_curvature=opts.state_curvature_tries[0],
                    max_iter=VALIDATION_MAX_ITER, covariance=False, stop_cycling=True)
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            res = fit(model_name, [ds], vehicle=vehicle, options=fo,
                      ratios=[ratios] if ratios else None)
    except (DrvidError, RuntimeError) as exc:
        raise SolverError(f"simulation of {model_name} on {ds.name} failed: {exc}") from None
    d = res.datasets[0]
    return Evaluation(d.t, d.y, res.y_hat[0], res.states[0], m.state_names, d.u,
                      res.cost_per_log[0], res.states[0][0], res.loads[0], m.i_t, m.i_f)


def simulate_single_shooting(model: DrivelineModel, values: dict[str, float], ds: Dataset,
                             x_guess: np.ndarray, discretisation: str = "rk4") -> Evaluation:
    """Output-error simulation on ``ds`` by single shooting: the initial state is
    refined from ``x_guess`` by Gauss-Newton on the weighted residuals (3.2),
    parameters and load fixed. The fallback of :func:`simulate_validation` when
    the multiple-shooting evaluation does not converge (the nonlinear clutch)."""
    p = model.parameter_vector(values)
    N = len(ds.t)
    sub = stable_substeps(model, p, ds.dt, discretisation, np.asarray(x_guess))
    F = discrete_step(model, discretisation, ds.dt, sub).mapaccum("val", N - 1)
    x0 = ca.MX.sym("x0", model.n_states)
    X = ca.horzcat(x0, F(x0, ca.DM(ds.u[:-1]).T, ca.DM(ds.u[1:]).T, ca.DM(p)))
    h = model.reading_function(ds.cog_shift) if model.has_cog_sensors else model.h
    Y = h.map(N)(X, ca.DM(ds.u).T, ca.DM(p))
    sw = np.sqrt(cost_weights(model.i_t, model.i_f)).reshape(3, 1)
    R = ca.vec((ca.DM(ds.y.T) - Y) * ca.repmat(ca.DM(sw), 1, N))
    fr = ca.Function("r", [x0], [R, ca.jacobian(R, x0), X, Y])
    scale = np.maximum(np.abs(np.asarray(x_guess, dtype=float)), 1e-3)

    def fun(z):
        return np.asarray(fr(z * scale)[0]).ravel()

    def jac(z):
        return np.asarray(fr(z * scale)[1]) * scale

    try:
        sol = optimize.least_squares(fun, np.asarray(x_guess, dtype=float) / scale, jac=jac,
                                     method="lm", max_nfev=200)
    except ValueError as exc:     # the simulation from the guess is not finite
        raise SolverError(f"simulation of {model.name} on {ds.name} diverged from its "
                          f"starting state ({exc})") from None
    xo = sol.x * scale
    _, _, Xs, Ys = fr(xo)
    Xs, Ys = np.asarray(Xs).T, np.asarray(Ys).T
    if not (np.all(np.isfinite(Xs)) and np.all(np.isfinite(Ys))):
        raise SolverError(f"simulation of {model.name} on {ds.name} diverged")
    c = cost_32(ds.y, Ys, model.i_t, model.i_f)
    return Evaluation(ds.t, ds.y, Ys, Xs, model.state_names, ds.u, c, xo,
                      float(values.get("l", p[-1])), model.i_t, model.i_f)


def _state_at_start(res: FitResult, d: int, est: Dataset, val: Dataset,
                    discretisation: str) -> np.ndarray:
    """The fitted state carried from the end of the estimation part to the start
    of the validation part (which follows it) by simulation."""
    m = res.models[d]
    p = m.parameter_vector(res.values[d])
    n_used = len(res.datasets[d].t)
    x = res.states[d][-1]
    u = np.concatenate([est.u[n_used - 1:], val.u[:1]])
    if len(u) >= 2:
        t = est.t[0] + est.dt * np.arange(len(u))
        x = simulate(m, p, t, u, x, method=discretisation).x[-1]
    return x


def fit_stage(model_name: str, est: Sequence[Dataset], val: Sequence[Dataset], vehicle: Vehicle,
              init: dict[str, float] | None = None, options: DiagnoseOptions | None = None,
              ratios: Sequence[dict] | None = None, fix: dict[str, float] | None = None,
              max_iter: int | None = None, pool=None) -> Stage:
    """Fit ``model_name`` on each fold's fitted parts (:func:`fit_start_model`) and
    validate it on the others; the folds at once in the worker processes of ``pool``
    if given (the same folds: each is fitted alone)."""
    opts = options or DiagnoseOptions()
    t0 = time.perf_counter()
    parts = fold_parts(est, val, opts.cross_validate)
    common = (model_name, vehicle, init, opts, ratios, fix, max_iter)
    if pool is None or len(parts) < 2:
        folds = [_fit_fold(*part, *common) for part in parts]
    else:
        quiet = (model_name, vehicle, init, replace(opts, progress=None), ratios, fix,
                 max_iter)
        futures = [pool.submit(_fit_fold, *part, *quiet) for part in parts]
        folds = [pool_result(fut, pool, lambda part=part: _fit_fold(*part, *common))
                 for fut, part in zip(futures, parts, strict=True)]
    return Stage(model_name, folds, time.perf_counter() - t0, dict(fix or {}))


def _fit_fold(name: str, fitted: Sequence[Dataset], validated: Sequence[Dataset],
              model_name: str, vehicle: Vehicle, init: dict[str, float] | None,
              opts: DiagnoseOptions, ratios: Sequence[dict] | None,
              fix: dict[str, float] | None, max_iter: int | None) -> Fold:
    """One fold of :func:`fit_stage`: fitted on ``fitted``, validated on ``validated``."""
    res = fit_start_model(model_name, fitted, vehicle, init, opts, ratios, fix,
                          max_iter=max_iter)
    return validate_fold(name, res, fitted, validated, vehicle, opts)
