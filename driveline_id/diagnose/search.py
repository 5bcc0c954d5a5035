"""The search: test every candidate effect, add the best significant one, repeat.

The start (the sensors' timing, then the start model's fit) is :mod:`.start`; how a
step's best candidate becomes a finding, with its evidence and alternatives, is
:mod:`.findings`.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from ..errors import DrvidError
from ..estimate import Dataset, FitResult, available_cores, default_substeps
from ..models import DrivelineModel, build_model, parse_model_name
from ..models.library import all_effects
from ..vehicle import Vehicle
from .candidates import plant_options
from .findings import SOFT_ZONE, Finding, Step, _choose, drop_added_alternatives
from .locate import locate
from .options import PROPELLER_NOTE, DiagnoseOptions
from .options import say as _say
from .stages import (
    Fold,
    RefitLimit,
    RefitStart,
    Stage,
    check_interrupt,
    distinct_curvatures,
    fit_model,
    interruptible,
    pool_result,
    predict_fold_readings,
    readings_at_hand,
    validate_fold,
)
from .start import (
    FLAT_PARAMETER,
    StartPoint,
    _flat_parameter_held_if_needed,
    estimate_timing,
    fit_start,
    search_fix,
)
from .statistics import NOT_RUN_TEST_NAME, Candidate, judge, meets_practical_floor
from .warmstart import extended_name, physical_name, warm_start, warm_states

_log = logging.getLogger(__name__)

# the findings and the start moved to their own modules; their names stay importable here
__all__ = [
    "FLAT_PARAMETER", "SOFT_ZONE", "Diagnosis", "Finding", "REFIT_COST", "Step",
    "diagnose", "physical_name", "test_candidate", "_flat_parameter_held_if_needed",
]


@dataclass
class Diagnosis:
    """Outcome of :func:`diagnose`."""

    start_model: str
    start: Stage
    final: Stage
    findings: list[Finding]
    steps: list[Step]
    options: DiagnoseOptions
    wall_s: float = 0.0
    log_names: list[str] = field(default_factory=list)
    #: the sensor timing the data imply (estimated before the search, held during it)
    sensors: dict = field(default_factory=dict)
    #: parameters held through the search because the start model did not converge with
    #: them free: name -> {"value", "reason"}
    held: dict = field(default_factory=dict)

    @property
    def final_model(self) -> str:
        """The final model's driveline: its name without the sensor reading model."""
        return physical_name(self.final.model_name)

    @property
    def start_physical(self) -> str:
        return physical_name(self.start_model)

    @property
    def untested(self) -> list[str]:
        """Effects not tested in some step because the time budget was spent."""
        return sorted({c.effect for s in self.steps for c in s.candidates if c.untested})

    @property
    def rejected(self) -> list[Candidate]:
        """Candidates of the last round that tested any, not added to the final model."""
        tested = [s for s in self.steps if s.candidates]
        if not tested:
            return []
        last = tested[-1]
        have = all_effects(self.final.model_name)
        return [c for c in last.candidates if c is not last.chosen and c.effect not in have]


