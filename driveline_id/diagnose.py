"""The missing-effect workflow (DESIGN section 7): locate, test, add, repeat.

Thesis chapter 3 does it by hand: Model 1 first, then the transmission sensor
filter (3.6) because the transmission speed lags the engine speed (fig. 3.12),
then the clutch because the misfit sits where the clutch torque is near zero
(fig. 3.15). :func:`diagnose` makes that a loop:

1. **Fit** the current model on the estimation part of each log (the start
   model too, warm-started from a params file if there is one, so that the
   gaps before and after a step come from the same procedure) and
   **simulate** it on the validation part (:func:`simulate_validation`, the
   output-error simulation of :func:`driveline_id.pipeline.evaluate`:
   parameters and load fixed, initial state re-estimated). The *gap* is the
   validation cost (3.2) per sample.
2. **Locate** the disagreement (:func:`locate`): residual per channel and per
   time window (``window_s``, 2 s); windows whose residual energy exceeds
   ``flag_factor`` (2) times the channel's median are *flagged*. Operating
   conditions that tell effects apart are evaluated per sample and reported
   with the share of the time they hold, the ratio of the residual energy
   while they hold to the rest, and the flagged windows they hold in:

   =============================  ===================================================
   condition                      effect it points to
   =============================  ===================================================
   drive-shaft torque near zero   ``drive_shaft_backlash`` (2.53): k, c times the
   or changing sign               fitted ``drive_shaft_torsion`` state
   clutch torque in the soft      ``clutch_nonlinearity`` (fig. 3.15): u - J_m
   stage of the clutch spring     d(omega_m)/dt below k_c1 theta_c1
   transmission residual follows  ``transmission_sensor_lag`` (fig. 3.12): a lag
   -d/dt of the transmission      alpha makes e_t ~ -alpha dy_t/dt with the levels
   speed                          matched; alpha read by fitting 1/(1 + alpha s)
                                  to the model output
   residual grows with wheel      ``quadratic_air_drag`` (2.52): correlation of the
   speed squared                  wheel residual with the part of w^2 a linear drag
                                  and the load cannot take
   a second peak in the residual  another flexibility (``propeller_shaft_flexibility``,
   spectrum                       ``clutch_flexibility``), against the model's own
                                  resonances
   =============================  ===================================================

3. **Test** every effect of DESIGN section 3 not yet in the model
   (:func:`test_candidate`): refit the extended model on the estimation part,
   warm-started from the current fit (values: :func:`warm_start`; state
   trajectory: :func:`warm_states`), and measure its gap on the validation
   part. Refits are made robust and bounded in time: the backlash width is
   started narrow and wide (the dead zone makes the cost multimodal in it),
   Gauss-Newton in the states is tried before the estimator's exact state
   curvature, a fit that does not converge is repeated with the drive-shaft
   damping held first, and a candidate's refits stop after
   ``candidate_time_s``; the whole search stops after ``time_budget_s``, and
   the candidates it did not reach are listed as not tested. The propeller
   shaft is tested with k_p, c_p at the vehicle's values (J_f, b_f are fixed
   anyway): below 6 Hz only its series connection with the drive shaft is
   identifiable.
4. **Add** the best significant effect, say where it showed (the channel whose
   part of the cost fell most, the flagged windows the effect cleared, the
   operating condition on that channel), and repeat until no candidate is
   significant or ``max_steps`` effects have been added.

The significance test
---------------------
A candidate is significant when both hold:

* **Statistical:** an F-test on the *validation* residuals,
  ``F = ((C0 - C1) / q) / (C1 / (N_eff - q))`` with C0, C1 the validation
  costs (3.2) before and after, q the number of free parameters the effect
  adds (at least 1: an effect whose parameters are fixed at known physical
  values, like the clutch spring of Model 3, still changes the structure),
  and ``p = 1 - F_cdf(F; q, N_eff - q)`` below ``alpha_level`` (0.01). The
  residuals are oversampled (100 Hz grid from ~12 Hz logs) and low-pass
  filtered (6 Hz), so neighbouring samples are far from independent:
  ``N_eff = N_val / tau`` with tau the integrated autocorrelation time of the
  cost-weighted validation residuals of the *extended* model (under the null
  hypothesis both models leave the same noise; under the alternative the
  current model's residual also holds the misfit under test, a slow drift
  whose correlation would count the noise as far fewer samples than it is:
  on a log with a hidden quadratic drag p = 0.015 that way, 1e-27 this way).
  Validation data were not used in the refit, so a candidate with more freedom
  gains nothing there by fitting noise.
* **Practical:** the gap must shrink by at least ``min_reduction_percent``
  (10 %), or shrink and one channel's part of it by at least
  ``min_channel_reduction_percent`` (25 %). The total is mostly the channel
  with the largest noise floor; in the top gears that is the engine speed (the
  torque between logging instants), and a quadratic drag that halved the wheel
  channel's part moved the total by 2 %. Real logs, and the cog-wheel sensors
  of the synthetic logger, always carry small unmodelled effects
  (quantisation, the averaging of a sensor over one cog interval, the
  smoothing of the resampling) that an F-test on thousands of samples may call
  significant; an effect worth adding must explain a visible part of the
  disagreement. On synthetic logs (60-120 s) without a missing effect no candidate
  shrank the gap by more than about 1 %, nor a channel's part by more than
  about 10 % (the wheel channel of a top-gear log, 1 % of its gap); the
  weakest hidden effect of the tests, the nonlinear clutch, shrinks it by
  15-30 %.

A third check guards against a gain that is not the effect's: a candidate
whose own parameter (the sensor lag alpha, the backlash width alpha_b, the drag
coefficient c_w) lies within ``NULL_Z`` (2) standard deviations of its
no-effect value is rejected, since then the better refit of the other
parameters shrank the gap (a lag-free backlash log gave a 20 % "sensor lag" at
alpha = 0.005 +- 0.006 s that way).

Beside the test each candidate gets an information criterion, the BIC change
``N_eff ln(C1 / C0) + q ln(N_eff)`` on the validation data (:func:`delta_bic`),
reported, not used to decide: the F-test states its error rate, the BIC does
not.

Effects the data cannot tell apart
----------------------------------
When two significant candidates reduce the gap by similar amounts (the
smaller reduction more than ``indistinct_ratio`` (80 %) of the larger), the
finding names the best one and lists the other under ``alternatives`` with the
reason; if a later step adds that alternative too, it was a separate effect
and is taken off the list. This is the usual answer for a nonlinear clutch:
``clutch_nonlinearity`` brings the flexible clutch with it (Model 3 is
Model 2 plus the two-stage spring), and the linear clutch alone explains most
of what the nonlinear one does. A flexible propeller shaft is, by
construction, hard to tell from the drive shaft's own k and c: with a small
final-drive inertia the two shafts act as one spring and one damper in
series, (3.4)-(3.5), so the current model's k, c absorb it and its refit
gains nothing; the account says so when ``propeller_shaft_flexibility`` is
rejected, and names the series equivalence as the caveat if it is found.

A candidate whose refit fails (solver error) is recorded as rejected with
the reason.
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy import optimize, stats
from scipy import signal as sps

from .errors import DrvidError, SolverError
from .estimate import (
    Dataset,
    FitOptions,
    FitResult,
    autocorrelation_time,
    cost_32,
    cost_weights,
    fit,
)
from .models import EFFECTS, OUTPUT_NAMES, DrivelineModel, build_model, parse_model_name
from .pipeline import Evaluation
from .simulate import discrete_step, simulate, stable_substeps
from .vehicle import Vehicle

SCHEMA = "drvid.diagnosis/1"
#: iterations of the multiple-shooting validation simulation (only x0 is free: a few
#: suffice when it converges at all)
VALIDATION_MAX_ITER = 60
#: parameters held in the first stage of a fit that does not converge in one go
STAGED_HOLD = ("c", "c_d")
#: IPOPT options of every diagnose fit: no watchdog steps (in the top gears a watchdog
#: trial step can take the states to 1e40, after which one iteration runs for minutes);
#: stop at an "acceptable" point once ten iterates in a row are within 1e-3 and the
#: cost changes by less than 1e-6 (a Model 3 refit in gear 14 crawled at a cost
#: constant to six digits for 300 iterations; the gaps compared here differ by percent)
REFIT_IPOPT = {"watchdog_shortened_iter_trigger": 0, "acceptable_tol": 1e-3,
               "acceptable_iter": 10, "acceptable_obj_change_tol": 1e-6}
#: and of a warm-started refit
WARM_IPOPT = {"mu_init": 1e-4}
#: a residual spectrum peak counts as a resonance above this times the band's median
PEAK_PROMINENCE = 10.0

#: parameters that belong to each effect (reported with a finding)
EFFECT_PARAMETERS = {
    "transmission_sensor_lag": ("alpha",),
    "propeller_shaft_flexibility": ("k_p", "c_p", "J_f", "b_f"),
    "clutch_flexibility": ("k_c", "c_c"),
    "clutch_nonlinearity": ("k_c1", "k_c2", "theta_c1", "theta_c2", "c_c"),
    "drive_shaft_backlash": ("alpha_b",),
    "quadratic_air_drag": ("c_w",),
}

#: the parameter of an effect and its value when the effect is absent: a candidate whose
#: fitted value cannot be told from that (fewer than ``NULL_Z`` std away) did not explain
#: the gap itself, a better refit of the other parameters did
EFFECT_NULL = {
    "transmission_sensor_lag": ("alpha", 0.0),
    "drive_shaft_backlash": ("alpha_b", 0.0),
    "quadratic_air_drag": ("c_w", 0.0),
}
NULL_Z = 2.0

#: the operating condition that points to each effect (key into Location.conditions)
EFFECT_CONDITION = {
    "transmission_sensor_lag": "phase_lag",
    "propeller_shaft_flexibility": "second_resonance",
    "clutch_flexibility": "second_resonance",
    "clutch_nonlinearity": "clutch_torque_low",
    "drive_shaft_backlash": "drive_shaft_torque_zero",
    "quadratic_air_drag": "high_speed",
}

#: why the propeller shaft hides in the drive shaft (thesis section 3.4.2)
PROPELLER_NOTE = ("with a small final-drive inertia a flexible propeller shaft acts as a "
                  "spring and a damper in series with the drive shaft, thesis (3.4)-(3.5): "
                  "the drive-shaft k and c of the current model absorb it")


@dataclass
class DiagnoseOptions:
    """Settings of :func:`diagnose`.

    Attributes
    ----------
    max_steps
        Most effects added.
    window_s
        Length of the residual windows [s].
    flag_factor
        A window is flagged when its residual energy exceeds this times the
        channel's median window energy.
    alpha_level
        Significance level of the F-test.
    min_reduction_percent
        Smallest validation-gap reduction [%] that counts as a finding.
    min_channel_reduction_percent
        Or: smallest reduction [%] of one channel's part of the gap, with the
        total gap shrinking too.
    indistinct_ratio
        Two significant candidates whose reductions are within this ratio
        (smaller / larger) are reported as alternatives.
    candidates
        Effects to test (default: all of DESIGN section 3).
    discretisation
        ``rk4`` or ``euler``.
    max_iter
        IPOPT iteration limit per refit.
    candidate_fix
        Parameters held at the vehicle's values when an effect is tested, by
        effect. Default: the propeller shaft's k_p, c_p (with J_f, b_f, fixed
        by the model already): below the 6 Hz analysis band only the series
        connection with the drive shaft is identifiable, (3.4)-(3.5), and the
        drive shaft's k, c stay free, so the candidate tests the structure.
    candidate_starts
        Starting values tried for an effect's own parameters (the refit with
        the lowest estimation cost is kept): the backlash width from a narrow
        and a wide start, since a dead zone makes the cost multimodal in it.
    max_iter_start
        IPOPT iteration limit of the start model's fit.
    candidate_time_s
        Time limit of one candidate's refits [s] (0: none), checked at every
        IPOPT iteration; a candidate stopped by it is rejected with that reason.
    time_budget_s
        Time limit of the whole diagnosis after the start model's fit [s] (0:
        none): each candidate gets at most what is left, and candidates not
        reached are listed as not tested (the account then says that the
        search was incomplete).
    state_curvature_tries
        Constraint-curvature settings tried in turn for a refit until one
        converges (``FitOptions.state_curvature``): Gauss-Newton first, which
        converges fast for the nonlinear clutch, then the estimator's default.
    warm_states
        Start the refit's state trajectory from the current fit's (mapped to
        the new states, :func:`warm_states`).
    filter_hz
        Low-pass cutoff of the data [Hz]: the residual spectrum is searched below it.
    progress
        Called with one line of text per candidate and step (the CLI prints
        it on stderr).
    """

    max_steps: int = 3
    window_s: float = 2.0
    flag_factor: float = 2.0
    alpha_level: float = 0.01
    min_reduction_percent: float = 10.0
    min_channel_reduction_percent: float = 25.0
    indistinct_ratio: float = 0.8
    candidates: Sequence[str] = EFFECTS
    discretisation: str = "rk4"
    max_iter: int = 100
    candidate_fix: dict[str, tuple[str, ...]] = field(
        default_factory=lambda: {"propeller_shaft_flexibility": ("k_p", "c_p")})
    candidate_starts: dict[str, tuple[dict[str, float], ...]] = field(
        default_factory=lambda: {"drive_shaft_backlash": ({"alpha_b": 0.005},
                                                          {"alpha_b": 0.02})})
    max_iter_start: int = 300
    candidate_time_s: float = 60.0
    time_budget_s: float = 240.0
    state_curvature_tries: tuple[bool | None, ...] = (False, None)
    warm_states: bool = True
    filter_hz: float | None = 6.0
    progress: Callable[[str], None] | None = None


# --------------------------------------------------------------------------------------
# a fitted and validated model
# --------------------------------------------------------------------------------------
@dataclass
class Stage:
    """A model fitted on the estimation parts and simulated on the validation parts."""

    model_name: str
    fit: FitResult
    evaluations: list[Evaluation]
    wall_s: float = 0.0
    fixed: dict[str, float] = field(default_factory=dict)   # held besides the defaults

    @property
    def model(self) -> DrivelineModel:
        return self.fit.models[0]

    @property
    def values(self) -> dict[str, float]:
        return self.fit.values[0]

    @property
    def cost(self) -> float:
        """Validation cost (3.2), summed over the logs."""
        return float(sum(e.cost for e in self.evaluations))

    @property
    def n(self) -> int:
        return int(sum(e.n for e in self.evaluations))

    @property
    def gap(self) -> float:
        """Validation cost (3.2) per sample."""
        return self.cost / max(1, self.n)

    @property
    def channel_cost(self) -> dict[str, float]:
        """Validation cost (3.2) per sample, split by channel (weighted as in (3.2))."""
        tot = np.zeros(3)
        for e in self.evaluations:
            r = e.y - e.y_hat
            tot += np.sum(r * r, axis=0) * cost_weights(e.i_t, e.i_f)
        return dict(zip(OUTPUT_NAMES, (tot / max(1, self.n)).tolist(), strict=True))

    @property
    def fit_percent(self) -> dict[str, float]:
        """Validation fit % per channel (of the first log when there are several)."""
        if len(self.evaluations) == 1:
            return self.evaluations[0].fit_percent
        num = np.zeros(3)
        den = np.zeros(3)
        for e in self.evaluations:
            num += np.sum((e.y - e.y_hat) ** 2, axis=0)
            den += np.sum((e.y - e.y.mean(axis=0)) ** 2, axis=0)
        return dict(zip(OUTPUT_NAMES, (100 * (1 - np.sqrt(num / den))).tolist(), strict=True))

    @property
    def free_count(self) -> int:
        return len(self.fit.free_names)

    def weighted_residuals(self) -> list[np.ndarray]:
        """Per log (N, 3) residuals times sqrt of the (3.2) weights."""
        return [(e.y - e.y_hat) * np.sqrt(cost_weights(e.i_t, e.i_f)) for e in self.evaluations]


def fit_model(model_name: str, est: Sequence[Dataset], vehicle: Vehicle,
              init: dict[str, float] | None = None, options: DiagnoseOptions | None = None,
              ratios: Sequence[dict] | None = None, fix: dict[str, float] | None = None,
              initial_states: Sequence[np.ndarray] | None = None,
              max_iter: int | None = None, deadline: float | None = None,
              state_curvature: bool | None = None) -> FitResult:
    """Fit ``model_name`` on the estimation parts ``est`` (warm start ``init``,
    parameters ``fix`` held), stopped at ``deadline`` (a ``time.perf_counter()``
    value; None for no limit).

    A fit that does not converge is repeated in two stages: with the
    drive-shaft damping (``STAGED_HOLD``) held at its starting value, then
    with everything free from that solution (in the top gears the damping is
    poorly conditioned and IPOPT otherwise wanders around the optimum)."""
    opts = options or DiagnoseOptions()
    m = build_model(model_name, gear=est[0].gear, vehicle=vehicle,
                    i_t=ratios[0]["i_t"] if ratios else None,
                    i_f=ratios[0]["i_f"] if ratios else None)
    init = {k: float(v) for k, v in (init or {}).items() if k in m.param_names and k != "l"}
    fix = {k: float(v) for k, v in (fix or {}).items() if k in m.param_names and k != "l"}
    def late() -> bool:
        return deadline is not None and time.perf_counter() > deadline

    def watch(it: int, cost: float, viol: float) -> None:
        # IPOPT calls this every iteration; an exception stops it (User_Requested_Stop)
        if late():
            raise _OverTimeError("time limit")

    def run(ini: dict, fx: dict, states) -> FitResult:
        ip = dict(REFIT_IPOPT)
        if states is not None:
            # a warm start sits near the optimum: a large barrier parameter would push
            # parameters that rest on a bound (a drag near 0) far inside and lose it
            ip.update(WARM_IPOPT)
        if deadline is not None:
            # a safety net beside the per-iteration check
            ip["max_wall_time"] = max(1.0, deadline - time.perf_counter())
        fo = FitOptions(discretisation=opts.discretisation, init=ini, fix=fx,
                        max_iter=max_iter or opts.max_iter, progress=watch,
                        state_curvature=state_curvature,
                        initial_states=list(states) if states else None, ipopt=ip)
        return fit(model_name, list(est), vehicle=vehicle, options=fo,
                   ratios=list(ratios) if ratios else None)

    # CasADi prints the traceback of a stopped callback on stderr: keep it out of
    # the user's terminal
    with contextlib.redirect_stderr(io.StringIO()):
        try:
            try:
                return run(init, fix, initial_states)
            except SolverError:
                if late():
                    raise
                # staged start: the drive-shaft damping, poorly conditioned in the top
                # gears, held first, then freed from that solution
                held = {n: init.get(n, m.default_values()[n]) for n in STAGED_HOLD
                        if n in m.param_names and n not in fix}
                if not held:
                    raise
                first = run(init, {**fix, **held}, initial_states)
                ini2 = {k: v for k, v in first.values[0].items() if k != "l"}
                return run(ini2, fix, first.states)
        except SolverError as exc:
            if late():
                raise SolverError(f"estimation stopped at the time limit ({exc})") from None
            raise


class _OverTimeError(Exception):
    """Raised in the IPOPT iteration callback when a refit runs over its time limit."""


def validate_fit(res: FitResult, val: Sequence[Dataset], vehicle: Vehicle,
                 options: DiagnoseOptions | None = None, fix: dict[str, float] | None = None,
                 wall_s: float = 0.0, est: Sequence[Dataset] | None = None) -> Stage:
    """Simulate a fit on the validation parts ``val`` (output error, x0 re-estimated).

    If the multiple-shooting evaluation fails and the estimation parts ``est``
    (which the validation parts follow) are given, the state at the end of the
    estimation fit is carried over and refined by single shooting."""
    opts = options or DiagnoseOptions()
    t0 = time.perf_counter()
    evals = []
    for d, ds in enumerate(val):
        try:
            ev = simulate_validation(res.model_name, res.values[d], ds, vehicle,
                                     res.models[d].ratios, opts)
        except SolverError:
            if est is None:
                raise
            x0 = _state_at_start(res, d, est[d], ds, opts.discretisation)
            ev = simulate_single_shooting(res.models[d], res.values[d], ds, x0,
                                          opts.discretisation)
        evals.append(ev)
    return Stage(res.model_name, res, evals, wall_s + time.perf_counter() - t0,
                 dict(fix or {}))


def simulate_validation(model_name: str, values: dict[str, float], ds: Dataset,
                        vehicle: Vehicle, ratios: dict[str, float] | None = None,
                        options: DiagnoseOptions | None = None) -> Evaluation:
    """Output-error simulation of a fitted model on validation data, as
    :func:`driveline_id.pipeline.evaluate` (parameters and load fixed, the
    initial state re-estimated), with the first constraint-curvature setting of
    ``state_curvature_tries`` (the nonlinear clutch needs Gauss-Newton)."""
    opts = options or DiagnoseOptions()
    m = build_model(model_name, gear=ds.gear, vehicle=vehicle,
                    i_t=ratios["i_t"] if ratios else None, i_f=ratios["i_f"] if ratios else None)
    fix = {k: float(v) for k, v in values.items() if k != "l" and k in m.param_names}
    load = float(values.get("l", vehicle.load_from_slope(0.0)))
    fo = FitOptions(discretisation=opts.discretisation, fix=fix, estimate_load=False,
                    fixed_loads=[load], state_curvature=opts.state_curvature_tries[0],
                    max_iter=VALIDATION_MAX_ITER)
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
    Y = model.g.map(N)(X, ca.DM(p))
    sw = np.sqrt(cost_weights(model.i_t, model.i_f)).reshape(3, 1)
    R = ca.vec((ca.DM(ds.y.T) - Y) * ca.repmat(ca.DM(sw), 1, N))
    fr = ca.Function("r", [x0], [R, ca.jacobian(R, x0), X, Y])
    scale = np.maximum(np.abs(np.asarray(x_guess, dtype=float)), 1e-3)

    def fun(z):
        return np.asarray(fr(z * scale)[0]).ravel()

    def jac(z):
        return np.asarray(fr(z * scale)[1]) * scale

    sol = optimize.least_squares(fun, np.asarray(x_guess, dtype=float) / scale, jac=jac,
                                 method="lm", max_nfev=200)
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
              max_iter: int | None = None) -> Stage:
    """Fit ``model_name`` on ``est`` and simulate it on ``val``."""
    t0 = time.perf_counter()
    res = fit_model(model_name, est, vehicle, init, options, ratios, fix, max_iter=max_iter)
    return validate_fit(res, val, vehicle, options, fix, time.perf_counter() - t0, est)


# --------------------------------------------------------------------------------------
# candidates and warm starts
# --------------------------------------------------------------------------------------
def extended_name(model_name: str, effect: str) -> str | None:
    """Canonical name of ``model_name`` plus ``effect``, or None if it has it already."""
    mn = parse_model_name(model_name)
    have = set(mn.effects)
    if mn.base in ("model2", "model3"):
        have.add("clutch_flexibility")
    if mn.base == "model3":
        have.add("clutch_nonlinearity")
    if effect in have:
        return None
    return parse_model_name(model_name + "+" + effect).canonical


def warm_start(before: DrivelineModel, values: dict[str, float], after: DrivelineModel,
               vehicle: Vehicle) -> dict[str, float]:
    """Starting values for ``after`` from a fit of ``before``.

    Same-named parameters keep their values. From the Model 1 family to the
    clutch family (Model 2/3) the inertias and frictions are split at the
    clutch: J1 = J_m of the vehicle, J2 = (J1 - J_m) i_t^2 (the vehicle's J2 if
    that is below a quarter of it), J3 = J2,
    k_d = k, c_d = c, b2 = b1 i_t^2, b3 = b2. When a propeller shaft is added,
    the drive shaft starts where the series connection (3.4)-(3.5) of it and
    the propeller shaft equals the current drive shaft. When the quadratic air
    drag is added, the linear air-drag part leaves the wheel friction (2.52).
    """
    init = {k: float(v) for k, v in values.items() if k in after.param_names and k != "l"}
    it, i_f = after.i_t, after.i_f
    if not before.structure["clutch"] and after.structure["clutch"]:
        jm = float(vehicle.physical["J_m"])
        j1 = float(values["J1"])
        d = after.default_values()
        init["J1"] = jm
        # the split is meaningless when the fitted J1 is not above J_m (a soft clutch
        # makes Model 1's lumped inertia small): then the vehicle's value
        j2 = (j1 - jm) * it**2
        init["J2"] = j2 if j2 > 0.25 * d["J2"] else d["J2"]
        init["J3"] = float(values["J2"])
        init["k_d"] = float(values["k"])
        init["c_d"] = float(values["c"])
        init["b2"] = max(float(values["b1"]), 1e-3) * it**2
        init["b3"] = float(values["b2"])
        for n in ("J2", "b2"):
            if n not in after.param_names:
                init.pop(n, None)
    if after.structure["propeller"] and not before.structure["propeller"]:
        d = after.default_values()
        kname, cname = ("k_d", "c_d") if after.structure["clutch"] else ("k", "c")
        k = init.get(kname, d[kname])
        c = init.get(cname, d[cname])
        kp = init.get("k_p", d["k_p"]) * i_f**2
        cp = init.get("c_p", d["c_p"]) * i_f**2
        if kp > 1.5 * k:
            kd = k * kp / (kp - k)
            init[kname] = kd
            # low-frequency damping of the series connection:
            # c = (c_p' k_d^2 + c_d k_p'^2) / (k_p' + k_d)^2, primes referred to the wheel
            cd = (c * (kp + kd) ** 2 - cp * kd**2) / kp**2
            if cd > 0.5 * c:
                init[cname] = cd
        # the final drive leaves the first (or second) inertia
        jname = "J2" if after.structure["clutch"] else "J1"
        scale = 1.0 / i_f**2 if after.structure["clutch"] else 1.0 / (it * i_f) ** 2
        if jname in init:
            init[jname] = max(init[jname] - d["J_f"] * scale, 0.5 * init[jname])
    if after.structure["quadratic_drag"] and not before.structure["quadratic_drag"]:
        tr = vehicle.truck
        bname = "b3" if after.structure["clutch"] else "b2"
        lin = tr["c_w"] * tr["A_a"] * tr["rho_a"] * tr["r_w"] ** 3
        if bname in init:
            init[bname] = max(init[bname] - lin, 0.1 * init[bname])
    return init


def warm_states(before: DrivelineModel, values: dict[str, float], X: np.ndarray,
                y_hat: np.ndarray, u: np.ndarray, dt: float, after: DrivelineModel,
                init: dict[str, float]) -> np.ndarray:
    """State trajectory guess for ``after`` from the fitted trajectory ``X`` of ``before``.

    Same-named states are copied. A new torsion carries the torque the current
    fit puts through that part of the chain: a propeller shaft in series takes
    its share of the drive-shaft torsion (3.4), a clutch the torque
    u - J1 d(omega_m)/dt, a backlash widens the torsion by alpha_b. A sensor
    state starts at the fitted transmission output.
    """
    names_b = before.state_names
    names_a = after.state_names
    N = X.shape[0]
    out = np.zeros((N, len(names_a)))
    col = {n: X[:, k] for k, n in enumerate(names_b)}
    wm = col["theta_m_dot"]
    if "theta_t_dot" not in col:
        col["theta_t_dot"] = wm / before.i_t
    if "theta_p_dot" not in col:
        col["theta_p_dot"] = col["theta_t_dot"]
    kb = values.get("k_d", values.get("k"))
    M_d = kb * col["drive_shaft_torsion"]          # wheel-side drive-shaft torque
    p = after.default_values()
    p.update(init)
    kd = p.get("k_d", p.get("k"))
    for j, n in enumerate(names_a):
        if n == "drive_shaft_torsion":
            phi = M_d / kd
            if "alpha_b" in p and p["alpha_b"] > 0:
                phi = phi + np.sign(phi) * p["alpha_b"]
            out[:, j] = phi
        elif n == "propeller_torsion":
            out[:, j] = M_d / (after.i_f * p["k_p"])
        elif n == "clutch_torsion":
            if "clutch_torsion" in col and before.base == after.base:
                out[:, j] = col["clutch_torsion"]
                continue
            if "clutch_torsion" in col and "k_c" in values:
                Mc = values["k_c"] * col["clutch_torsion"]
            else:
                Mc = u[:N] - p["J1"] * np.gradient(wm, dt)
            if after.base == "model3":
                out[:, j] = _clutch_angle(Mc, p)
            else:
                out[:, j] = Mc / p["k_c"]
        elif n == "transmission_sensor":
            out[:, j] = col.get("transmission_sensor", y_hat[:N, 1])
        elif n in col:
            out[:, j] = col[n]
    return out


def _clutch_angle(M: np.ndarray, p: dict) -> np.ndarray:
    """Inverse of the piecewise-linear clutch spring (2.48) (without the end stop)."""
    k1, k2, t1 = p["k_c1"], p["k_c2"], p["theta_c1"]
    m1 = k1 * t1
    a = np.abs(M)
    x = np.where(a <= m1, a / k1, t1 + (a - m1) / k2)
    return np.sign(M) * x


@dataclass
class Candidate:
    """One effect tested in one step."""

    effect: str
    model_name: str | None
    stage: Stage | None = None
    q: int = 0                      # free parameters added
    statistic: float = float("nan")
    p_value: float = float("nan")
    n_eff: float = float("nan")
    #: BIC(extended) - BIC(current) on the validation data with N_eff samples
    #: (negative: the extended model is preferred); reported beside the F-test
    delta_bic: float = float("nan")
    reduction_percent: float = float("nan")
    #: validation-gap reduction [%] per channel
    channel_reduction_percent: dict[str, float] = field(default_factory=dict)
    significant: bool = False
    reason: str = ""
    wall_s: float = 0.0
    untested: bool = False          # not reached within the time budget

    @property
    def gap(self) -> float:
        return self.stage.gap if self.stage is not None else float("nan")


def effective_samples(stages: Sequence[Stage]) -> tuple[float, float]:
    """(N_eff, tau): validation samples over the largest energy-weighted integrated
    autocorrelation time of the stages' weighted residuals."""
    taus = []
    for st in stages:
        num = den = 0.0
        for r in st.weighted_residuals():
            for c in range(3):
                w = float(np.sum(r[:, c] ** 2))
                num += autocorrelation_time(r[:, c], max_lag=1000) * w
                den += w
        taus.append(num / den if den > 0 else 1.0)
    tau = max(taus) if taus else 1.0
    n = stages[0].n
    return n / tau, tau


