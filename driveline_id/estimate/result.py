"""Outcome of a fit."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..models import DrivelineModel
from .dataset import Dataset

#: relative standard deviation above which a parameter is flagged
POORLY_DETERMINED = 0.2

#: solver outcomes that count as a fit; "Solved_To_Flat_Cost" and
#: "Solved_To_Best_Iterate" (only with FitOptions.settle_on_best): see _FlatCost
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Solved_To_Flat_Cost",
                    "Solved_To_Best_Iterate")


@dataclass
class FitResult:
    """Outcome of a fit; values are lumped model parameters per log."""

    model_name: str
    models: list[DrivelineModel]
    datasets: list[Dataset]
    free_names: list[str]                # decision parameters (lumped or physical)
    theta: dict[str, float]              # decision parameter values
    theta_std: dict[str, float]
    correlation: np.ndarray              # between free_names
    values: list[dict[str, float]]       # per log: every lumped parameter, l included
    std: list[dict[str, float]]          # per log: std of the lumped parameters
    fixed_names: list[str]
    loads: list[float]
    load_std: list[float]
    states: list[np.ndarray]             # per log: (N, n) fitted trajectory
    y_hat: list[np.ndarray]              # per log: (N, 3) fitted outputs
    cost: float                          # (3.2), sum over logs
    cost_per_log: list[float]
    status: str
    iterations: int
    build_s: float
    solve_s: float
    discretisation: str
    substeps: int
    split_names: dict[str, tuple[str, str]] = field(default_factory=dict)
    autocorrelation_factor: float = 1.0
    cog_passes: int = 1                  # fits of the sensor-timing alternation
    #: free parameter -> (lower, upper, scale) of the search, in the parameter's units
    bounds: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def at_bound(self) -> list[str]:
        """Free parameters that ended on a bound of the search (within 0.1 % of their
        scale, the size of the start value)."""
        out = []
        for n, (lo, hi, scale) in self.bounds.items():
            v = self.theta.get(n)
            if v is None:
                continue
            tol = 1e-3 * abs(scale)
            if abs(v - lo) <= tol or (np.isfinite(hi) and abs(hi - v) <= tol):
                out.append(n)
        return out

    @property
    def wall_s(self) -> float:
        return self.build_s + self.solve_s

    @property
    def success(self) -> bool:
        return self.status in SUCCESS_STATUSES

    def flagged(self) -> list[str]:
        """Free parameters whose relative standard deviation exceeds POORLY_DETERMINED."""
        out = []
        for n in self.free_names:
            v, s = self.theta[n], self.theta_std.get(n, np.nan)
            if not np.isfinite(s) or abs(s) > POORLY_DETERMINED * max(abs(v), 1e-12):
                out.append(n)
        return out