def _refit_fold(name: str, effect: str, fold: Fold, vehicle: Vehicle, opts: DiagnoseOptions,
                init: dict, fix: dict, after_m, ratios, limit: RefitLimit,
                errors: list[str], extra_start: RefitStart | None = None) -> FitResult | None:
    """The best refit of the extended model on one fold's fitted parts, warm-started from
    the current model's fit there (values and state trajectories), over the effect's
    starting values, ``extra_start`` (another fit of the extended model: its values, and
    its states where it was fitted on these parts) and the curvature settings."""
    best: FitResult | None = None
    ini_best: dict = {}
    res0 = fold.fit
    # the data as the current model's fit last prepared them (with its cogs): a warm
    # start whose timing has settled needs no second preparation
    fitted = res0.datasets if len(res0.datasets) == len(fold.fitted) else fold.fitted
    starts = list(opts.candidate_starts.get(effect, ({},)))
    other = {k: v for k, v in extra_start.values.items() if k in after_m.param_names
             and k not in fix} if extra_start else {}
    curvatures = distinct_curvatures(
        opts.candidate_curvature.get(effect, opts.state_curvature_tries), after_m)
    runs = [*starts, other] if other else starts
    # several starts are compared on the data as the current model prepared them, and
    # only the best one's sensor timing is then moved on (fit's alternation): the
    # comparison needs none of the others' cog passes
    several = len(runs) > 1
    how_best: tuple = ()        # (X0, curvature) of the best start's refit
    for start in runs:
        if limit.spent():
            errors.append(limit.reason())
            break
        if best is not None and start is not other and \
                _on_the_way(start, ini_best, best.values[0]):
            # the last refit went from its start past this one: it would end there too
            continue
        ini = {**init, **start}
        X0 = None
        if start is other:
            # not the current model's states, which would lead back to its optimum, but
            # the other fit's own (on a gear-1 lag log 38 iterations against 88 cold)
            X0 = extra_start.states_for(name, fitted) if opts.warm_states else None
        elif opts.warm_states:
            X0 = [warm_states(res0.models[d], res0.values[d], res0.states[d], res0.y_hat[d],
                              ds.u, ds.dt, after_m, {**ini, **fix})
                  for d, ds in enumerate(res0.datasets)]
        for n_curv, curv in enumerate(curvatures):
            if limit.spent():
                break
            try:
                # a setting that another follows gives up where its iterates cycle
                res = fit_model(name, fitted, vehicle, ini, opts, ratios, fix, X0,
                                limit=limit, state_curvature=curv, settle_on_best=True,
                                stop_cycling=n_curv < len(curvatures) - 1,
                                cog_passes=1 if several else None)
            except (DrvidError, RuntimeError) as exc:
                check_interrupt()
                errors.append(str(exc))
                continue
            if best is None or res.cost < best.cost:
                best, ini_best, how_best = res, ini, (X0, curv)
            break
    if best is not None and several and not limit.spent():
        X0, curv = how_best
        try:
            best = fit_model(name, fitted, vehicle, ini_best, opts, ratios, fix, X0,
                             limit=limit, state_curvature=curv, settle_on_best=True,
                             stop_cycling=curv != curvatures[-1], resume=best)
        except (DrvidError, RuntimeError) as exc:
            # the best start's first pass stands (its timing as the current model's)
            check_interrupt()
            _log.info("%s: the best start's cog passes failed (%s)", name, exc)
    if best is None and not limit.spent():
        # the warm starts failed: an effect the current model lacks can have pulled its
        # fit far from the extended model's optimum (a 0.2 s sensor lag in gear 14: the
        # warm refit did not converge in 400 iterations, this cold start in 29), so the
        # extended model is started as the start model was, from the vehicle's values
        try:
            best = fit_model(name, fitted, vehicle, {}, opts, ratios, fix, None,
                             limit=limit, max_iter=opts.max_iter_start,
                             settle_on_best=True)
        except (DrvidError, RuntimeError) as exc:
            check_interrupt()
            errors.append(f"{exc} (also from the vehicle's starting values)")
    return best


def _on_the_way(start: dict, last_start: dict, last_end: dict) -> bool:
    """Whether every value of ``start`` lies between where the last refit started and
    where it ended."""
    return all(k in last_start and k in last_end
               and min(last_start[k], last_end[k]) <= v <= max(last_start[k], last_end[k])
               for k, v in start.items())


@dataclass(frozen=True)
class _CandidateSetup:
    """What every fold of one candidate's test starts from: the extended model, its warm
    start from the current model's fit and the parameters held."""

    name: str
    after_m: DrivelineModel
    init: dict
    fix: dict


def _setup_candidate(effect: str, current: Stage, vehicle: Vehicle, opts: DiagnoseOptions
                     ) -> _CandidateSetup | str:
    """The extended model of ``current`` plus ``effect`` with its warm start and held
    parameters, or the reason it cannot be tested."""
    name = extended_name(current.model_name, effect)
    if name is None:
        return "already in the model"
    try:
        after_m = build_model(name, gear=current.model.gear, vehicle=vehicle,
                              i_t=current.model.i_t, i_f=current.model.i_f)
        init = warm_start(current.model, current.values, after_m, vehicle)
        d0 = after_m.default_values()
        fix = dict(current.fixed)
        if FLAT_PARAMETER in fix and \
                current.model.structure["clutch"] != after_m.structure["clutch"]:
            # Model 1's J1 (engine to final drive) is J1 + J2 of the clutch family: held
            # there as the warm start splits it
            fix.pop(FLAT_PARAMETER)
            fix.update({n: init[n] for n in ("J1", "J2") if n in init})
        for n in opts.candidate_fix.get(effect, ()):
            if n in after_m.param_names:
                fix[n] = init.get(n, d0[n])
        return _CandidateSetup(name, after_m, init, fix)
    except DrvidError as exc:
        return f"cannot build the extended model: {exc}"