def f_test(c0: float, c1: float, q: int, n_eff: float) -> tuple[float, float]:
    """F statistic and p-value of the cost reduction c0 -> c1 by q parameters."""
    q = max(1, int(q))
    d2 = max(1.0, n_eff - q)
    if not (np.isfinite(c0) and np.isfinite(c1)) or c1 <= 0:
        return float("nan"), float("nan")
    F = ((c0 - c1) / q) / (c1 / d2)
    p = float(stats.f.sf(F, q, d2)) if F > 0 else 1.0
    return float(F), p


def delta_bic(c0: float, c1: float, q: int, n_eff: float) -> float:
    """BIC change N_eff ln(C1 / C0) + q ln(N_eff) of adding q parameters (Gaussian
    residuals of unknown variance; negative favours the larger model)."""
    if not (np.isfinite(c0) and np.isfinite(c1)) or c0 <= 0 or c1 <= 0 or n_eff <= 1:
        return float("nan")
    return float(n_eff * math.log(c1 / c0) + max(1, int(q)) * math.log(n_eff))


# --------------------------------------------------------------------------------------
# locating the disagreement
# --------------------------------------------------------------------------------------
@dataclass
class ChannelWindows:
    """Residual energy per window of one channel of one log."""

    channel: str
    edges: np.ndarray                # (W, 2) window start/end [s]
    energy: np.ndarray               # (W,) sum of squared residuals [rad^2/s^2 s]
    flagged: np.ndarray              # (W,) bool

    @property
    def flagged_windows(self) -> list[list[float]]:
        return [[round(float(a), 2), round(float(b), 2)]
                for (a, b), f in zip(self.edges, self.flagged, strict=True) if f]


