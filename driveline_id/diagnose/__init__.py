"""The missing-effect workflow (``drvid diagnose``): locate, test, add, repeat.

Thesis chapter 3 does it by hand: Model 1 first, then the transmission sensor
filter (3.6) because the transmission speed lags the engine speed (fig. 3.12),
then the clutch because the misfit sits where the clutch torque is near zero
(fig. 3.15). :func:`diagnose` makes that a loop:

1. **Fit** the current model on the estimation part of each log and on its
   validation part (cross-validation both ways, :mod:`.stages`; the start model
   too, warm-started from a params file if there is one, so that the gaps
   before and after a step come from the same procedure), and **validate** it on
   the other part: the output-error simulation on the 100 Hz grid (parameters
   and load fixed, initial state re-estimated) and the one-step predictions of
   the readings at the logging instants (:mod:`driveline_id.innovations`). The
   *gap* is the validation cost (3.2) per sample over both folds. The speed
   sensors' timing is estimated in every model (:mod:`.sensors`).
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

3. **Test** every effect of the model library not yet in the model
   (:func:`test_candidate`): refit the extended model on the estimation part,
   warm-started from the current fit (values: :func:`warm_start`; state
   trajectory: :func:`warm_states`), and measure its gap on the validation
   part. Refits are made robust and bounded: the backlash width is
   started narrow and wide (the dead zone makes the cost multimodal in it),
   Gauss-Newton in the states is tried before the estimator's exact state
   curvature (once where they are the same), a fit that does not converge is
   repeated with the drive-shaft damping held first, a refit whose best feasible
   cost has stalled ends at that iterate (a fit at least as good as the one it
   extends, so the test stays conservative), and a candidate's refits stop after
   ``candidate_iterations`` IPOPT iterations (or ``candidate_time_s``, a safety net);
   the whole search stops after ``time_budget_s``, and
   the candidates it did not reach are listed as not tested. The propeller
   shaft is tested with k_p, c_p at the vehicle's values (J_f, b_f are fixed
   anyway): below 6 Hz only its series connection with the drive shaft is
   identifiable.
4. **Add** the best significant effect, say where it showed (the channel whose
   part of the cost fell most, the flagged windows the effect cleared, the
   operating condition on that channel), and repeat until no candidate is
   significant or ``max_steps`` effects have been added.

The decision is documented in :mod:`.statistics`; its error rates over many
simulated logs (hidden effect -> named effect) are measured by
``benchmarks/bench_diagnose.py`` and printed in the README.

Effects the data cannot tell apart
----------------------------------
When two significant candidates reduce the gap by similar amounts (the
smaller reduction more than ``indistinct_ratio`` (80 %) of the larger), the
finding names the best one and lists the other under ``alternatives`` with the
reason; if a later step adds that alternative too, it was a separate effect
and is taken off the list. A drive-shaft backlash and a soft clutch stage both
make a soft zone near zero torque; when both explain about the same, the
finding also gives what separates them (where the misfit sits: drive-shaft
torque near zero or clutch torque in the soft stage; which channel each one
improves) and the manoeuvre that would tell them apart. The usual answer for a
nonlinear clutch is ``clutch_nonlinearity``, which brings the flexible clutch with it (Model 3 is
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

from ..sensors import sensor_timing
from .document import account, diagnosis_document
from .locate import ChannelWindows, Location, locate
from .options import SCHEMA, DiagnoseOptions
from .report import write_report
from .search import Diagnosis, Finding, Step, diagnose, test_candidate
from .sensors import start_model_for
from .stages import Fold, Stage, fit_model, fit_stage, simulate_validation, validate_fold
from .statistics import Candidate, delta_bic, gain_t_test, judge, window_gains
from .warmstart import extended_name, warm_start, warm_states

__all__ = [
    "SCHEMA", "DiagnoseOptions", "Diagnosis", "Finding", "Step", "Candidate", "Fold", "Stage",
    "ChannelWindows", "Location", "diagnose", "test_candidate", "judge", "gain_t_test",
    "window_gains", "delta_bic", "locate", "fit_model", "fit_stage", "simulate_validation",
    "validate_fold", "extended_name", "warm_start", "warm_states", "sensor_timing",
    "start_model_for", "account", "diagnosis_document", "write_report",
]
