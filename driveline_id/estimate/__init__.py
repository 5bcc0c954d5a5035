"""Parameter estimation by multiple shooting on cost (3.2), with CasADi and IPOPT."""

from .driver import (
    ALPHA_MIN_STEPS_RK4,
    COG_SETTLE_STD,
    EULER_MAX_STEP,
    FLAT_COST_CHANGE,
    FLAT_COST_FEASIBLE,
    FLAT_COST_ITERATIONS,
    MAP_PARALLELIZATION,
    MAP_THREADS,
    POORLY_DETERMINED,
    SUCCESS_STATUSES,
    WARM_MU_INIT,
    Dataset,
    FitOptions,
    FitResult,
    _FlatCost,
    autocorrelation_time,
    channel_weights,
    cost_32,
    cost_weights,
    default_substeps,
    fit,
    fit_percent,
    initial_states_from_data,
    split_parameter_info,
    stderr_progress,
)

__all__ = [
    "ALPHA_MIN_STEPS_RK4", "COG_SETTLE_STD", "EULER_MAX_STEP", "FLAT_COST_CHANGE",
    "FLAT_COST_FEASIBLE", "FLAT_COST_ITERATIONS", "MAP_PARALLELIZATION", "MAP_THREADS",
    "POORLY_DETERMINED", "SUCCESS_STATUSES", "WARM_MU_INIT", "Dataset", "FitOptions",
    "FitResult", "_FlatCost", "autocorrelation_time", "channel_weights", "cost_32",
    "cost_weights", "default_substeps", "fit", "fit_percent", "initial_states_from_data",
    "split_parameter_info", "stderr_progress",
]