@dataclass
class Location:
    """Where a model disagrees with one log's validation part."""

    log: str
    t: np.ndarray
    residual: np.ndarray                          # (N, 3) y - y_hat
    channel_share: dict[str, float]               # share of the cost (3.2) per channel
    channels: dict[str, ChannelWindows]
    conditions: dict[str, dict]                   # name -> {window: (W,) bool, text, score}

    def main_channel(self) -> str:
        return max(self.channel_share, key=self.channel_share.get)


def _windows(t: np.ndarray, window_s: float) -> np.ndarray:
    """Windows of ``window_s`` from the first sample on; a remainder shorter than half
    a window joins the last one."""
    t0, t1 = float(t[0]), float(t[-1])
    n = max(1, int(math.floor((t1 - t0) / window_s + 1e-9)))
    edges = [[t0 + k * window_s, t0 + (k + 1) * window_s] for k in range(n)]
    rest = t1 - edges[-1][1]
    if rest >= 0.5 * window_s:
        edges.append([edges[-1][1], t1])
    else:
        edges[-1][1] = t1
    return np.array(edges)


def _window_index(t: np.ndarray, edges: np.ndarray) -> list[np.ndarray]:
    out = []
    for k, (a, b) in enumerate(edges):
        last = k == len(edges) - 1
        out.append(np.nonzero((t >= a) & ((t <= b) if last else (t < b)))[0])
    return out


