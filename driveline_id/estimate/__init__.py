"""Parameter estimation by multiple shooting on cost (3.2), with CasADi and IPOPT.

The NLP
-------
For each log d on its uniform grid t_0..t_{N-1} (step h):

* decision variables: the free parameters (scaled to order one by their
  typical size, bounded to their physical range), the state x_k at every grid
  point (scaled by typical state magnitudes), and the load l_d;
* equality constraints (continuity): x_{k+1} = F(x_k, u_k, u_{k+1}, p) with F
  one Euler (3.1) or RK4 step (``--discretisation``) of the model, optionally
  with sub-steps; u is taken linear between grid points;
* cost (3.2): sum_k (y_m - theta_m dot)^2 + i_t^2 (y_t - theta_t dot)^2
  + i_t^2 i_f^2 (y_w - theta_w dot)^2, with the model outputs after sensor
  dynamics.

The interval constraints are built once as a CasADi function and ``map``-ped
over the grid, so the NLP is built in a fraction of a second whatever the log
length. IPOPT gets a Gauss-Newton Hessian (J_r^T J_r of the weighted output
residuals), which ignores the constraints' curvature: it builds in well under a
second, where the exact Hessian takes tens of seconds, and converges in about
as many iterations on this small-residual least-squares problem.

Input on the grid
-----------------
The torque steps of a real log fall between logging instants. The resampling
interpolates linearly between logged samples and the integrator takes u linear
between grid points: unbiased on average. Holding the last logged value would
delay every step by half a logging interval on average and bias the sensor
lag and the stiffness.

Uncertainty
-----------
Standard deviations come from the Gauss-Newton approximation at the optimum:
the residual Jacobian with respect to the free parameters, the initial states
and the loads (from the single-shooting sensitivities of the fitted
trajectory), cov = s^2 (J^T J)^-1 with s^2 the residual variance, inflated by
the residuals' integrated autocorrelation time, since the 6 Hz filtered, finely
resampled residuals are far from independent.

Modules
-------
``metrics`` cost (3.2) and fit %; ``dataset``, ``options``, ``result`` what a fit
takes and gives; ``start`` start values; ``parameters`` the free parameters and their
scaling; ``layout`` where the unknowns sit in the decision vector; ``shooting`` one
log's shooting intervals; ``blocks`` the NLP with its derivatives assembled per
interval; ``covariance`` the uncertainty; ``progress`` iteration reports; ``driver``
the fit; ``reference`` CasADi AD of the whole NLP, the test reference of ``blocks``.
"""

from .covariance import autocorrelation_time
from .dataset import Dataset
from .driver import COG_SETTLE_STD, WARM_MU_INIT, continue_cog_passes, fit
from .metrics import channel_weights, cost_32, cost_weights, fit_percent
from .options import FitOptions
from .parameters import ALPHA_MIN_STEPS_RK4, split_parameter_info
from .progress import (
    FLAT_COST_CHANGE,
    FLAT_COST_FEASIBLE,
    FLAT_COST_ITERATIONS,
    _FlatCost,
    stderr_progress,
)
from .result import POORLY_DETERMINED, SUCCESS_STATUSES, FitResult
from .shooting import available_cores, interval_threads, set_interval_threads, worker_threads
from .start import EULER_MAX_STEP, default_substeps, initial_states_from_data

__all__ = [
    "ALPHA_MIN_STEPS_RK4", "COG_SETTLE_STD", "EULER_MAX_STEP", "FLAT_COST_CHANGE",
    "FLAT_COST_FEASIBLE", "FLAT_COST_ITERATIONS", "POORLY_DETERMINED", "SUCCESS_STATUSES",
    "WARM_MU_INIT", "Dataset", "FitOptions", "FitResult", "_FlatCost",
    "autocorrelation_time", "available_cores", "channel_weights", "continue_cog_passes",
    "cost_32", "cost_weights",
    "default_substeps", "fit", "fit_percent", "initial_states_from_data",
    "interval_threads", "set_interval_threads", "split_parameter_info", "stderr_progress",
    "worker_threads",
]
