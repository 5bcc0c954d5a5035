"""The design model of chapters 5-6 and the parameters it is built from.

* :class:`DesignModel` is the linear Model 1 the controllers are designed on
  ((4.2)-(4.5), taken from the model library's linearisation). Model 2/3
  parameters are reduced to it with a stiff clutch.
* :class:`TransmissionSplit` holds the transmission input side of Figure 6.1 that the
  transmission torque (6.5), (6.8), (6.22) needs.
* :func:`params_for_gear` takes a params file's parameters to another gear through its
  physical set; :func:`design_basis` is the step every synthesis starts with.

All speeds are rad/s, torques Nm, time s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from driveline_id.errors import ConfigError
from driveline_id.models import build_model, parse_model_name
from driveline_id.vehicle import Vehicle

from .lqg import StationaryMap, as_row, stationary_map

MODEL1_PARAMS = ("J1", "J2", "k", "c", "b1", "b2")
SPLITS = ("assumption", "physical")
#: load of the operating point when the params hold none [Nm] (Example 5.1)
DEFAULT_LOAD = 3000.0


class GearError(ConfigError):
    """The requested gear is not one the params file describes: the file cannot serve the
    request (exit 1, as for validate and fit)."""


def reduce_to_model1(base: str, values: dict, i_t: float, i_f: float) -> dict[str, float]:
    """Model 1 parameters (4.5) of a params set of any base model.

    Model 2/3 become Model 1 with a stiff clutch: ``J1 = J1' + J2'/i_t^2``,
    ``b1 = b2'/i_t^2``, ``J2 = J3'``, ``b2 = b3'``, ``k = k_d``, ``c = c_d`` (primes:
    the Model 2 labels (4.8)). A separate final drive (``J_f``, ``b_f``) is lumped
    into J1, b1 as ``J_f/i^2``, ``b_f/i^2``.

    Raises
    ------
    ConfigError
        If a parameter the reduction needs is missing.
    """
    i = i_t * i_f
    need = MODEL1_PARAMS if base == "model1" else ("J1", "J2", "J3", "k_d", "c_d", "b2", "b3")
    missing = [n for n in need if n not in values]
    if missing:
        raise ConfigError(f"params: missing parameter {missing[0]!r} needed by the {base} "
                          f"controller design model")
    v = {k: float(values[k]) for k in need}
    if base == "model1":
        out = dict(v)
    else:
        out = {"J1": v["J1"] + v["J2"] / i_t**2, "J2": v["J3"], "k": v["k_d"], "c": v["c_d"],
               "b1": v["b2"] / i_t**2, "b2": v["b3"]}
    if "J_f" in values:
        out["J1"] += float(values["J_f"]) / i**2
    if "b_f" in values:
        out["b1"] += float(values["b_f"]) / i**2
    return out


@dataclass
class DesignModel:
    """Linear Model 1 (4.1)-(4.5) the controllers are designed on.

    Attributes
    ----------
    model
        The Model 1 of the model library for the params' ratios.
    values
        Model 1 parameters J1, J2, k, c, b1, b2 [SI units].
    A, B, H, C
        ``x' = A x + B u + H l``, ``y = C x`` (rows engine, transmission, wheel speed),
        from the model library's linearisation.
    """

    model: object
    values: dict[str, float]
    A: np.ndarray
    B: np.ndarray
    H: np.ndarray
    C: np.ndarray
    stationary: StationaryMap = field(init=False)

    def __post_init__(self) -> None:
        self.stationary = stationary_map(self.A, self.B, self.H, self.M_w)

    @property
    def i_t(self) -> float:
        return float(self.model.i_t)

    @property
    def i_f(self) -> float:
        return float(self.model.i_f)

    @property
    def i(self) -> float:
        """Conversion ratio ``i = i_t i_f`` (4.5)."""
        return self.i_t * self.i_f

    @property
    def M_w(self) -> np.ndarray:
        """Wheel-speed row ``C_w`` (4.12): the speed controller's performance output (4.24)."""
        return as_row(self.C[2])

    @property
    def C_m(self) -> np.ndarray:
        """Engine-speed row ``C_m`` (4.11)."""
        return as_row(self.C[0])

    @property
    def n(self) -> int:
        return self.A.shape[0]


def design_model(values: dict, i_t: float, i_f: float, vehicle: Vehicle | None = None,
                 base: str = "model1") -> DesignModel:
    """The Model 1 design model for a params set (reduced from Model 2/3 if need be)."""
    v1 = reduce_to_model1(base, values, i_t, i_f)
    m = build_model("model1", i_t=i_t, i_f=i_f, vehicle=vehicle)
    A, B, H, C = m.linearise({**v1, "l": 0.0})
    return DesignModel(m, v1, A, B, H, C)


# --- transmission torque (6.5), (6.8), (6.22) ------------------------------------------

@dataclass(frozen=True)
class TransmissionSplit:
    """Parameters of the transmission input side (Figure 6.1) for the torque z.

    Attributes
    ----------
    J_in
        Inertia turning with the engine up to the cogwheels [kg m^2]: ``J_m + J_t1`` for
        Model 1 (6.5), ``J_t1`` for Model 2/3 (6.22) (where the engine inertia is J1).
    b_t1
        Viscous friction of the transmission input shaft [Nm s/rad].
    method
        ``assumption`` (Assumption 6.1 with (6.19)-(6.20), (6.30)-(6.31)) or ``physical``
        (J_m, J_t1, b_t1 of the vehicle's physical set).
    """

    J_in: float
    b_t1: float
    method: str