def _drive_shaft_torque(ev: Evaluation, model: DrivelineModel, values: dict) -> np.ndarray:
    names = ev.state_names
    phi = ev.states[:, names.index("drive_shaft_torsion")]
    dt = float(ev.t[1] - ev.t[0])
    dphi = np.gradient(phi, dt)
    k = values.get("k_d", values.get("k"))
    c = values.get("c_d", values.get("c"))
    return k * phi + c * dphi


def _clutch_torque(ev: Evaluation, vehicle: Vehicle) -> np.ndarray:
    """Torque through the clutch, u - J_m d(omega_m)/dt from the measured engine speed."""
    dt = float(ev.t[1] - ev.t[0])
    return ev.u - float(vehicle.physical["J_m"]) * np.gradient(ev.y[:, 0], dt)


def _sensor_lag(y: np.ndarray, y_hat: np.ndarray, dt: float, max_s: float = 0.5) -> float:
    """Time constant [s] of the first-order filter 1/(1 + alpha s) that, applied to
    the model output ``y_hat``, best matches the measurement ``y`` (least squares,
    bounded scalar search); 0 when the measurement does not lag."""
    y0 = float(y_hat[0])

    def sse(alpha: float) -> float:
        if alpha <= 1e-6:
            f = y_hat
        else:
            a = math.exp(-dt / alpha)
            f = sps.lfilter([1.0 - a], [1.0, -a], y_hat - y0) + y0
        e = y - f
        e = e - e.mean()
        return float(np.dot(e, e))

    res = optimize.minimize_scalar(sse, bounds=(0.0, max_s), method="bounded",
                                   options={"xatol": 1e-4})
    a = float(res.x)
    return a if sse(a) < sse(0.0) else 0.0