@dataclass
class _FoldOutcome:
    """One fold of a candidate's test: its validated refit, or why there is none, with
    the IPOPT iterations and seconds it took."""

    fold: Fold | None
    reason: str | None
    iterations: int
    wall_s: float


def _test_fold(effect: str, current: Stage, k: int, setup: _CandidateSetup,
               vehicle: Vehicle, opts: DiagnoseOptions, ratios, limit: RefitLimit
               ) -> _FoldOutcome:
    """Refit the extended model on fold ``k`` of ``current`` within ``limit`` and
    validate it on the fold's other part."""
    t0, used0 = time.perf_counter(), limit.used
    fold = current.folds[k]
    ini = setup.init if k == 0 else \
        {**warm_start(current.model, fold.fit.values[0], setup.after_m, vehicle)}
    errors: list[str] = []
    best = _refit_fold(setup.name, effect, fold, vehicle, opts, ini, setup.fix, setup.after_m,
                       ratios, limit, errors, current.starts.get(effect))

    def outcome(f: Fold | None, reason: str | None) -> _FoldOutcome:
        return _FoldOutcome(f, reason, limit.used - used0, time.perf_counter() - t0)

    if best is None:
        return outcome(None, f"refit failed: {errors[-1] if errors else 'no start'}")
    try:
        # the readings are predicted once the candidate's folds show it above the
        # practical floor (_finish_candidate)
        return outcome(validate_fold(fold.name, best, fold.fitted, fold.validated, vehicle,
                                     opts, fold.noise_models(),
                                     readings=opts.test_below_floor), None)
    except (DrvidError, RuntimeError) as exc:
        return outcome(None, f"simulation on the validation part failed: {exc}")


def _candidate_limit(opts: DiagnoseOptions, time_limit_s: float | None) -> RefitLimit:
    seconds = opts.candidate_time_s if time_limit_s is None else time_limit_s
    return RefitLimit(opts.candidate_iterations,
                      time.perf_counter() + seconds if seconds else None, seconds)


def _finish_candidate(cand: Candidate, current: Stage, setup: _CandidateSetup,
                      outcomes: Sequence[_FoldOutcome], opts: DiagnoseOptions,
                      wall_s: float | None = None) -> Candidate:
    """The candidate judged from its folds' outcomes in fold order: the first without a
    validated refit rejects it, and the folds after it do not count, as in one process
    (``wall_s``: the candidate's time, default its counted folds')."""
    failed = next((i for i, o in enumerate(outcomes) if o.fold is None), None)
    counted = outcomes if failed is None else outcomes[:failed + 1]
    cand.iterations = sum(o.iterations for o in counted)
    cand.wall_s = sum(o.wall_s for o in counted) if wall_s is None else wall_s
    if failed is not None:
        cand.reason = outcomes[failed].reason
        return cand
    cand.stage = Stage(setup.name, [o.fold for o in outcomes], cand.wall_s, setup.fix)
    # a candidate below the practical floor is rejected whatever its predictive gain: its
    # readings (a Kalman predictor and its noise fit per fold) are predicted only above it
    tested = opts.test_below_floor or not all(readings_at_hand(f) for f in cand.stage.folds)
    if not tested and meets_practical_floor(current, cand.stage, opts):
        t0 = time.perf_counter()
        for fold, base in zip(cand.stage.folds, current.folds, strict=True):
            predict_fold_readings(fold, base.noise_models())
        cand.wall_s += time.perf_counter() - t0
        tested = True
    judge(cand, current, opts, tested)
    if cand.effect == "propeller_shaft_flexibility" and not cand.significant:
        cand.reason += "; " + PROPELLER_NOTE
    return cand


