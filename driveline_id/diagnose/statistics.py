"""The decision: is a candidate effect a significant, worthwhile improvement?

A candidate counts when both conditions hold:

1. **Statistical: the predictive gain is significant.** Both models predict the
   readings of the validation parts one step ahead at the logging instants
   (:mod:`driveline_id.innovations`; neither model was fitted to those data).
   For a model that explains the data these prediction errors are independent
   Gaussian scalars with the predicted variances, so the log-likelihood of each
   reading is a proper score of the model. The gain of reading i is
   ``d_i = log p_candidate(y_i) - log p_current(y_i)``. The gains are summed per
   window of ``window_s`` seconds (2 s: longer than the correlation of the
   prediction errors of a model that misses something, which the windows must
   absorb) over every fold and log, and the window sums are tested by a
   one-sided t-test: ``t = mean / (sd / sqrt(W))`` against Student's t with
   W - 1 degrees of freedom, ``p = P(T > t)``. Under the null hypothesis (the
   effect is absent) the extended model's extra parameter, fitted on other data,
   can only add noise to its predictions, the mean gain is at most zero, and the
   test rejects at most at its level ``alpha_level``. Because the windows, not
   the samples, are the units, no effective sample size has to be guessed: a
   slow misfit that makes neighbouring samples alike makes the window sums vary
   more, and the test accounts for that.
2. **Practical: the gap shrinks visibly.** The validation gap (cost (3.2) per
   sample of the output-error simulation, over every fold) must shrink by at
   least ``min_reduction_percent`` (10 %), or shrink and one channel's part of it
   by at least ``min_channel_reduction_percent`` (25 %; the total is mostly the
   channel with the largest noise floor). A statistically clear gain that
   leaves the simulation as it was is not a missing effect worth a parameter.

The statistical test is run only for a candidate that meets the practical condition
(:func:`meets_practical_floor`): one that does not is rejected whatever its p-value,
and its readings' predictions (a Kalman predictor with its noise fit per fold, most of a
validation's time) would change nothing (``DiagnoseOptions.test_below_floor`` runs it
for every candidate).

A third check guards against a gain that is not the effect's own: a candidate
whose own parameter (the sensor lag alpha, the backlash width alpha_b, the drag
coefficient c_w) lies within ``NULL_Z`` (2) standard deviations of its
no-effect value is rejected, since the better refit of the other parameters
then explains the gain.

Beside the test each candidate gets an information criterion,
``delta_bic = -2 sum_i d_i + q ln(N)`` over the N validation readings (q the
free parameters the effect adds), reported, not used: the t-test states its
error rate. The error rates of the whole decision over many simulated logs are
measured by ``benchmarks/bench_diagnose.py`` (README).

Without the logged samples (data made in memory), the same window test runs on
the per-sample cost (3.2) difference of the output-error simulations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..estimate import cost_weights
from ..innovations import Readings
from ..models import OUTPUT_NAMES
from .options import EFFECT_NULL, NULL_Z, DiagnoseOptions
from .stages import Stage

#: name of the test, as the diagnosis document states it
TEST_NAME = "predictive_log_likelihood_window_t_test"
#: the fallback test without the logged samples
FALLBACK_TEST_NAME = "simulation_cost_window_t_test"
#: the test of a candidate below the practical floor: not run
NOT_RUN_TEST_NAME = "not_run_below_practical_floor"
#: fewest windows the t-test is made with
MIN_WINDOWS = 4


@dataclass
class Candidate:
    """One effect tested in one step."""

    effect: str
    model_name: str | None
    stage: Stage | None = None
    q: int = 0                      # free parameters added
    statistic: float = float("nan")  # t statistic of the window sums
    p_value: float = float("nan")
    windows: int = 0                # windows the test used
    readings: int = 0               # readings the gains were summed over
    loglik_gain: float = float("nan")   # sum of the gains
    #: -2 loglik_gain + q ln(N) (negative: the extended model is preferred)
    delta_bic: float = float("nan")
    test: str = TEST_NAME
    reduction_percent: float = float("nan")
    #: validation-gap reduction [%] per channel
    channel_reduction_percent: dict[str, float] = field(default_factory=dict)
    significant: bool = False
    reason: str = ""
    wall_s: float = 0.0
    iterations: int = 0             # IPOPT iterations of the refits, all folds
    untested: bool = False          # not reached within the time budget

    @property
    def gap(self) -> float:
        return self.stage.gap if self.stage is not None else float("nan")


def _windows_of(times: np.ndarray, t0: float, t1: float, window_s: float) -> np.ndarray:
    """Window number of each time; a remainder under half a window joins the last."""
    n = max(1, int(math.floor((t1 - t0) / window_s + 1e-9)))
    if (t1 - t0) - n * window_s >= 0.5 * window_s:
        n += 1
    return np.clip(((times - t0) / window_s).astype(int), 0, n - 1)


def _paired_terms(current: Readings, candidate: Readings) -> tuple[np.ndarray, np.ndarray]:
    """(logged time, gain) of the readings both predicted, paired by log row and channel."""
    def keyed(r: Readings):
        m = r.used
        ev = r.events
        keys = ev.index[m] * 3 + ev.channel[m]
        return keys, ev.logged[m], r.loglik_terms()

    k0, t0, l0 = keyed(current)
    k1, _, l1 = keyed(candidate)
    common, i0, i1 = np.intersect1d(k0, k1, assume_unique=True, return_indices=True)
    return t0[i0], l1[i1] - l0[i0]


def window_gains(current: Stage, candidate: Stage, window_s: float
                 ) -> tuple[np.ndarray, int, str]:
    """The candidate's gains summed per window over every fold and log: (window sums,
    readings or samples used, test name)."""
    sums: list[np.ndarray] = []
    n = 0
    paired = all(r is not None for st in (current, candidate) for f in st.folds
                 for r in f.readings)
    for fc, fn in zip(current.folds, candidate.folds, strict=True):
        if paired:
            for rc, rn in zip(fc.readings, fn.readings, strict=True):
                t, g = _paired_terms(rc, rn)
                if not t.size:
                    continue
                w = _windows_of(t, rc.t0 + rc.burn_in_s, float(t.max()), window_s)
                sums.append(np.bincount(w, weights=g))
                n += t.size
        else:
            for ec, en in zip(fc.evaluations, fn.evaluations, strict=True):
                wts = cost_weights(ec.i_t, ec.i_f)
                g = np.sum(((ec.y - ec.y_hat) ** 2 - (en.y - en.y_hat) ** 2) * wts, axis=1)
                w = _windows_of(ec.t, float(ec.t[0]), float(ec.t[-1]), window_s)
                sums.append(np.bincount(w, weights=g))
                n += g.size
    out = np.concatenate(sums) if sums else np.zeros(0)
    return out, n, TEST_NAME if paired else FALLBACK_TEST_NAME


def gain_t_test(window_sums: np.ndarray) -> tuple[float, float]:
    """One-sided t-test that the mean window gain is above zero: (t, p)."""
    # P(T_dof > t), scipy.stats.t.sf's own function, without importing scipy.stats (1 s)
    from scipy.special import stdtr

    w = np.asarray(window_sums, dtype=float)
    if w.size < MIN_WINDOWS:
        return float("nan"), float("nan")
    mean = float(np.mean(w))
    sd = float(np.std(w, ddof=1))
    if sd <= 1e-12 * max(1.0, abs(mean)):
        return (float("inf"), 0.0) if mean > 0 else (0.0, 1.0)
    t = mean / (sd / math.sqrt(w.size))
    return float(t), float(stdtr(w.size - 1, -t))


def delta_bic(c0: float, c1: float, q: int, n_eff: float) -> float:
    """BIC change ``n ln(C1 / C0) + q ln(n)`` of adding q parameters to a least-squares
    fit with costs C0 -> C1 on n samples (Gaussian residuals of unknown variance;
    negative favours the larger model)."""
    if not (np.isfinite(c0) and np.isfinite(c1)) or c0 <= 0 or c1 <= 0 or n_eff <= 1:
        return float("nan")
    return float(n_eff * math.log(c1 / c0) + max(1, int(q)) * math.log(n_eff))


def _added_free(before: Stage, after: Stage) -> int:
    return max(0, len(after.fit.free_names) - len(before.fit.free_names))


def gap_reductions(current: Stage, candidate: Stage) -> tuple[float, dict[str, float]]:
    """The validation-gap reduction [%] from ``current`` to ``candidate``, in all and per
    channel (each channel's part of the gap)."""
    total = 100.0 * (1.0 - candidate.gap / current.gap) if current.gap > 0 else 0.0
    cb, ca_ = current.channel_cost, candidate.channel_cost
    return total, {ch: 100.0 * (1.0 - ca_[ch] / cb[ch]) if cb[ch] > 0 else 0.0
                   for ch in OUTPUT_NAMES}


def meets_practical_floor(current: Stage, candidate: Stage, opts: DiagnoseOptions) -> bool:
    """The practical condition of the decision (module docstring): the gap shrinks by
    ``min_reduction_percent``, or shrinks and one channel's part by
    ``min_channel_reduction_percent``."""
    return clears_floor(*gap_reductions(current, candidate), opts)


def clears_floor(total: float, channel: dict[str, float], opts: DiagnoseOptions) -> bool:
    """:func:`meets_practical_floor` from the reductions [%] of :func:`gap_reductions`."""
    # the total gap is mostly the channel with the largest noise floor (in the top gears
    # the engine's, from the torque between logging instants): an effect that shows in
    # another channel counts when it takes that channel's part down as much
    return total > 0 and (total >= opts.min_reduction_percent
                          or max(channel.values()) >= opts.min_channel_reduction_percent)


def judge(cand: Candidate, current: Stage, opts: DiagnoseOptions, tested: bool = True
          ) -> None:
    """The test of a refitted candidate against ``current`` (module docstring): fills in
    q, the test figures, the reductions, whether it is significant and why.

    ``tested`` False: the candidate's readings were not predicted, since it does not
    meet the practical floor; it is rejected for that, its test figures left empty."""
    st = cand.stage
    cand.q = _added_free(current, st)
    cand.reduction_percent, cand.channel_reduction_percent = gap_reductions(current, st)
    best_ch = max(OUTPUT_NAMES, key=lambda ch: cand.channel_reduction_percent[ch])
    prac_ok = clears_floor(cand.reduction_percent, cand.channel_reduction_percent, opts)
    if not tested and not prac_ok:
        cand.test, cand.significant = NOT_RUN_TEST_NAME, False
        cand.reason = (f"{_below_floor(cand, best_ch, opts)}: the predictive test is run "
                       "only above that floor")
        return
    sums, n, cand.test = window_gains(current, st, opts.window_s)
    cand.windows, cand.readings = int(sums.size), int(n)
    cand.statistic, cand.p_value = gain_t_test(sums)
    cand.loglik_gain = float(np.sum(sums)) if cand.test == TEST_NAME else float("nan")
    if cand.test == TEST_NAME and n > 1:
        cand.delta_bic = float(-2.0 * cand.loglik_gain + max(1, cand.q) * math.log(n))
    else:
        cand.delta_bic = delta_bic(current.cost, st.cost, cand.q, n)
    stat_ok = np.isfinite(cand.p_value) and cand.p_value < opts.alpha_level
    cand.significant = bool(stat_ok and prac_ok)
    if not np.isfinite(cand.p_value):
        cand.reason = (f"not testable: {cand.windows} windows of {opts.window_s:g} s "
                       f"(at least {MIN_WINDOWS} needed)")
    elif not stat_ok:
        cand.reason = (f"predictive gain not significant (p = {cand.p_value:.3g} >= "
                       f"{opts.alpha_level:g})")
    elif not prac_ok:
        cand.reason = _below_floor(cand, best_ch, opts)
    else:
        cand.reason = "significant"
    _check_own_parameter(cand, st)


def _below_floor(cand: Candidate, best_ch: str, opts: DiagnoseOptions) -> str:
    return (f"gap shrinks only {cand.reduction_percent:.1f} % "
            f"(< {opts.min_reduction_percent:g} %; on {best_ch} "
            f"{cand.channel_reduction_percent[best_ch]:.1f} % "
            f"< {opts.min_channel_reduction_percent:g} %)")


def _check_own_parameter(cand: Candidate, st: Stage) -> None:
    """Reject a significant candidate whose own parameter cannot be told from no effect."""
    null = EFFECT_NULL.get(cand.effect)
    if not (cand.significant and null is not None and null[0] in st.fit.free_names):
        return
    name_, v0 = null
    v, sd = float(st.values[name_]), float(st.fit.std[0].get(name_, float("nan")))
    z = abs(v - v0) / sd if sd > 0 else float("inf")
    if np.isfinite(z) and z < NULL_Z:
        cand.significant = False
        cand.reason = (f"its own parameter {name_} = {v:.3g} +- {sd:.2g} "
                       f"{st.model.spec(name_).unit} is {z:.1f} std from {v0:g} (no "
                       f"effect): the gap fell ({cand.reduction_percent:.1f} %) through "
                       f"the refit of the other parameters")