def _model_resonances(model: DrivelineModel, values: dict) -> list[float]:
    """Frequencies [Hz] of the model's oscillatory modes (linearised)."""
    try:
        A = model.linearise(values)[0]
        lam = np.linalg.eigvals(A)
    except (DrvidError, np.linalg.LinAlgError, RuntimeError):
        return []
    f = sorted({round(abs(x.imag) / (2 * math.pi), 3) for x in lam if x.imag > 1e-6})
    return f


def _dilate(mask: np.ndarray, n: int) -> np.ndarray:
    """``mask`` widened by ``n`` samples on either side."""
    if n <= 0 or not np.any(mask):
        return mask
    k = np.ones(2 * n + 1)
    return np.convolve(mask.astype(float), k, mode="same") > 0


def _condition(name: str, mask: np.ndarray, channel: str, what: str, r: np.ndarray,
               idx: list[np.ndarray], channels: dict, **extra) -> dict:
    """Summary of an operating condition: how much of the time it holds, how much
    larger the channel's residual energy is while it holds, and in how many of
    the flagged windows it holds."""
    out = {"name": name, "channel": channel, "what": what, "mask": mask,
           "window": np.array([bool(np.any(mask[i])) for i in idx])}
    out.update(extra)
    out.update(_condition_on(out, channel, r, channels))
    return out


def _condition_on(cond: dict, channel: str, r: np.ndarray, channels: dict) -> dict:
    """Figures and text of a condition measured on ``channel``'s residual."""
    mask = cond["mask"]
    c = OUTPUT_NAMES.index(channel)
    e2 = r[:, c] ** 2
    share = float(np.mean(mask)) if mask.size else 0.0
    if 0 < share < 1:
        ratio = float(np.mean(e2[mask]) / max(np.mean(e2[~mask]), 1e-300))
    else:
        ratio = float("nan")
    flags = channels[channel].flagged
    k, nf = int(np.sum(flags & cond["window"])), int(np.sum(flags))
    text = cond["what"]
    if np.isfinite(ratio):
        text += (f" ({100 * share:.0f} % of the time): {channel} residual energy there "
                 f"{ratio:.1f}x the rest")
    if nf:
        text += f"; in {k} of {nf} flagged {channel} windows"
    return {"time_share": share, "energy_ratio": ratio, "flagged_with": k, "flagged": nf,
            "text": text}


def locate(ev: Evaluation, model: DrivelineModel, values: dict, vehicle: Vehicle,
           window_s: float = 2.0, flag_factor: float = 2.0, name: str = "log",
           filter_hz: float | None = 6.0) -> Location:
    """Locate the disagreement of a simulated model with one log's validation part.

    Residuals per channel and per window (``window_s``); windows above
    ``flag_factor`` times the channel's median energy are flagged. The operating
    conditions of DESIGN section 7 are evaluated per sample (widened by 0.25 s,
    since a misfit follows its cause) and described by the share of the time
    they hold, the ratio of the residual energy while they hold to the rest,
    and the flagged windows they hold in (see the module docstring).
    """
    t, y, yh = ev.t, ev.y, ev.y_hat
    r = y - yh
    dt = ev_dt(ev)
    w = cost_weights(ev.i_t, ev.i_f)
    share_raw = np.sum(r * r, axis=0) * w
    share = dict(zip(OUTPUT_NAMES, (share_raw / max(share_raw.sum(), 1e-300)).tolist(),
                     strict=True))
    edges = _windows(t, window_s)
    idx = _window_index(t, edges)
    channels = {}
    for c, ch in enumerate(OUTPUT_NAMES):
        en = np.array([float(np.sum(r[i, c] ** 2)) * dt for i in idx])
        med = float(np.median(en)) if en.size else 0.0
        channels[ch] = ChannelWindows(ch, edges, en, en > flag_factor * med)
    widen = int(round(0.25 / dt))
    conds: dict[str, dict] = {}

    # drive-shaft torque near zero / changing sign (backlash)
    if "drive_shaft_torsion" in ev.state_names:
        Md = _drive_shaft_torque(ev, model, values)
        scale = max(float(np.percentile(np.abs(Md), 95)), 1e-9)
        near = np.abs(Md) < 0.1 * scale
        cross = np.zeros_like(near)
        cross[1:] = np.sign(Md[1:]) != np.sign(Md[:-1])
        mask = _dilate(near | cross, widen)
        conds["drive_shaft_torque_zero"] = _condition(
            "drive_shaft_torque_zero", mask, "wheel_speed",
            f"drive-shaft torque near zero (< {0.1 * scale:.0f} Nm) or changing sign", r, idx,
            channels)
    # clutch torque in the soft stage of the clutch spring (clutch nonlinearity)
    Mc = _clutch_torque(ev, vehicle)
    ph = vehicle.physical
    m_soft = float(ph.get("k_c1", 1500.0) * ph.get("theta_c1", 0.04))
    mask = _dilate(np.abs(Mc) < m_soft, widen)
    conds["clutch_torque_low"] = _condition(
        "clutch_torque_low", mask, "engine_speed",
        f"clutch torque below {m_soft:.0f} Nm, the soft stage k_c1 theta_c1 of the clutch "
        f"spring", r, idx, channels)
    # phase lag of the transmission channel: e_t ~ -alpha dy_t/dt (sensor lag)
    dyt = np.gradient(yh[:, 1], dt)
    lag = _sensor_lag(y[:, 1], yh[:, 1], dt)
    ok = np.std(r[:, 1]) > 0 and np.std(dyt) > 0
    rr = float(np.corrcoef(r[:, 1], -dyt)[0, 1]) if ok else 0.0
    level = float(np.mean(r[:, 1]) / max(np.std(r[:, 1]), 1e-12))
    mask = np.abs(dyt) > float(np.percentile(np.abs(dyt), 67))
    conds["phase_lag"] = _condition(
        "phase_lag", mask, "transmission_speed",
        f"transmission residual against -d/dt of the transmission speed: r = {rr:+.2f}, "
        f"i.e. the measurement lags the model by {lag:.3f} s with levels matched (mean "
        f"residual {level:+.2f} std); fast changes", r, idx, channels,
        lag_s=lag, correlation=rr, level_offset=level)
    # wheel residual growing with wheel speed squared (quadratic air drag)
    ws = y[:, 2]
    X = np.column_stack([np.ones_like(ws), ws])
    q2 = ws**2 - X @ np.linalg.lstsq(X, ws**2, rcond=None)[0]
    rw = r[:, 2]
    rq = float(np.corrcoef(rw, q2)[0, 1]) if np.std(q2) > 0 and np.std(rw) > 0 else 0.0
    hi = float(np.percentile(ws, 67))
    conds["high_speed"] = _condition(
        "high_speed", ws > hi, "wheel_speed",
        f"wheel residual against wheel speed squared beyond a linear drag: r = {rq:+.2f}; "
        f"wheel speed above {hi:.1f} rad/s", r, idx, channels, correlation=rq)
    # a second resonance in the residual spectrum (another flexibility)
    res_hz = _model_resonances(model, values)
    peaks: dict[str, float] = {}
    prominence: dict[str, float] = {}
    fs = 1.0 / dt
    top = filter_hz or 6.0
    for c, ch in enumerate(OUTPUT_NAMES):
        nper = min(len(r), int(round(8.0 * fs)))
        if nper < 16:
            continue
        f, P = sps.welch(r[:, c] - r[:, c].mean(), fs=fs, nperseg=nper)
        band = (f > 0.3) & (f < top)
        if np.any(band):
            k = int(np.argmax(np.where(band, P, -1)))
            peaks[ch] = float(f[k])
            prominence[ch] = float(P[k] / max(np.median(P[band]), 1e-300))
    peak = peaks.get("engine_speed", float("nan"))
    # a peak stands out of the residual spectrum (not the top of a noise floor) and lies
    # away from the model's own resonances
    far = bool(res_hz) and bool(np.isfinite(peak)) and \
        prominence.get("engine_speed", 0.0) > PEAK_PROMINENCE and \
        min(abs(peak - f0) for f0 in res_hz) > 0.5
    text = ("residual spectrum peaks at "
            + ", ".join(f"{n.split('_')[0]} {v:.2f} Hz" for n, v in peaks.items())
            + " (model resonance " + ", ".join(f"{v:.2f}" for v in res_hz) + " Hz)"
            + ("; a second resonance in the engine residual" if far else ""))
    conds["second_resonance"] = {"name": "second_resonance", "channel": "engine_speed",
                                 "window": np.zeros(len(edges), dtype=bool), "peaks_hz": peaks,
                                 "prominence": prominence,
                                 "model_resonances_hz": res_hz, "separate": far,
                                 "text": text}
    return Location(name, t, r, share, channels, conds)


def ev_dt(ev: Evaluation) -> float:
    return float(ev.t[1] - ev.t[0])


# --------------------------------------------------------------------------------------
# findings and the loop
# --------------------------------------------------------------------------------------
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
    n_eff_note: str = ""
    wall_s: float = 0.0
    log_names: list[str] = field(default_factory=list)

    @property
    def final_model(self) -> str:
        return self.final.model_name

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
        have = set(parse_model_name(self.final_model).effects)
        fm = parse_model_name(self.final_model).base
        if fm in ("model2", "model3"):
            have.add("clutch_flexibility")
        if fm == "model3":
            have.add("clutch_nonlinearity")
        return [c for c in last.candidates if c is not last.chosen and c.effect not in have]


