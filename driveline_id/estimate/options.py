"""Settings of a fit."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FitOptions:
    """Settings of a fit."""

    discretisation: str = "rk4"
    substeps: int | None = None          # None: enough for stability
    fix: dict[str, float] = field(default_factory=dict)   # NAME=VALUE, fixed
    free: Sequence[str] = ()             # names freed although fixed by default
    init: dict[str, float] = field(default_factory=dict)  # starting values
    max_iter: int = 200
    tol: float = 1e-8
    progress: Callable[[int, float, float], None] | None = None
    estimate_load: bool = True
    fixed_loads: Sequence[float] | None = None
    initial_states: Sequence[np.ndarray] | None = None
    samples_per_node: int | None = None  # grid steps per shooting interval; None: 0.05 s
    state_curvature: bool | None = None  # exact constraint curvature in the states; None:
    #                                      for nonlinear models only
    ipopt: dict = field(default_factory=dict)  # extra IPOPT options
    derivatives: str = "blocks"          # "blocks": assembled from per-interval SX
    #                                      derivatives; "ad": CasADi AD of the whole NLP
    #                                      (the reference the blocks are tested against)
    #: stop where the best iterate that meets the constraints has not improved for
    #: FLAT_COST_ITERATIONS iterations and end there (Solved_To_Best_Iterate), and let
    #: a converged cog pass stand when the next one fails: for refits that are only
    #: compared with the model they extend (progress._FlatCost)
    settle_on_best: bool = False
    #: give up where the iterates cycle without progress (Stopped_Cycling, a failure):
    #: for a fit that another setting follows (progress._FlatCost)
    stop_cycling: bool = False
    #: give up where the cost stays far above the start's while the constraints stay
    #: unmet (Stopped_Diverging, a failure): for a fit that something else follows when
    #: it fails (progress._FlatCost)
    stop_diverging: bool = False
    cog_passes: int = 4                  # most fits of the sensor-timing alternation
    #: compute the covariance (standard deviations, correlations) at the optimum; False
    #: for a simulation whose parameters are all given, which uses only the states: its
    #: standard deviations are then NaN (fixed parameters' 0)
    covariance: bool = True


def state_curvature_of(setting: bool | None, model) -> bool:
    """Whether a fit of ``model`` uses the exact constraint curvature in the states:
    ``setting`` (``FitOptions.state_curvature``), or, if None, for a nonlinear model."""
    return bool(setting) if setting is not None else not model.is_linear
