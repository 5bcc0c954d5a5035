"""The search: test every candidate effect, add the best significant one, repeat."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from concurrent.futures import wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import DrvidError
from ..estimate import Dataset, FitResult
from ..models import OUTPUT_NAMES, build_model, parse_model_name
from ..models.library import COG_PARAMETERS, SENSOR_EFFECTS, all_effects
from ..sensors import sensor_lines
from ..vehicle import Vehicle
from .candidates import plant_options
from .locate import Location, _condition_on, _window_index, ev_dt, locate
from .options import (
    EFFECT_CONDITION,
    EFFECT_PARAMETERS,
    PROPELLER_NOTE,
    DiagnoseOptions,
)
from .sensors import estimate_sensor_timing, split_sensor_timing, start_model_for
from .stages import (
    _INTERRUPT,
    Fold,
    Stage,
    check_interrupt,
    fit_model,
    fit_stage,
    interruptible,
    validate_fold,
)
from .statistics import Candidate, judge
from .warmstart import extended_name, warm_start, warm_states


@dataclass
class Finding:
    """An effect added in one step."""

    step: int
    effect: str
    alternatives: list[str]
    alternatives_reason: str
    evidence: dict
    candidate: Candidate
    before: Stage
    after: Stage
    parameters: dict
    #: what separates the effect from its alternatives, and the test that would
    alternatives_evidence: dict = field(default_factory=dict)

    @property
    def gap_before(self) -> float:
        return self.before.gap

    @property
    def gap_after(self) -> float:
        return self.after.gap

    @property
    def reduction_percent(self) -> float:
        return 100.0 * (1.0 - self.gap_after / self.gap_before) if self.gap_before > 0 else 0.0


@dataclass
class Step:
    """One round of the loop: the model, where it disagrees, every candidate tested."""

    step: int
    stage: Stage
    locations: list[Location]
    candidates: list[Candidate]
    chosen: Candidate | None = None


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


def physical_name(model_name: str) -> str:
    """``model_name`` without the sensor reading effects (``cog_wheel_averaging``)."""
    mn = parse_model_name(model_name)
    return "+".join([mn.base, *(e for e in mn.effects if e not in SENSOR_EFFECTS)])


def _say(opts: DiagnoseOptions, msg: str) -> None:
    if opts.progress is not None:
        opts.progress(msg)


def _refit_fold(name: str, effect: str, fold: Fold, vehicle: Vehicle, opts: DiagnoseOptions,
                init: dict, fix: dict, after_m, ratios, deadline: float | None, limit: float,
                errors: list[str], extra_start: dict | None = None) -> FitResult | None:
    """The best refit of the extended model on one fold's fitted parts, warm-started from
    the current model's fit there (values and state trajectories), over the effect's
    starting values, ``extra_start`` (values of another fit of the extended model) and
    the curvature settings."""
    best: FitResult | None = None
    ini_best: dict = {}
    res0 = fold.fit
    # the data as the current model's fit last prepared them (with its cogs): a warm
    # start whose timing has settled needs no second preparation
    fitted = res0.datasets if len(res0.datasets) == len(fold.fitted) else fold.fitted
    starts = list(opts.candidate_starts.get(effect, ({},)))
    other = {k: v for k, v in extra_start.items() if k in after_m.param_names
             and k not in fix} if extra_start else {}
    for start in [*starts, other] if other else starts:
        if deadline is not None and time.perf_counter() > deadline:
            errors.append(f"time limit of {limit:.3g} s reached")
            break
        if best is not None and start is not other and \
                _on_the_way(start, ini_best, best.values[0]):
            # the last refit went from its start past this one: it would end there too
            continue
        ini = {**init, **start}
        X0 = None
        if opts.warm_states and start is not other:
            X0 = [warm_states(res0.models[d], res0.values[d], res0.states[d], res0.y_hat[d],
                              ds.u, ds.dt, after_m, {**ini, **fix})
                  for d, ds in enumerate(res0.datasets)]
        for curv in opts.candidate_curvature.get(effect, opts.state_curvature_tries):
            if deadline is not None and time.perf_counter() > deadline:
                break
            try:
                res = fit_model(name, fitted, vehicle, ini, opts, ratios, fix, X0,
                                deadline=deadline, state_curvature=curv)
            except (DrvidError, RuntimeError) as exc:
                check_interrupt()
                errors.append(str(exc))
                continue
            if best is None or res.cost < best.cost:
                best, ini_best = res, ini
            break
    if best is None and not (deadline is not None and time.perf_counter() > deadline):
        # the warm starts failed: an effect the current model lacks can have pulled its
        # fit far from the extended model's optimum (a 0.2 s sensor lag in gear 14: the
        # warm refit did not converge in 400 iterations, this cold start in 29), so the
        # extended model is started as the start model was, from the vehicle's values
        try:
            best = fit_model(name, fitted, vehicle, {}, opts, ratios, fix, None,
                             deadline=deadline, max_iter=opts.max_iter_start)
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


def test_candidate(effect: str, current: Stage, vehicle: Vehicle, opts: DiagnoseOptions,
                   ratios: Sequence[dict] | None = None,
                   time_limit_s: float | None = None) -> Candidate:
    """Refit ``current`` plus ``effect`` on every fold, validate it and judge the gain
    (refits stopped after ``time_limit_s``, default ``opts.candidate_time_s``)."""
    name = extended_name(current.model_name, effect)
    cand = Candidate(effect, name)
    if name is None:
        cand.reason = "already in the model"
        return cand
    t0 = time.perf_counter()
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
    except DrvidError as exc:
        cand.reason = f"cannot build the extended model: {exc}"
        return cand
    errors: list[str] = []
    limit = opts.candidate_time_s if time_limit_s is None else time_limit_s
    deadline = t0 + limit if limit else None
    folds = []
    for fold in current.folds:
        ini = {**warm_start(current.model, fold.fit.values[0], after_m, vehicle)} \
            if fold is not current.folds[0] else init
        best = _refit_fold(name, effect, fold, vehicle, opts, ini, fix, after_m, ratios,
                           deadline, limit, errors, current.starts.get(effect))
        if best is None:
            cand.reason = f"refit failed: {errors[-1] if errors else 'no start'}"
            cand.wall_s = time.perf_counter() - t0
            return cand
        noise = [r.noise if r is not None else None for r in fold.readings]
        try:
            folds.append(validate_fold(fold.name, best, fold.fitted, fold.validated, vehicle,
                                       opts, noise))
        except (DrvidError, RuntimeError) as exc:
            cand.reason = f"simulation on the validation part failed: {exc}"
            cand.wall_s = time.perf_counter() - t0
            return cand
    cand.stage = Stage(name, folds, time.perf_counter() - t0, fix)
    cand.wall_s = cand.stage.wall_s
    judge(cand, current, opts)
    if effect == "propeller_shaft_flexibility" and not cand.significant:
        cand.reason += "; " + PROPELLER_NOTE
    return cand


def _effect_parameters(effect: str, st: Stage) -> dict:
    m = st.model
    out = {}
    for n in EFFECT_PARAMETERS[effect]:
        if n in m.param_names:
            out[n] = {"value": float(st.values[n]), "std": float(st.fit.std[0].get(n, 0.0)),
                      "unit": m.spec(n).unit}
            if n in st.fit.fixed_names:
                out[n]["fixed"] = True
    return out


def _evidence(cand: Candidate, before: Step, opts: DiagnoseOptions) -> dict:
    """Where the added effect showed: channel with the largest cost drop (or, when the
    total fell less than ``min_reduction_percent``, the channel whose part fell most),
    the windows it cleared, the operating condition."""
    effect, after = cand.effect, cand.stage
    cb, ca_ = before.stage.channel_cost, after.channel_cost
    if cand.reduction_percent >= opts.min_reduction_percent:
        channel = max(OUTPUT_NAMES, key=lambda c: cb[c] - ca_[c])
    else:
        channel = max(OUTPUT_NAMES, key=lambda c: cand.channel_reduction_percent[c])
    # the log where the gap shrank most
    best_d, best_drop = 0, -np.inf
    for d, (e0, e1) in enumerate(zip(before.stage.evaluations, after.evaluations, strict=True)):
        drop = e0.cost - e1.cost
        if drop > best_drop:
            best_d, best_drop = d, drop
    loc = before.locations[best_d]
    ev1 = after.evaluations[best_d]
    cw = loc.channels[channel]
    c = OUTPUT_NAMES.index(channel)
    r1 = ev1.y - ev1.y_hat
    idx = _window_index(ev1.t, cw.edges)
    e1 = np.array([float(np.sum(r1[i, c] ** 2)) * ev_dt(ev1) for i in idx])
    drop = cw.energy - e1
    cleared = cw.flagged & (e1 < 0.5 * cw.energy)
    if not np.any(cleared):
        order = np.argsort(-drop)[:3]
        cleared = np.zeros_like(cw.flagged)
        cleared[order[drop[order] > 0]] = True
    windows = [[round(float(a), 2), round(float(b), 2)]
               for (a, b), f in zip(cw.edges, cleared, strict=True) if f]
    cond = loc.conditions.get(EFFECT_CONDITION.get(effect, ""), {})
    if "mask" in cond:
        text = _condition_on(cond, channel, loc.residual, loc.channels)["text"]
    else:
        text = cond.get("text", "")
    if effect == "transmission_sensor_lag":
        text = "phase lag vs engine speed: " + text
    ev = {"channel": channel, "windows_s": windows, "condition": text}
    if len(before.stage.evaluations) > 1:
        ev["log"] = loc.log
    ev["channel_gap_before"] = round(cb[channel], 6)
    ev["channel_gap_after"] = round(ca_[channel], 6)
    return ev


#: candidates that make a soft zone near zero torque, in the drive shaft or in the clutch
SOFT_ZONE = ("drive_shaft_backlash", "clutch_nonlinearity", "clutch_flexibility")


def _separating_evidence(best: Candidate, others: Sequence[Candidate], step: Step) -> dict:
    """What tells a drive-shaft backlash from a soft clutch stage when both explain about
    the same: where the misfit sits (drive-shaft torque near zero vs clutch torque in
    the soft stage), which channel each candidate improves, and the manoeuvre that
    separates them."""
    names = {best.effect, *(c.effect for c in others)}
    if "drive_shaft_backlash" not in names or not names & {"clutch_nonlinearity",
                                                          "clutch_flexibility"}:
        return {}
    loc = step.locations[0] if step.locations else None
    out: dict = {"channel_reduction_percent": {
        c.effect: {k: round(v, 1) for k, v in c.channel_reduction_percent.items()}
        for c in (best, *others) if c.effect in SOFT_ZONE}}
    if loc is not None:
        for key, where in (("drive_shaft_torque_zero", "drive shaft"),
                           ("clutch_torque_low", "clutch")):
            cond = loc.conditions.get(key)
            if cond is not None:
                out[f"misfit_at_low_{where.replace(' ', '_')}_torque"] = cond.get("text", "")
    out["manoeuvre"] = (
        "a slow torque reversal (pedal from drive to coast over 2-3 s) at constant speed in "
        "two gears: a drive-shaft play shows as a jump of the wheel speed against the "
        "transmission speed when the drive-shaft torque crosses zero, at the same wheel "
        "torque in both gears; a soft clutch stage as engine-transmission slip when the "
        "clutch torque is small, at the same engine torque in both gears (the drive-shaft "
        "torque for a given clutch torque grows with the ratio)")
    return out


def _choose(step: Step, current: Stage, opts: DiagnoseOptions) -> Finding | None:
    """The best significant candidate of a step as a finding, with the alternatives the
    data cannot tell from it; None if no candidate is significant."""
    sig = sorted((c for c in step.candidates if c.significant),
                 key=lambda c: -c.reduction_percent)
    if not sig:
        return None
    best = sig[0]
    step.chosen = best
    close = [c for c in sig[1:]
             if c.reduction_percent > opts.indistinct_ratio * best.reduction_percent]
    alts = [c.effect for c in close]
    reason = ""
    if alts:
        reason = ("the data cannot tell these apart: gap reductions "
                  + ", ".join(f"{c.effect} {c.reduction_percent:.1f} %"
                              for c in sig if c.effect in [best.effect, *alts])
                  + f" (within {100 * (1 - opts.indistinct_ratio):.0f} % of each other)")
    if best.effect == "propeller_shaft_flexibility":
        reason = (reason + "; " if reason else "") + PROPELLER_NOTE.replace(
            "the drive-shaft k and c of the current model absorb it",
            "a different drive-shaft k, c may explain the same data")
    assert best.stage is not None
    return Finding(step.step, best.effect, alts, reason, _evidence(best, step, opts), best,
                   current, best.stage, _effect_parameters(best.effect, best.stage),
                   _separating_evidence(best, close, step))


def _report(opts: DiagnoseOptions, c: Candidate) -> None:
    if c.stage is not None:
        _say(opts, f"  {c.effect:<28} gap {c.gap:10.4g}  {c.reduction_percent:6.1f} %  "
                   f"p = {c.p_value:.2g}  dBIC {c.delta_bic:9.3g}  "
                   f"{'significant' if c.significant else '-'}  ({c.wall_s:.1f} s)")
    else:
        _say(opts, f"  {c.effect:<28} {c.reason} ({c.wall_s:.1f} s)")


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
    # the slowest first, so that the workers finish together
    order = sorted(todo, key=lambda e: -REFIT_COST.get(e, 1.0))
    futures = dict(zip(order, (pool.submit(test_candidate, e, current, vehicle, quiet, ratios,
                                           limit) for e in order), strict=True))
    for e in todo:
        fut = futures[e]
        try:
            while not fut.done():
                # a Ctrl-C that reached this process only stops the workers too
                if _INTERRUPT.is_set():
                    for f in futures.values():
                        f.cancel()
                    for proc in list(getattr(pool, "_processes", {}).values()):
                        proc.terminate()
                    raise KeyboardInterrupt
                wait([fut], timeout=0.2)
            c = fut.result()
        except BrokenProcessPool:
            # a worker died (memory, a signal): test this candidate here instead
            c = test_candidate(e, current, vehicle, opts, ratios,
                               time_limit_s=_budget_left(opts, t_search))
        step.candidates.append(c)
        _report(opts, c)


#: relative time of a candidate's refits (measured on 60 s logs: backlash starts twice
#: and is nonlinear, the nonlinear clutch adds two states)
REFIT_COST = {"drive_shaft_backlash": 4.0, "clutch_nonlinearity": 3.0,
              "propeller_shaft_flexibility": 2.0}


def _process_pool(jobs: int):
    """A pool of ``jobs`` worker processes, or None for one process. Forked where the
    platform can (the workers then need nothing imported again, and a script that
    calls :func:`diagnose` needs no ``__main__`` guard), else spawned."""
    if jobs <= 1:
        return contextlib.nullcontext(None)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    return ProcessPoolExecutor(max_workers=jobs, mp_context=ctx)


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
    opts = options or DiagnoseOptions()
    t_all = time.perf_counter()
    start_model = parse_model_name(start_model).canonical
    opts = plant_options(opts, est, val, start_model, vehicle)
    m0 = build_model(start_model, gear=est[0].gear, vehicle=vehicle,
                     i_t=ratios[0]["i_t"] if ratios else None,
                     i_f=ratios[0]["i_f"] if ratios else None)
    default_fixed = {sp.name for sp in m0.parameters if sp.fixed_by_default}
    fix = {k: float(v) for k, v in (fix or {}).items() if k in m0.param_names
           and k not in default_fixed and k != "l"}
    sensors: dict = {}
    sensor_values: dict[str, float] = {}
    held_flat: dict = {}
    if opts.sensors == "estimate" and not m0.has_cog_sensors and \
            all(d.can_reshift for d in (*est, *val)):
        _say(opts, f"estimating the speed sensors' timing with "
                   f"{start_model_for(start_model, 'estimate')} ...")
        try:
            (cogs, sensors, sensor_values), held_flat = _flat_parameter_held_if_needed(
                lambda fx: estimate_sensor_timing(est, start_model, vehicle, fit_model, init,
                                                  opts, ratios, fx), m0, fix, init, opts)
            fix = {**fix, **{k: v["value"] for k, v in held_flat.items()}}
        except DrvidError as exc:
            # the search can still run with the config's timing; the account says so
            sensors = {"error": f"the sensors' timing could not be estimated ({exc}); the "
                                f"vehicle config's cogs are used"}
            _say(opts, "  " + sensors["error"])
        else:
            for line in sensor_lines(sensors):
                _say(opts, "  " + line)
            held, free = split_sensor_timing(sensors, cogs, vehicle)
            opts = replace(opts, candidates=tuple(e for e in opts.candidates
                                                  if e not in SENSOR_EFFECTS))
            if free:
                # every model reads through cog-wheel sensors: the cogs the data determine
                # free (from the config's counts, each fit moving the data's timing with
                # them), the others held
                start_model = parse_model_name(start_model + "+cog_wheel_averaging").canonical
                fix = {**fix, **{COG_PARAMETERS[o]: n for o, n in held.items()}}
    _say(opts, f"fitting the start model {start_model} ...")
    try:
        current, more = _flat_parameter_held_if_needed(
            lambda fx: fit_stage(start_model, est, val, vehicle, init, opts, ratios, fx,
                                 max_iter=opts.max_iter_start), m0, fix, init, opts)
        held_flat = {**held_flat, **more}
        fix = {**fix, **{k: v["value"] for k, v in more.items()}}
    except DrvidError as exc:
        if "cog_wheel_averaging" not in parse_model_name(start_model).effects:
            raise
        check_interrupt()
        # the cogs free made the start model's fit fail: the data prepared with the
        # estimated timing, which the search then holds
        plain = physical_name(start_model)
        _say(opts, f"  {start_model} did not converge ({exc}); the sensors' estimated "
                   f"timing is held")
        sensors = {**sensors, "note": f"the cogs were held at the estimate: {start_model} "
                                      f"did not converge with them free"}
        est = [d.reshifted(cogs) for d in est]
        val = [d.reshifted(cogs) for d in val]
        start_model = plain
        current = fit_stage(start_model, est, val, vehicle, init, opts, ratios, fix,
                            max_iter=opts.max_iter_start)
    _say(opts, f"  {start_model}: validation gap {current.gap:.4g} per sample "
               f"({current.wall_s:.1f} s)")
    if sensor_values:
        # the sensor-timing fit is a fit of the start model with the sensor lag
        current.starts["transmission_sensor_lag"] = sensor_values
    start = current
    t_search = time.perf_counter()
    findings: list[Finding] = []
    steps: list[Step] = []
    with _process_pool(opts.jobs) as pool:
        findings, steps, current = _search(current, val, vehicle, opts, ratios, t_search, pool)
    # an alternative that a later step added was a separate effect
    added = {f.effect for f in findings}
    for f in findings:
        if any(a in added for a in f.alternatives):
            f.alternatives = [a for a in f.alternatives if a not in added]
            if not f.alternatives:
                f.alternatives_reason = ""
                f.alternatives_evidence = {}
    return Diagnosis(physical_name(start_model), start, current, findings, steps, opts,
                     wall_s=time.perf_counter() - t_all, sensors=sensors, held=held_flat)


#: held when the start model does not converge with it free: in the top gears the
#: engine-side inertia seen at the wheel, J1 i^2, is a percent of J2; the data barely
#: determine it, and a model that misses an effect wanders along it (with b1 and k)
#: without meeting the continuity constraints
FLAT_PARAMETER = "J1"


def _flat_parameter_held_if_needed(run, m0, fix: dict, init: dict | None,
                             opts: DiagnoseOptions) -> tuple[object, dict]:
    """``run(fix)``; if it does not converge, again with :data:`FLAT_PARAMETER` held at its
    start value. Returns the result and what was held (name -> value and reason)."""
    try:
        return run(fix), {}
    except DrvidError as exc:
        check_interrupt()
        name = FLAT_PARAMETER
        if m0.base != "model1" or name in fix or "time limit" in str(exc):
            raise
        value = float((init or {}).get(name, m0.default_values()[name]))
        ratio = m0.i_t * m0.i_f
        share = value * ratio ** 2 / max(float(m0.default_values().get("J2", 0.0)), 1e-12)
        reason = (f"{name} is held at {value:g} {m0.spec(name).unit} through the search: "
                  f"seen at the wheel it is {100 * share:.2g} % of the vehicle's inertia J2 "
                  f"(J1 i^2, i = {ratio:.3g}), too little for these data to determine")
        cause = f"the fit did not converge with {name} free ({exc})"
        _say(opts, f"  {cause}; {reason}")
        out = run({**fix, name: value})
        return out, {name: {"value": value, "unit": m0.spec(name).unit, "reason": reason,
                            "cause": cause}}