def _say(opts: DiagnoseOptions, msg: str) -> None:
    if opts.progress is not None:
        opts.progress(msg)


def _added_free(before: Stage, after: Stage) -> int:
    return max(0, len(after.fit.free_names) - len(before.fit.free_names))


def test_candidate(effect: str, current: Stage, est: Sequence[Dataset], val: Sequence[Dataset],
                   vehicle: Vehicle, opts: DiagnoseOptions,
                   ratios: Sequence[dict] | None = None,
                   time_limit_s: float | None = None) -> Candidate:
    """Refit ``current`` plus ``effect`` and test the validation-gap reduction
    (refits stopped after ``time_limit_s``, default ``opts.candidate_time_s``)."""
    name = extended_name(current.model_name, effect)
    cand = Candidate(effect, name)
    if name is None:
        cand.reason = "already in the model"
        return cand
    t0 = time.perf_counter()
    try:
        after_m = build_model(name, gear=est[0].gear, vehicle=vehicle,
                              i_t=current.model.i_t, i_f=current.model.i_f)
        init = warm_start(current.model, current.values, after_m, vehicle)
        d0 = after_m.default_values()
        fix = dict(current.fixed)
        for n in opts.candidate_fix.get(effect, ()):
            if n in after_m.param_names:
                fix[n] = init.get(n, d0[n])
    except DrvidError as exc:
        cand.reason = f"cannot build the extended model: {exc}"
        return cand
    best: FitResult | None = None
    errors = []
    limit = opts.candidate_time_s if time_limit_s is None else time_limit_s
    deadline = t0 + limit if limit else None
    for start in opts.candidate_starts.get(effect, ({},)):
        if deadline is not None and time.perf_counter() > deadline:
            errors.append(f"time limit of {limit:.3g} s reached")
            break
        ini = {**init, **start}
        X0 = None
        if opts.warm_states:
            X0 = [warm_states(current.fit.models[d], current.fit.values[d], current.fit.states[d],
                              current.fit.y_hat[d], ds.u, ds.dt, after_m, {**ini, **fix})
                  for d, ds in enumerate(current.fit.datasets)]
        for curv in opts.state_curvature_tries:
            if deadline is not None and time.perf_counter() > deadline:
                break
            try:
                res = fit_model(name, est, vehicle, ini, opts, ratios, fix, X0,
                                deadline=deadline, state_curvature=curv)
            except (DrvidError, RuntimeError) as exc:
                errors.append(str(exc))
                continue
            if best is None or res.cost < best.cost:
                best = res
            break
    if best is None:
        cand.reason = f"refit failed: {errors[-1] if errors else 'no start'}"
        cand.wall_s = time.perf_counter() - t0
        return cand
    try:
        st = validate_fit(best, val, vehicle, opts, fix, est=est)
    except (DrvidError, RuntimeError) as exc:
        cand.reason = f"simulation on the validation part failed: {exc}"
        cand.wall_s = time.perf_counter() - t0
        return cand
    cand.stage = st
    cand.wall_s = time.perf_counter() - t0
    judge(cand, current, opts)
    if effect == "propeller_shaft_flexibility" and not cand.significant:
        cand.reason += "; " + PROPELLER_NOTE
    return cand