def test_candidate(effect: str, current: Stage, vehicle: Vehicle, opts: DiagnoseOptions,
                   ratios: Sequence[dict] | None = None,
                   time_limit_s: float | None = None) -> Candidate:
    """Refit ``current`` plus ``effect`` on every fold, validate it and judge the gain
    (refits stopped after ``opts.candidate_iterations`` IPOPT iterations in all, or
    after ``time_limit_s``, default ``opts.candidate_time_s``)."""
    t0 = time.perf_counter()
    setup = _setup_candidate(effect, current, vehicle, opts)
    cand = Candidate(effect, extended_name(current.model_name, effect))
    if isinstance(setup, str):
        cand.reason = setup
        return cand
    limit = _candidate_limit(opts, time_limit_s)
    outcomes = []
    for k in range(len(current.folds)):
        limit.begin_fold(len(current.folds))
        outcomes.append(_test_fold(effect, current, k, setup, vehicle, opts, ratios, limit))
        if outcomes[-1].fold is None:
            break
    return _finish_candidate(cand, current, setup, outcomes, opts, time.perf_counter() - t0)


def _test_fold_alone(effect: str, current: Stage, k: int, vehicle: Vehicle,
                     opts: DiagnoseOptions, ratios, time_limit_s: float | None
                     ) -> _FoldOutcome:
    """Fold ``k`` of a candidate's test as a task of its own (a worker process): its
    setup, and its share of the candidate's iterations (:meth:`RefitLimit.begin_fold`)."""
    setup = _setup_candidate(effect, current, vehicle, opts)
    limit = _candidate_limit(opts, time_limit_s)
    limit.begin_fold(len(current.folds))
    return _test_fold(effect, current, k, setup, vehicle, opts, ratios, limit)


def _report(opts: DiagnoseOptions, c: Candidate) -> None:
    if c.stage is not None:
        test = (f"p = {c.p_value:.2g}  dBIC {c.delta_bic:9.3g}" if c.test != NOT_RUN_TEST_NAME
                else f"{'(below the floor: not tested)':<28}")
        _say(opts, f"  {c.effect:<28} gap {c.gap:10.4g}  {c.reduction_percent:6.1f} %  "
                   f"{test}  "
                   f"{'significant' if c.significant else '-'}  "
                   f"({c.iterations} iterations, {c.wall_s:.1f} s)")
    else:
        _say(opts, f"  {c.effect:<28} {c.reason} ({c.iterations} iterations, "
                   f"{c.wall_s:.1f} s)")


def _budget_left(opts: DiagnoseOptions, t_search: float) -> float | None:
    """Seconds a candidate may take (None: no limit; <= 0: the budget is spent)."""
    if not opts.time_budget_s:
        return opts.candidate_time_s or None
    left = opts.time_budget_s - (time.perf_counter() - t_search)
    return min(opts.candidate_time_s, left) if opts.candidate_time_s else left


def _untested(e: str, current: Stage, opts: DiagnoseOptions) -> Candidate:
    return Candidate(e, extended_name(current.model_name, e), untested=True,
                     reason=f"not tested: the time budget of {opts.time_budget_s:g} s was "
                            f"spent")


