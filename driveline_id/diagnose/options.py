"""Settings and constants of the missing-effect workflow."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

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
    "cog_wheel_averaging": ("cogs_engine", "cogs_transmission", "cogs_wheel"),
    "coulomb_friction": ("Fc1", "Fc2"),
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
    "cog_wheel_averaging": "phase_lag",
    "coulomb_friction": "speed_crosses_zero",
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
        Significance level of the test of a candidate's predictive gain
        (:func:`~driveline_id.diagnose.statistics.predictive_gain_test`).
    min_reduction_percent
        Smallest validation-gap reduction [%] that counts as a finding.
    min_channel_reduction_percent
        Or: smallest reduction [%] of one channel's part of the gap, with the
        total gap shrinking too.
    indistinct_ratio
        Two significant candidates whose reductions are within this ratio
        (smaller / larger) are reported as alternatives.
    candidates
        Effects to test; None: by the rule of :mod:`.candidates` (every effect of the
        library the config can build, Coulomb friction only for a plant that is no
        truck or for speeds that cross zero).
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
        Starting values tried for an effect's own parameters (each refitted on
        the data as the current model prepared them; the refit with the lowest
        estimation cost is kept, and only its sensor timing moved on): the
        backlash width from a narrow and a wide start, since a dead zone makes
        the cost multimodal in it.
    max_iter_start
        IPOPT iteration limit of the start model's fit.
    candidate_iterations
        IPOPT iterations one candidate's refits may take in all (both folds, every
        start, curvature setting, staged retry and cog pass; each fold an equal share,
        whatever the other used, so that the folds, tested at once in the worker
        processes, give what they give one after the other; 0: no limit). A candidate
        stopped by it is rejected with that reason. Counted in iterations rather than
        seconds so that a log gives the same findings on a slower or busier machine (a
        wall-clock limit of 120 s decided a gear-14 sensor-lag case on a machine that
        ran at half the speed of another). 600 was too few for a 0.05 rad backlash in
        gear 5 (its first fold's share ran out after five solves).
    candidate_time_s
        Wall-clock limit of one candidate's refits [s] (0: none; in the worker
        processes, which test the folds at once, of each fold's), checked at every
        IPOPT iteration; a candidate stopped by it is rejected with that reason. A
        safety net: the iterations decide in the benchmark's cases, but an iteration
        can turn pathological (a two-stage clutch refit in gear 5 took 370 s for 29
        iterations, which spent the search's budget before the backlash, the log's
        effect, was tested).
    time_budget_s
        Time limit of the whole diagnosis after the start model's fit [s] (0:
        none): each candidate gets at most what is left, and candidates not
        reached are listed as not tested (the account then says that the
        search was incomplete).
    state_curvature_tries
        Constraint-curvature settings tried in turn for a refit until one
        converges (``FitOptions.state_curvature``): Gauss-Newton first, which
        converges fast for the nonlinear clutch, then the estimator's default.
    candidate_curvature
        The same by effect, where another order is faster: the exact curvature
        first for the backlash, whose dead zone Gauss-Newton crosses slowly (on
        gear-1 logs its Gauss-Newton refits stopped at the iteration limit in 4 of
        6 tries, the exact ones converged in 70-114 iterations).
    warm_states
        Start the refit's state trajectory from the current fit's (mapped to
        the new states, :func:`warm_states`).
    filter_hz
        Low-pass cutoff of the data [Hz]: the residual spectrum is searched below it.
    progress
        Called with one line of text per candidate and step (the CLI prints
        it on stderr).
    sensors
        ``estimate``: every model read through cog-wheel sensors whose cogs are
        estimated (``cog_wheel_averaging`` added to the start model, so that a
        vehicle config with other sensors than the logs' does not decide the
        findings); ``config``: the sensor timing of the vehicle config, and
        ``cog_wheel_averaging`` a candidate like any other.
    cross_validate
        Fit each model on each part of every log and validate it on the other
        (both ways), so that an effect that shows only in one part's operating
        range is tested on all the data; False: estimation part -> validation
        part only.
    jobs
        Candidates refitted at once, each in its own process (1: one after the other
        in this process; None: one per core, at most the candidates of a step). The
        candidates of a step are independent, and their results do not depend on it
        (but for a time limit that binds).
    cog_passes
        Most data preparations per fit of a model with cog-wheel sensors (each fit
        moves the data's timing with its cogs, :func:`driveline_id.estimate.fit`).
    test_below_floor
        Run the test of the predictive gain for every candidate, also for one whose
        gap does not shrink by the practical floor (it is rejected either way; by
        default its readings are not predicted and its p-value is left empty).
    """

    max_steps: int = 3
    window_s: float = 2.0
    flag_factor: float = 2.0
    alpha_level: float = 0.01
    min_reduction_percent: float = 10.0
    min_channel_reduction_percent: float = 25.0
    indistinct_ratio: float = 0.8
    #: None: every effect the plant and its logs can show (diagnose.candidates)
    candidates: Sequence[str] | None = None
    discretisation: str = "rk4"
    max_iter: int = 100
    candidate_fix: dict[str, tuple[str, ...]] = field(
        default_factory=lambda: {"propeller_shaft_flexibility": ("k_p", "c_p")})
    candidate_starts: dict[str, tuple[dict[str, float], ...]] = field(
        default_factory=lambda: {"drive_shaft_backlash": ({"alpha_b": 0.005},
                                                          {"alpha_b": 0.02})})
    max_iter_start: int = 300
    candidate_iterations: int = 1500
    candidate_time_s: float = 240.0
    time_budget_s: float = 480.0
    #: scale the two limits with the log's grid samples for a plant that is no truck
    scale_time: bool = True
    state_curvature_tries: tuple[bool | None, ...] = (False, None)
    candidate_curvature: dict[str, tuple[bool | None, ...]] = field(
        default_factory=lambda: {"drive_shaft_backlash": (None, False)})
    warm_states: bool = True
    filter_hz: float | None = 6.0
    progress: Callable[[str], None] | None = None
    sensors: str = "estimate"
    cross_validate: bool = True
    jobs: int | None = None
    cog_passes: int = 3
    test_below_floor: bool = False


def say(opts: DiagnoseOptions, msg: str) -> None:
    """Report ``msg`` through ``opts.progress``, if the caller gave one."""
    if opts.progress is not None:
        opts.progress(msg)