def judge(cand: Candidate, current: Stage, opts: DiagnoseOptions) -> None:
    """The test of a refitted candidate against ``current`` (module docstring, "The
    significance test"): fills in q, N_eff, F, p, delta BIC, the reductions, whether it
    is significant and why."""
    st = cand.stage
    cand.q = _added_free(current, st)
    # the noise's correlation from the extended model: the current model's residual
    # also holds the misfit under test, whose slow drift is not noise
    n_eff, _tau = effective_samples([st])
    cand.n_eff = n_eff
    cand.statistic, cand.p_value = f_test(current.cost, st.cost, cand.q, n_eff)
    cand.delta_bic = delta_bic(current.cost, st.cost, cand.q, n_eff)
    cand.reduction_percent = 100.0 * (1.0 - st.gap / current.gap) if current.gap > 0 else 0.0
    cb, ca_ = current.channel_cost, st.channel_cost
    cand.channel_reduction_percent = {ch: 100.0 * (1.0 - ca_[ch] / cb[ch]) if cb[ch] > 0 else 0.0
                                      for ch in OUTPUT_NAMES}
    best_ch = max(OUTPUT_NAMES, key=lambda ch: cand.channel_reduction_percent[ch])
    stat_ok = np.isfinite(cand.p_value) and cand.p_value < opts.alpha_level
    # the total gap is mostly the channel with the largest noise floor (in the top gears
    # the engine's, from the torque between logging instants): an effect that shows in
    # another channel counts when it takes that channel's part down as much
    prac_ok = cand.reduction_percent > 0 and (
        cand.reduction_percent >= opts.min_reduction_percent
        or cand.channel_reduction_percent[best_ch] >= opts.min_channel_reduction_percent)
    cand.significant = bool(stat_ok and prac_ok)
    if not stat_ok:
        cand.reason = f"not significant (p = {cand.p_value:.3g} >= {opts.alpha_level:g})"
    elif not prac_ok:
        cand.reason = (f"gap shrinks only {cand.reduction_percent:.1f} % "
                       f"(< {opts.min_reduction_percent:g} %; on {best_ch} "
                       f"{cand.channel_reduction_percent[best_ch]:.1f} % "
                       f"< {opts.min_channel_reduction_percent:g} %)")
    else:
        cand.reason = "significant"
    null = EFFECT_NULL.get(cand.effect)
    if cand.significant and null is not None and null[0] in st.fit.free_names:
        name_, v0 = null
        v, sd = float(st.values[name_]), float(st.fit.std[0].get(name_, float("nan")))
        z = abs(v - v0) / sd if sd > 0 else float("inf")
        if np.isfinite(z) and z < NULL_Z:
            cand.significant = False
            cand.reason = (f"its own parameter {name_} = {v:.3g} +- {sd:.2g} "
                           f"{st.model.spec(name_).unit} is {z:.1f} std from {v0:g} (no "
                           f"effect): the gap fell ({cand.reduction_percent:.1f} %) through "
                           f"the refit of the other parameters")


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
    cond = loc.conditions.get(EFFECT_CONDITION[effect], {})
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
        The model to start from, e.g. ``model1``.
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
    """
    opts = options or DiagnoseOptions()
    t_all = time.perf_counter()
    start_model = parse_model_name(start_model).canonical
    _say(opts, f"fitting the start model {start_model} ...")
    m0 = build_model(start_model, gear=est[0].gear, vehicle=vehicle,
                     i_t=ratios[0]["i_t"] if ratios else None,
                     i_f=ratios[0]["i_f"] if ratios else None)
    default_fixed = {sp.name for sp in m0.parameters if sp.fixed_by_default}
    fix = {k: float(v) for k, v in (fix or {}).items() if k in m0.param_names
           and k not in default_fixed and k != "l"}
    current = fit_stage(start_model, est, val, vehicle, init, opts, ratios, fix,
                        max_iter=opts.max_iter_start)
    _say(opts, f"  {start_model}: validation gap {current.gap:.4g} per sample "
               f"({current.wall_s:.1f} s)")
    start = current
    t_search = time.perf_counter()
    findings: list[Finding] = []
    steps: list[Step] = []
    for k in range(1, opts.max_steps + 2):
        locs = [locate(ev, current.model, current.fit.values[d], vehicle, opts.window_s,
                       opts.flag_factor, val[d].name, opts.filter_hz)
                for d, ev in enumerate(current.evaluations)]
        step = Step(k, current, locs, [])
        steps.append(step)
        if k > opts.max_steps:
            break
        todo = [e for e in opts.candidates if extended_name(current.model_name, e) is not None]
        if not todo:
            break
        _say(opts, f"step {k}: testing {len(todo)} effects on {current.model_name}")
        for e in todo:
            limit = None
            if opts.time_budget_s:
                left = opts.time_budget_s - (time.perf_counter() - t_search)
                if left <= 0:
                    c = Candidate(e, extended_name(current.model_name, e), untested=True,
                                  reason=f"not tested: the time budget of "
                                         f"{opts.time_budget_s:g} s was spent")
                    step.candidates.append(c)
                    _say(opts, f"  {e:<28} {c.reason}")
                    continue
                limit = min(opts.candidate_time_s, left) if opts.candidate_time_s else left
            c = test_candidate(e, current, est, val, vehicle, opts, ratios, time_limit_s=limit)
            step.candidates.append(c)
            if c.stage is not None:
                _say(opts, f"  {e:<28} gap {c.gap:10.4g}  {c.reduction_percent:6.1f} %  "
                           f"p = {c.p_value:.2g}  dBIC {c.delta_bic:8.3g}  "
                           f"{'significant' if c.significant else '-'}"
                           f"  ({c.wall_s:.1f} s)")
            else:
                _say(opts, f"  {e:<28} {c.reason} ({c.wall_s:.1f} s)")
        sig = sorted((c for c in step.candidates if c.significant),
                     key=lambda c: -c.reduction_percent)
        if not sig:
            break
        best = sig[0]
        step.chosen = best
        alts = [c.effect for c in sig[1:]
                if c.reduction_percent > opts.indistinct_ratio * best.reduction_percent]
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
        fnd = Finding(k, best.effect, alts, reason, _evidence(best, step, opts),
                      best, current, best.stage, _effect_parameters(best.effect, best.stage))
        findings.append(fnd)
        _say(opts, f"  -> adding {best.effect}: gap {current.gap:.4g} -> {best.gap:.4g} "
                   f"({best.reduction_percent:.1f} %)")
        current = best.stage
    # an alternative that a later step added was a separate effect
    added = {f.effect for f in findings}
    for f in findings:
        if any(a in added for a in f.alternatives):
            f.alternatives = [a for a in f.alternatives if a not in added]
            if not f.alternatives:
                f.alternatives_reason = ""
    return Diagnosis(start_model, start, current, findings, steps, opts,
                     wall_s=time.perf_counter() - t_all)


# --------------------------------------------------------------------------------------
# documents and the account
# --------------------------------------------------------------------------------------
def _r(v: float, n: int = 6) -> float:
    if v is None or not np.isfinite(v):
        return float("nan")
    return float(f"{v:.{n}g}")


def diagnosis_document(diag: Diagnosis, sources: dict | None = None) -> dict:
    """The ``drvid.diagnosis/1`` YAML form (DESIGN section 7) as a dict."""
    findings = []
    for f in diag.findings:
        c = f.candidate
        e = {
            "effect": f.effect,
            "alternatives": list(f.alternatives),
            "evidence": f.evidence,
            "test": {"name": "F_test_validation", "statistic": _r(c.statistic),
                     "p_value": _r(c.p_value, 4), "q": c.q, "n_eff": round(c.n_eff, 1),
                     "delta_bic": _r(c.delta_bic)},
            "gap_before": _r(f.gap_before),
            "gap_after": _r(f.gap_after),
            "reduction_percent": round(f.reduction_percent, 2),
            "channel_reduction_percent": {k: round(v, 2) for k, v in
                                          c.channel_reduction_percent.items()},
            "parameters": f.parameters,
            "model_before": f.before.model_name,
            "model_after": f.after.model_name,
        }
        if f.alternatives_reason:
            e["alternatives_reason"] = f.alternatives_reason
        findings.append(e)
    rejected = []
    for c in diag.rejected:
        rejected.append({"effect": c.effect, "reduction_percent": round(c.reduction_percent, 2)
                         if np.isfinite(c.reduction_percent) else None,
                         "p_value": _r(c.p_value, 4) if np.isfinite(c.p_value) else None,
                         "reason": c.reason})
    steps = []
    for s in diag.steps:
        steps.append({
            "step": s.step, "model": s.stage.model_name, "gap": _r(s.stage.gap),
            "fit_percent": {k: round(v, 2) for k, v in s.stage.fit_percent.items()},
            "channel_gap": {k: _r(v) for k, v in s.stage.channel_cost.items()},
            "flagged_windows_s": {ch: s.locations[0].channels[ch].flagged_windows
                                  for ch in OUTPUT_NAMES} if s.locations else {},
            "conditions": {k: _cond_doc(c) for k, c in s.locations[0].conditions.items()}
            if s.locations else {},
            "candidates": [{"effect": c.effect, "model": c.model_name, "gap": _r(c.gap),
                            "reduction_percent": round(c.reduction_percent, 2)
                            if np.isfinite(c.reduction_percent) else None,
                            "channel_reduction_percent": {
                                k: round(v, 2) for k, v in c.channel_reduction_percent.items()},
                            "statistic": _r(c.statistic), "p_value": _r(c.p_value, 4),
                            "delta_bic": _r(c.delta_bic), "q": c.q,
                            "significant": c.significant, "reason": c.reason,
                            "wall_s": round(c.wall_s, 2)} for c in s.candidates],
            "added": s.chosen.effect if s.chosen is not None else None,
        })
    o = diag.options
    doc = {
        "schema": SCHEMA,
        "start_model": diag.start_model,
        "final_model": diag.final_model,
        "findings": findings,
        "rejected": rejected,
        "complete": not diag.untested,
        "gap": {"start": _r(diag.start.gap), "final": _r(diag.final.gap),
                "reduction_percent": round(100 * (1 - diag.final.gap / diag.start.gap), 2)
                if diag.start.gap > 0 else 0.0,
                "unit": "validation cost (3.2) per sample"},
        "test": {
            "name": "F_test_validation",
            "description": "F = ((C0 - C1)/q) / (C1/(N_eff - q)) on the validation costs (3.2), "
                           "N_eff = N_val / tau (integrated autocorrelation time of the "
                           "weighted residuals); significant if p < alpha_level and the gap "
                           "shrinks by at least min_reduction_percent, or shrinks and "
                           "one channel's part by at least min_channel_reduction_percent",
            "alpha_level": o.alpha_level, "min_reduction_percent": o.min_reduction_percent,
            "min_channel_reduction_percent": o.min_channel_reduction_percent,
            "indistinct_ratio": o.indistinct_ratio,
        },
        "locate": {"window_s": o.window_s, "flag_factor": o.flag_factor},
        "steps": steps,
        "wall_s": round(diag.wall_s, 1),
    }
    if sources:
        doc["data"] = sources
    return _plain(doc)


def _plain(obj):
    """Plain Python types (numpy scalars and arrays, tuples) for YAML."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


def _cond_doc(c: dict) -> dict:
    out = {}
    for k, v in c.items():
        if k in ("mask", "window", "what", "name"):
            continue
        if isinstance(v, float):
            v = _r(v, 4)
        out[k] = v
    return out


def account(diag: Diagnosis) -> str:
    """A readable account: where the disagreement is, which effect explains it, how
    much the gap shrank, what is left."""
    lines = []
    s0 = diag.steps[0]
    st = s0.stage
    lines.append(f"start model {diag.start_model}: validation gap {st.gap:.4g} per sample "
                 f"(cost (3.2)), fit % " + _fp(st.fit_percent))
    lines.append("where the disagreement is:")
    lines += ["  " + x for x in _where(s0, diag.options.flag_factor)]
    if not diag.findings:
        lines.append("no significant missing effect was found "
                     f"(F-test p < {diag.options.alpha_level:g} and a gap reduction of at least "
                     f"{diag.options.min_reduction_percent:g} % (or "
                     f"{diag.options.min_channel_reduction_percent:g} % on one channel) "
                     f"required).")
    untested = diag.untested
    if untested:
        lines.append(f"incomplete: {', '.join(untested)} not tested within the time budget "
                     f"of {diag.options.time_budget_s:g} s")
    for f in diag.findings:
        lines.append("")
        alt = (f" or {' or '.join(f.alternatives)}" if f.alternatives else "")
        lines.append(f"step {f.step}: {f.effect}{alt} explains it "
                     f"(F = {f.candidate.statistic:.3g}, p = {f.candidate.p_value:.2g})")
        if f.alternatives_reason:
            lines.append(f"  note: {f.alternatives_reason}")
        ev = f.evidence
        lines.append(f"  showed in {ev['channel']}"
                     + (f", windows {_fmt_windows(ev['windows_s'])}" if ev["windows_s"] else ""))
        if ev.get("condition"):
            lines.append(f"  condition: {ev['condition']}")
        lines.append(f"  gap {f.gap_before:.4g} -> {f.gap_after:.4g} per sample "
                     f"({f.reduction_percent:.1f} % smaller); fit % " + _fp(f.after.fit_percent))
        for n, p in f.parameters.items():
            fx = " (fixed)" if p.get("fixed") else f" +- {p['std']:.3g}"
            lines.append(f"  {n} = {p['value']:.4g}{fx} {p['unit']}")
    lines.append("")
    lines.append(_table(diag))
    lines.append("")
    last = diag.steps[-1]
    lines.append(f"what is left with {diag.final_model}: gap {diag.final.gap:.4g} per sample, "
                 f"fit % " + _fp(diag.final.fit_percent))
    lines += ["  " + x for x in _where(last, diag.options.flag_factor, only_standing_out=True)]
    rej = diag.rejected
    if rej:
        lines.append("not added:")
        for c in rej:
            red = (f"{c.reduction_percent:5.1f} %" if np.isfinite(c.reduction_percent)
                   else "   -   ")
            lines.append(f"  {c.effect:<28} {red}  {c.reason}")
    return "\n".join(lines)


def _fp(fp: dict) -> str:
    return ", ".join(f"{k.split('_')[0]} {v:.1f}" for k, v in fp.items())