def _test_all(step: Step, current: Stage, vehicle: Vehicle, opts: DiagnoseOptions,
              ratios, t_search: float, pool) -> None:
    """Test every candidate of a step, in the worker processes of ``pool`` if given
    (each gets the time left when it starts; they run at once, so the budget runs out
    later than in one process)."""
    todo = [e for e in opts.candidates if extended_name(current.model_name, e) is not None]
    _say(opts, f"step {step.step}: testing {len(todo)} effects on {current.model_name}")
    if pool is None:
        for e in todo:
            limit = _budget_left(opts, t_search)
            c = (_untested(e, current, opts) if limit is not None and limit <= 0 else
                 test_candidate(e, current, vehicle, opts, ratios, time_limit_s=limit))
            step.candidates.append(c)
            _report(opts, c)
        return
    quiet = replace(opts, progress=None)
    limit = _budget_left(opts, t_search)
    if limit is not None and limit <= 0:
        for e in todo:
            step.candidates.append(_untested(e, current, opts))
            _report(opts, step.candidates[-1])
        return
    # each fold its own task, the slowest candidates' first, so that the workers finish
    # together (a candidate whose refits are long no longer runs its folds one after the
    # other while the other worker waits)
    order = sorted(todo, key=lambda e: -expected_cost(e, current, vehicle, opts))
    setups = {e: _setup_candidate(e, current, vehicle, opts) for e in todo}
    futures = {(e, k): pool.submit(_test_fold_alone, e, current, k, vehicle, quiet, ratios,
                                   limit)
               for e in order if not isinstance(setups[e], str)
               for k in range(len(current.folds))}
    for e in todo:
        cand = Candidate(e, extended_name(current.model_name, e))
        setup = setups[e]
        if isinstance(setup, str):
            cand.reason = setup
        else:
            outcomes = [pool_result(futures[e, k], pool,
                                    lambda e=e, k=k: _test_fold_alone(
                                        e, current, k, vehicle, opts, ratios,
                                        _budget_left(opts, t_search)))
                        for k in range(len(current.folds))]
            cand = _finish_candidate(cand, current, setup, outcomes, opts)
        step.candidates.append(cand)
        _report(opts, cand)


#: relative time of one start of a candidate's refits, both folds with their validation
#: (measured on the sample's 60 s log, a quadratic drag's 2.4 s the unit: the sensor
#: lag 1.6 per start, the propeller shaft's six states 2.3, the backlash's refits 1.2
#: and the nonlinear clutch's 1.3 per RK4 sub-step)
REFIT_COST = {"transmission_sensor_lag": 1.6, "propeller_shaft_flexibility": 2.3,
              "drive_shaft_backlash": 1.2, "clutch_nonlinearity": 1.3}


def expected_cost(effect: str, current: Stage, vehicle: Vehicle,
                  opts: DiagnoseOptions) -> float:
    """Relative time of testing ``effect``: :data:`REFIT_COST` times its starts (the
    effect's starting values, and the sensor-timing fit's for the sensor lag) and, for
    a nonlinear extended model, its RK4 sub-steps per grid step over the current
    model's (a stiff mode takes several, each a whole step's arithmetic; an affine
    model steps with its step matrix whatever its sub-steps). Only the order of the
    tests depends on it."""
    starts = len(opts.candidate_starts.get(effect, ({},))) + bool(current.starts.get(effect))
    cost = REFIT_COST.get(effect, 1.0) * starts
    name = extended_name(current.model_name, effect)
    try:
        ds = current.folds[0].fitted[0]
        after_m = build_model(name, gear=current.model.gear, vehicle=vehicle,
                              i_t=current.model.i_t, i_f=current.model.i_f)
        if after_m.is_linear:
            return cost
        values = warm_start(current.model, current.values, after_m, vehicle)
        sub = [default_substeps(m, m.parameter_vector(
                   {k: x for k, x in v.items() if k in m.param_names}), ds.dt,
                   opts.discretisation)
               for m, v in ((after_m, values), (current.model, current.values))]
    except (DrvidError, KeyError, IndexError, ValueError):
        return cost
    return cost * sub[0] / max(sub[1], 1)


def search_jobs(jobs: int | None, n_candidates: int) -> int:
    """Worker processes of a search: ``jobs``, or if None one per core, at most the
    candidates of a step (more would wait)."""
    if jobs is not None:
        return max(1, int(jobs))
    return max(1, min(available_cores(), n_candidates))


def _process_pool(jobs: int):
    """A pool of ``jobs`` worker processes, or None for one process. Forked where the
    platform can (the workers then need nothing imported again, and a script that
    calls :func:`diagnose` needs no ``__main__`` guard), else spawned."""
    if jobs <= 1:
        return contextlib.nullcontext(None)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from ..estimate import set_interval_threads, worker_threads

    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    # the workers share the cores: each evaluates its shooting intervals in its share
    return ProcessPoolExecutor(max_workers=jobs, mp_context=ctx,
                               initializer=set_interval_threads,
                               initargs=(worker_threads(jobs),))


