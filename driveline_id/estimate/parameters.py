"""The free parameters of a fit: which lumped parameters are estimated, their start
values and bounds, and how they enter the decision vector (scaled to order one)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..models import DrivelineModel
from ..models.gears import GEAR_SPLITS, SPLIT_INFO, gear_scale
from ..models.gears import family as gear_family
from ..vehicle import Vehicle
from .options import FitOptions
from .start import split_start_values

#: smallest sensor lag alpha of a free fit, in RK4 sub-steps (RK4 is stable for a
#: first-order mode up to h / alpha = 2.78)
ALPHA_MIN_STEPS_RK4 = 0.5


def to_decision(value: float, scale: float, reciprocal: bool) -> float:
    """The scaled decision variable of a parameter value (``scale / value`` for a
    parameter estimated through its reciprocal, else ``value / scale``)."""
    if reciprocal:
        return scale / value if value > 0 else float("inf")
    return value / scale


def from_decision(v, scale: float, reciprocal: bool):
    """Inverse of :func:`to_decision` (floats and CasADi symbols)."""
    return scale / v if reciprocal else v * scale


def decision_rate(v: float, scale: float, reciprocal: bool) -> float:
    """|d value / d decision| at the decision value ``v`` (for the standard deviation)."""
    return scale / (v * v) if reciprocal else scale


def split_parameter_info(name: str) -> tuple[str, str]:
    """(unit, description) of a gear-independent parameter of a joint multi-gear fit."""
    return SPLIT_INFO[name]


def _all_splits() -> list[tuple[str, str]]:
    return [v for fam in GEAR_SPLITS.values() for v in fam.values()]


@dataclass
class FreeParameters:
    """The lumped parameters of a fit and how the free ones enter the decision vector.

    ``free_names`` are the decision parameters in the order of theta: lumped
    parameters, or in a joint fit over gears the two gear-independent parts of a
    gear-dependent one (``splits``, lumped = constant part + part * s(gear)). Each
    enters theta scaled to order one: value / scale, or scale / value for one
    estimated through its reciprocal (the cogs of a sensor). Values, scales and
    bounds are in each parameter's unit.
    """

    names: list[str]                      # every lumped parameter but the load l
    fixed: set[str]                       # held at their start values
    splits: dict[str, tuple[str, str]]    # lumped name -> (constant part, scaled part)
    family: str                           # gear family of the model (models.gears)
    start: dict[str, float]               # start values of the lumped parameters
    split_start: dict[str, float]         # start values of the split parts
    free_names: list[str]
    scales: dict[str, float]              # typical size of each free parameter
    lower: dict[str, float]
    upper: dict[str, float]
    theta0: dict[str, float]              # start value of each free parameter
    reciprocal: set[str]                  # estimated through scale / value
    symbol: ca.MX = field(init=False)     # theta, the scaled free parameters
    physical: dict[str, ca.MX] = field(init=False)   # free name -> its value in theta

    def __post_init__(self) -> None:
        self.symbol = ca.MX.sym("theta", len(self.free_names))
        self.physical = {nm: from_decision(self.symbol[k], self.scales[nm],
                                           nm in self.reciprocal)
                         for k, nm in enumerate(self.free_names)}

    @property
    def n_theta(self) -> int:
        return len(self.free_names)

    def lumped_vector(self, model: DrivelineModel, load) -> ca.MX:
        """The model's parameter vector (load ``l`` last) as a function of theta."""
        s_gear = gear_scale(self.family, model.i_t)
        parts = []
        for nm in self.names:
            if nm in self.fixed:
                parts.append(ca.MX(self.start[nm]))
            elif nm in self.splits:
                a, b = self.splits[nm]
                parts.append(self.physical[a] + self.physical[b] * s_gear)
            else:
                parts.append(self.physical[nm])
        parts.append(load)
        return ca.vertcat(*parts)

    def start_vector(self, model: DrivelineModel) -> np.ndarray:
        """The model's parameter vector at the start values (its default load)."""
        p = model.parameter_vector({k: v for k, v in self.start.items()
                                    if k in model.param_names})
        if self.splits:
            s_gear = gear_scale(self.family, model.i_t)
            for nm, (a, b) in self.splits.items():
                p[model.param_names.index(nm)] = self.split_start[a] + self.split_start[b] * s_gear
        return p

    def decision_start(self) -> np.ndarray:
        """theta at the start values."""
        return np.array([to_decision(self.theta0[n], self.scales[n], n in self.reciprocal)
                         for n in self.free_names])

    def decision_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of theta (a reciprocal swaps the parameter's bounds)."""
        rec, sc = self.reciprocal, self.scales
        lower = np.array([to_decision(self.upper[n] if n in rec else self.lower[n], sc[n],
                                      n in rec) for n in self.free_names])
        upper = np.array([to_decision(self.lower[n] if n in rec else self.upper[n], sc[n],
                                      n in rec) for n in self.free_names])
        return lower, upper

    def values(self, theta: np.ndarray) -> dict[str, float]:
        """The free parameters' values at the decision values ``theta``."""
        return {nm: float(from_decision(theta[k], self.scales[nm], nm in self.reciprocal))
                for k, nm in enumerate(self.free_names)}

    def std(self, theta: np.ndarray, cov: np.ndarray) -> dict[str, float]:
        """Standard deviations of the free parameters from the covariance of theta."""
        return {nm: float(np.sqrt(max(cov[k, k], 0.0))
                          * decision_rate(theta[k], self.scales[nm], nm in self.reciprocal))
                for k, nm in enumerate(self.free_names)}

    def keep_alpha_stable(self, theta_lower: np.ndarray, theta_start: np.ndarray,
                          h_sub: float, discretisation: str) -> None:
        """Raise the sensor lag's lower bound and start to where the fixed-step scheme
        with sub-step ``h_sub`` [s] is stable (in place, also in ``theta_lower`` and
        ``theta_start``)."""
        if "alpha" not in self.free_names:
            return
        k_a = self.free_names.index("alpha")
        a_min = h_sub * (ALPHA_MIN_STEPS_RK4 if discretisation == "rk4" else 1.0)
        theta_lower[k_a] = max(theta_lower[k_a], a_min / self.scales["alpha"])
        self.lower["alpha"] = max(self.lower["alpha"], a_min)
        self.theta0["alpha"] = max(self.theta0["alpha"], 2 * a_min)
        theta_start[k_a] = self.theta0["alpha"] / self.scales["alpha"]


def free_parameters(models: Sequence[DrivelineModel], opts: FitOptions,
                    veh: Vehicle) -> FreeParameters:
    """The free parameters of a fit of ``models`` (one per log) with ``opts``.

    Raises
    ------
    ModelError
        ``opts`` names a parameter the model does not have.
    """
    m0 = models[0]
    names = [n for n in m0.param_names if n != "l"]
    for nm in list(opts.fix) + list(opts.free) + list(opts.init):
        if nm not in names and nm != "l" and not any(nm in s for s in _all_splits()):
            raise ModelError(f"model {m0.name} has no parameter {nm!r}; it has "
                             f"{', '.join(m0.param_names)}")
    fixed_default = {s.name for s in m0.parameters if s.fixed_by_default}
    fixed = (fixed_default - set(opts.free)) | set(opts.fix)
    gear_ratios = sorted({round(m.i_t, 9) for m in models})
    family = gear_family(m0.name)
    splits = {}
    if len(gear_ratios) > 1:
        splits = {k: v for k, v in GEAR_SPLITS[family].items() if k in names and k not in fixed}
    # starting values: vehicle physical set, overridden by --init
    start = m0.default_values()
    start.update({k: v for k, v in opts.init.items() if k in start})
    start.update(opts.fix)
    split_start = split_start_values(veh, m0.structure["propeller"])
    for k, v in opts.init.items():
        if k in split_start:
            split_start[k] = v
    return FreeParameters(names, fixed, splits, family, start, split_start,
                          **_free_set(m0, names, fixed, splits, start, split_start))


def _free_set(m0: DrivelineModel, names: list[str], fixed: set[str],
              splits: dict[str, tuple[str, str]], start: dict[str, float],
              split_start: dict[str, float]) -> dict:
    """The free names in theta's order with their scales, bounds and start values."""
    free_names: list[str] = []
    reciprocal: set[str] = set()
    scales: dict[str, float] = {}
    lower: dict[str, float] = {}
    upper: dict[str, float] = {}
    theta0: dict[str, float] = {}
    for nm in names:
        if nm in fixed:
            continue
        spec = m0.spec(nm)
        parts = splits.get(nm)
        if parts:
            for q in parts:
                v0 = split_start[q]
                free_names.append(q)
                theta0[q] = v0
                scales[q] = max(abs(v0), 1e-3 * spec.scale)
                lower[q], upper[q] = 0.0, 1e3 * scales[q]
        else:
            free_names.append(nm)
            theta0[nm] = start[nm]
            scales[nm] = spec.scale if spec.scale > 0 else 1.0
            lower[nm], upper[nm] = spec.lower, spec.upper
            if spec.reciprocal:
                reciprocal.add(nm)
    return {"free_names": free_names, "scales": scales, "lower": lower, "upper": upper,
            "theta0": theta0, "reciprocal": reciprocal}