def transmission_split(base: str, values: dict, i_t: float, method: str = "assumption",
                       vehicle: Vehicle | None = None) -> TransmissionSplit:
    """``J_m + J_t1`` and ``b_t1`` (Model 1) or ``J_t1``, ``b_t1`` (Model 2/3).

    With ``assumption`` (the thesis): Model 1 uses (6.19)-(6.20),
    ``J_m + J_t1 = J1 i_t^2/(1 + i_t^2)``, ``b_t1 = b1 i_t^2/(1 + i_t^2)``; Model 2/3 use
    (6.13)-(6.14) on the transmission inertia, ``J_t1 = J2/(1 + i_t^2)``,
    ``b_t1 = b2/(1 + i_t^2)`` (the factor ``i_t^2/(1 + i_t^2)`` printed in (6.28)-(6.31)
    contradicts (6.13)-(6.14) and would make ``J_t1 i_t^2 > J2``).
    With ``physical``: ``J_m + J_t1`` and ``b_t1`` from the vehicle config.
    """
    if method not in SPLITS:
        raise ConfigError(f"transmission split must be one of {', '.join(SPLITS)}, "
                          f"got {method!r}")
    f = i_t**2 / (1.0 + i_t**2)
    if method == "physical":
        if vehicle is None:
            raise ConfigError("the physical transmission split needs a vehicle config")
        ph = vehicle.physical
        j_in = ph["J_m"] + ph["J_t1"] if base == "model1" else ph["J_t1"]
        return TransmissionSplit(float(j_in), float(ph["b_t1"]), method)
    if base == "model1":
        return TransmissionSplit(float(values["J1"]) * f, float(values["b1"]) * f, method)
    return TransmissionSplit(float(values["J2"]) / (1 + i_t**2),
                             float(values["b2"]) / (1 + i_t**2), method)


# --- params and gears -------------------------------------------------------------------

def params_for_gear(pf, gear: int | None, vehicle: Vehicle) -> tuple[int, dict, float, float]:
    """Parameters and ratios of a params file for a gear.

    The gear the file was fitted for gives its own parameters and ratios (they take
    precedence over the vehicle config). Another gear works only through a physical
    parameter set (the file's ``physical`` section over the vehicle's): then the
    lumped parameters are computed for that gear's ratio of the vehicle (4.5)/(4.8).

    Returns
    -------
    gear, values, i_t, i_f

    Raises
    ------
    ConfigError
        If the gear is neither the file's nor derivable from a physical set in the file.
    """
    if gear is None or gear == pf.gear:
        return pf.gear, dict(pf.values), float(pf.ratios["i_t"]), float(pf.ratios["i_f"])
    if not pf.physical:
        raise GearError(
            f"params file {pf.path} describes gear {pf.gear}, not gear {gear}; fit a log of "
            f"gear {gear}, or give a params file with a 'physical' section, or use --gear "
            f"{pf.gear}")
    gear = vehicle.check_gear(gear)
    i_t = vehicle.transmission_ratio(gear)
    i_f = float(pf.ratios["i_f"])
    m = build_model(pf.model_name, i_t=i_t, i_f=i_f, vehicle=vehicle)
    physical = {**vehicle.physical, **pf.physical}
    values = {k: float(v) for k, v in m.lumped_from_physical(physical).items()}
    if "l" in pf.values:
        values["l"] = float(pf.values["l"])
    return gear, values, i_t, i_f


def gear_design_models(vehicle: Vehicle, gears: list[int], physical: dict | None = None,
                       i_f: float | None = None) -> dict[int, DesignModel]:
    """Model 1 design models of several gears from the vehicle's physical set (fig. 5.8)."""
    out: dict[int, DesignModel] = {}
    ph = {**vehicle.physical, **(physical or {})}
    for g in gears:
        if g not in vehicle.gears:
            continue
        i_t = vehicle.transmission_ratio(g)
        f = vehicle.i_f if i_f is None else i_f
        m = build_model("model1", i_t=i_t, i_f=f, vehicle=vehicle)
        out[g] = design_model(m.lumped_from_physical(ph), i_t, f, vehicle)
    return out


@dataclass
class DesignBasis:
    """What a synthesis designs on: the params' Model 1 at a gear and the operating load.

    Attributes
    ----------
    gear
        The gear designed for.
    values
        The params' lumped parameters for that gear (their own model) [SI units].
    i_t, i_f
        Transmission and final-drive ratios.
    vehicle
        The vehicle config, its physical set updated by the params' own.
    dm
        The Model 1 design model (4.1)-(4.5).
    load
        Load l of the operating point [Nm].
    """

    gear: int
    values: dict
    i_t: float
    i_f: float
    vehicle: Vehicle
    dm: DesignModel
    load: float


def design_basis(pf, vehicle: Vehicle, gear: int | None, load: float | None) -> DesignBasis:
    """The design model of params file ``pf`` for ``gear`` and the operating load.

    ``load`` None takes the params' load, else :data:`DEFAULT_LOAD` [Nm].

    Raises
    ------
    GearError
        A gear the params cannot serve (:func:`params_for_gear`).
    """
    gear, values, i_t, i_f = params_for_gear(pf, gear, vehicle)
    # the params' own physical set wins over the vehicle's for the other gears and Model 3
    if pf.physical:
        vehicle = replace(vehicle, physical={**vehicle.physical, **pf.physical})
    base = parse_model_name(pf.model_name).base
    dm = design_model(values, i_t, i_f, vehicle, base)
    if load is None:
        load = float(values.get("l", DEFAULT_LOAD))
    return DesignBasis(gear, values, i_t, i_f, vehicle, dm, load)