def _search(current: Stage, val: Sequence[Dataset], vehicle: Vehicle, opts: DiagnoseOptions,
            ratios, t_search: float, pool) -> tuple[list[Finding], list[Step], Stage]:
    """The loop: locate, test every candidate, add the best significant one, repeat."""
    findings: list[Finding] = []
    steps: list[Step] = []
    for k in range(1, opts.max_steps + 2):
        locs = [locate(ev, current.model, current.fit.values[d], vehicle, opts.window_s,
                       opts.flag_factor, val[d].name, opts.filter_hz)
                for d, ev in enumerate(current.evaluations)]
        step = Step(k, current, locs, [])
        steps.append(step)
        if k > opts.max_steps or not any(extended_name(current.model_name, e) is not None
                                         for e in opts.candidates):
            break
        _test_all(step, current, vehicle, opts, ratios, t_search, pool)
        fnd = _choose(step, current, opts)
        if fnd is None:
            break
        findings.append(fnd)
        _say(opts, f"  -> adding {fnd.effect}: gap {current.gap:.4g} -> {fnd.after.gap:.4g} "
                   f"({fnd.candidate.reduction_percent:.1f} %)")
        current = fnd.after
    return findings, steps, current


def diagnose(est: Sequence[Dataset], val: Sequence[Dataset], start_model: str, vehicle: Vehicle,
             *, init: dict[str, float] | None = None, options: DiagnoseOptions | None = None,
             ratios: Sequence[dict] | None = None,
             fix: dict[str, float] | None = None) -> Diagnosis:
    """Run the missing-effect workflow from ``start_model``.

    Parameters
    ----------
    est, val
        Estimation and validation parts of each log (same order).
    start_model
        The model to start from, e.g. ``model1``. With ``options.sensors ==
        "estimate"`` the sensors' cogs are estimated first, the data prepared with
        them, and every model of the search carries the reading model with its cogs
        free from there (:mod:`.sensors`).
    vehicle
        Vehicle config.
    init
        Starting values of the start model (e.g. a params file's).
    options
        :class:`DiagnoseOptions`.
    ratios
        Per log ``{"i_t", "i_f"}`` (a params file's), overriding the vehicle's.
    fix
        Parameters held at these values throughout (e.g. those a params file
        marks ``fixed``).

    Raises
    ------
    SolverError
        The start model itself could not be fitted.
    KeyboardInterrupt
        Ctrl-C: the running fits stop at their next iteration.
    """
    with interruptible():
        return _diagnose(est, val, start_model, vehicle, init=init, options=options,
                         ratios=ratios, fix=fix)


def _diagnose(est: Sequence[Dataset], val: Sequence[Dataset], start_model: str,
              vehicle: Vehicle, *, init: dict[str, float] | None,
              options: DiagnoseOptions | None, ratios: Sequence[dict] | None,
              fix: dict[str, float] | None) -> Diagnosis:
    """:func:`diagnose` inside the Ctrl-C handling: the start, then the search."""
    opts = options or DiagnoseOptions()
    t_all = time.perf_counter()
    start_model = parse_model_name(start_model).canonical
    opts = plant_options(opts, est, val, start_model, vehicle)
    m0 = build_model(start_model, gear=est[0].gear, vehicle=vehicle,
                     i_t=ratios[0]["i_t"] if ratios else None,
                     i_f=ratios[0]["i_f"] if ratios else None)
    sp = StartPoint(start_model, est, val, search_fix(fix, m0), opts)
    n_candidates = sum(extended_name(start_model, e) is not None for e in opts.candidates)
    # the pool from the start: the start model's two folds are fitted in it at once
    with _process_pool(search_jobs(opts.jobs, n_candidates)) as pool:
        if opts.sensors == "estimate" and not m0.has_cog_sensors and \
                all(d.can_reshift for d in (*est, *val)):
            estimate_timing(sp, m0, vehicle, init, ratios)
        start = fit_start(sp, m0, vehicle, init, ratios, pool)
        opts = sp.opts
        t_search = time.perf_counter()
        findings, steps, current = _search(start, sp.val, vehicle, opts, ratios, t_search,
                                           pool)
    drop_added_alternatives(findings)
    return Diagnosis(physical_name(sp.model_name), start, current, findings, steps, opts,
                     wall_s=time.perf_counter() - t_all, sensors=sp.sensors, held=sp.held)