def _fmt_windows(w: list, n: int = 6) -> str:
    s = ", ".join(f"{a:g}-{b:g} s" for a, b in w[:n])
    return s + (f" (+{len(w) - n} more)" if len(w) > n else "")


def _stands_out(c: dict) -> bool:
    """A condition worth printing in the summary of what is left."""
    if c.get("name") == "phase_lag":
        return abs(c.get("correlation", 0.0)) >= 0.5
    if c.get("name") == "high_speed":
        return abs(c.get("correlation", 0.0)) >= 0.5
    if c.get("name") == "second_resonance":
        return bool(c.get("separate"))
    r = c.get("energy_ratio", float("nan"))
    return bool(np.isfinite(r) and r >= 2.0)


def _where(step: Step, flag_factor: float, only_standing_out: bool = False) -> list[str]:
    out = []
    for loc in step.locations:
        head = f"{loc.log}: " if len(step.locations) > 1 else ""
        share = ", ".join(f"{k.split('_')[0]} {100 * v:.0f} %"
                          for k, v in loc.channel_share.items())
        out.append(f"{head}share of the gap per channel: {share}")
        ch = loc.main_channel()
        fw = loc.channels[ch].flagged_windows
        out.append(f"{head}{ch}: {len(fw)} flagged windows (> "
                   f"{flag_factor:g}x the median window energy)"
                   + (f": {_fmt_windows(fw)}" if fw else ""))
        shown = 0
        for key in ("phase_lag", "drive_shaft_torque_zero", "clutch_torque_low", "high_speed",
                    "second_resonance"):
            c = loc.conditions.get(key)
            if c is None or (only_standing_out and not _stands_out(c)):
                continue
            out.append(f"{head}- {c['text']}")
            shown += 1
        if only_standing_out and not shown:
            out.append(f"{head}- no operating condition stands out")
    return out


def _table(diag: Diagnosis) -> str:
    rows = [f"{'step':<5} {'model':<58} {'gap':>10} {'change':>8}  fit % (engine, trans, wheel)"]
    prev = None
    for s in diag.steps:
        g = s.stage.gap
        ch = f"{100 * (g / prev - 1):+7.1f}%" if prev else " " * 8
        fp = s.stage.fit_percent
        rows.append(f"{s.step - 1:<5} {s.stage.model_name:<58} {g:10.4g} {ch}  "
                    f"{fp['engine_speed']:5.1f} {fp['transmission_speed']:5.1f} "
                    f"{fp['wheel_speed']:5.1f}")
        prev = g
    return "\n".join(rows)


# --------------------------------------------------------------------------------------
# report: plots and an HTML page
# --------------------------------------------------------------------------------------
def write_report(diag: Diagnosis, out_dir: str, title: str = "drvid diagnose") -> list[str]:
    """Plots (PNG) and ``index.html`` in ``out_dir``: the gap per step, and per
    finding the measured signal with the model before and after, and the residual
    before and after with the flagged windows shaded. Returns the files written."""
    import html
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[str] = []

    # the gap per step, split by channel
    fig, ax = plt.subplots(figsize=(7, 3.2))
    labels = [f"{s.step - 1}: " + _short(s.stage.model_name) for s in diag.steps]
    bottom = np.zeros(len(diag.steps))
    for ch in OUTPUT_NAMES:
        v = np.array([s.stage.channel_cost[ch] for s in diag.steps])
        ax.bar(range(len(v)), v, bottom=bottom, label=ch.replace("_", " "))
        bottom += v
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=15, ha="right", fontsize=8)
    ax.set_ylabel("validation cost (3.2) / sample")
    ax.set_title("validation gap per step")
    ax.legend(fontsize=8)
    fig.tight_layout()
    f = out / "gap.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(str(f))

    figs = []
    if diag.findings:
        for fnd in diag.findings:
            ch = fnd.evidence["channel"]
            name = f"step{fnd.step}_{fnd.effect}.png"
            step = diag.steps[fnd.step - 1]
            _plot_before_after(plt, step, fnd.before, fnd.after, ch, out / name,
                               f"step {fnd.step}: {fnd.effect} ({ch.replace('_', ' ')})",
                               fnd.evidence.get("windows_s", []))
            files.append(str(out / name))
            figs.append((name, f"step {fnd.step}: {fnd.effect}"))
    else:
        step = diag.steps[0]
        for ch in OUTPUT_NAMES:
            name = f"residual_{ch}.png"
            _plot_before_after(plt, step, step.stage, None, ch, out / name,
                               f"{step.stage.model_name}: {ch.replace('_', ' ')}", [])
            files.append(str(out / name))
            figs.append((name, f"{ch.replace('_', ' ')}: no significant missing effect"))

    doc = diagnosis_document(diag)
    rows = "".join(
        f"<tr><td>{s['step'] - 1}</td><td>{html.escape(s['model'])}</td><td>{s['gap']:.4g}</td>"
        f"<td>{s['fit_percent']['engine_speed']:.1f}</td>"
        f"<td>{s['fit_percent']['transmission_speed']:.1f}</td>"
        f"<td>{s['fit_percent']['wheel_speed']:.1f}</td>"
        f"<td>{html.escape(str(s['added'] or ''))}</td></tr>" for s in doc["steps"])
    cands = ""
    for s in doc["steps"]:
        for c in s["candidates"]:
            red = "" if c["reduction_percent"] is None else f"{c['reduction_percent']:.1f}"
            pv = "" if c["p_value"] is None or not np.isfinite(c["p_value"]) \
                else f"{c['p_value']:.2g}"
            cands += (f"<tr><td>{s['step']}</td><td>{html.escape(c['effect'])}</td><td>{red}</td>"
                      f"<td>{pv}</td><td>{'yes' if c['significant'] else ''}</td>"
                      f"<td>{html.escape(c['reason'])}</td></tr>")
    imgs = "".join(f"<h3>{html.escape(t)}</h3><img src='{n}' alt='{html.escape(t)}'>"
                   for n, t in figs)
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:2px 6px;font-size:90%}}
pre{{background:#f6f6f6;padding:8px;white-space:pre-wrap}}img{{max-width:100%}}</style>
</head><body><h1>{html.escape(title)}</h1>
<p>start model <b>{html.escape(diag.start_model)}</b>, final model
<b>{html.escape(diag.final_model)}</b>; validation gap {diag.start.gap:.4g} &rarr;
{diag.final.gap:.4g} per sample (cost (3.2)).</p>
<h2>Steps</h2><table><tr><th>step</th><th>model</th><th>gap</th><th>fit % engine</th>
<th>fit % transmission</th><th>fit % wheel</th><th>effect added next</th></tr>{rows}</table>
<img src="gap.png" alt="gap per step">
<h2>Candidates</h2><table><tr><th>step</th><th>effect</th><th>gap reduction %</th>
<th>p</th><th>significant</th><th>reason</th></tr>{cands}</table>
<h2>Plots</h2>{imgs}
<h2>Account</h2><pre>{html.escape(account(diag))}</pre>
</body></html>
"""
    f = out / "index.html"
    tmp = out / ".index.html.tmp"
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(f)
    files.append(str(f))
    return files


def _short(name: str) -> str:
    return name.replace("model1+", "m1+").replace("transmission_sensor_lag", "lag") \
        .replace("drive_shaft_backlash", "backlash").replace("quadratic_air_drag", "drag") \
        .replace("propeller_shaft_flexibility", "propeller")


def _plot_before_after(plt, step: Step, before: Stage, after: Stage | None, channel: str,
                       path, title: str, highlight: list) -> None:
    """Measured, before and after (top); residuals with flagged windows shaded (bottom),
    for the first log."""
    c = OUTPUT_NAMES.index(channel)
    e0 = before.evaluations[0]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    a1.plot(e0.t, e0.y[:, c], color="k", lw=1.0, label="measured")
    a1.plot(e0.t, e0.y_hat[:, c], color="tab:red", lw=1.0, ls="--",
            label=f"before: {_short(before.model_name)}")
    a2.plot(e0.t, e0.y[:, c] - e0.y_hat[:, c], color="tab:red", lw=0.9, label="before")
    if after is not None:
        e1 = after.evaluations[0]
        a1.plot(e1.t, e1.y_hat[:, c], color="tab:blue", lw=1.0,
                label=f"after: {_short(after.model_name)}")
        a2.plot(e1.t, e1.y[:, c] - e1.y_hat[:, c], color="tab:blue", lw=0.9, label="after")
    if step.locations:
        cw = step.locations[0].channels[channel]
        for (a, b), fl in zip(cw.edges, cw.flagged, strict=True):
            if fl:
                a2.axvspan(a, b, color="orange", alpha=0.25, lw=0)
    for a, b in highlight:
        a1.axvspan(a, b, color="orange", alpha=0.15, lw=0)
    a1.set_ylabel(f"{channel.replace('_', ' ')} [rad/s]")
    a2.set_ylabel("residual [rad/s]")
    a2.set_xlabel("time [s] (validation part; shaded: flagged windows)")
    a1.legend(fontsize=8, loc="best")
    a2.legend(fontsize=8, loc="best")
    a1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
