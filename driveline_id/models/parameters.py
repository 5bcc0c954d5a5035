"""Parameter metadata and the physical -> lumped parameter map (4.5), (4.8).

Every model parameter has a name (chapter 4's state-space labels), a unit, a
typical scale, bounds, and an expression in the gear-independent physical set
of the vehicle config. The expressions are plain arithmetic, so they work on
floats and on CasADi symbols alike: the joint multi-gear fit uses them to share
the physical parameters between logs of different gears.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

#: (unit, description) of every parameter name any model can have
PARAMETER_INFO: dict[str, tuple[str, str]] = {
    "J1": ("kg m^2", "first inertia"),
    "J2": ("kg m^2", "second inertia"),
    "J3": ("kg m^2", "third inertia: wheels and vehicle mass, J_w + m r_w^2"),
    "J_f": ("kg m^2", "final-drive inertia, referred to its output"),
    "k": ("Nm/rad", "drive-shaft stiffness"),
    "c": ("Nm s/rad", "drive-shaft internal damping"),
    "k_d": ("Nm/rad", "drive-shaft stiffness"),
    "c_d": ("Nm s/rad", "drive-shaft internal damping"),
    "k_c": ("Nm/rad", "clutch stiffness"),
    "c_c": ("Nm s/rad", "clutch damping"),
    "k_c1": ("Nm/rad", "clutch spring, soft stage stiffness"),
    "k_c2": ("Nm/rad", "clutch spring, stiff stage stiffness"),
    "theta_c1": ("rad", "clutch spring, end of the soft stage"),
    "theta_c2": ("rad", "clutch spring, mechanical end stop"),
    "k_p": ("Nm/rad", "propeller-shaft stiffness"),
    "c_p": ("Nm s/rad", "propeller-shaft damping"),
    "b1": ("Nm s/rad", "viscous friction on the first inertia"),
    "b2": ("Nm s/rad", "viscous friction on the second inertia"),
    "b3": ("Nm s/rad", "viscous friction on the third inertia"),
    "b_f": ("Nm s/rad", "final-drive viscous friction"),
    "alpha": ("s", "transmission speed sensor time constant (3.6)"),
    "Fc1": ("Nm", "Coulomb friction on the first inertia"),
    "Fc2": ("Nm", "Coulomb friction on the last inertia"),
    "alpha_b": ("rad", "drive-shaft backlash half width (2.53)"),
    "c_w": ("-", "air drag coefficient in the quadratic drag (2.52)"),
    "l": ("Nm", "load r_w m (c_r1 + g sin(slope)) (4.2)"),
    "cogs_engine": ("1/rev", "cogs per revolution of the engine speed sensor"),
    "cogs_transmission": ("1/rev", "cogs per revolution of the transmission speed sensor"),
    "cogs_wheel": ("1/rev", "cogs per revolution of the wheel speed sensor"),
}

#: fewest and most cogs per revolution a fitted cog-wheel sensor may have: below 2 the
#: first-order reading model means nothing; at 1e5 the reading delay is below a
#: microsecond at walking speed, i.e. no measurable cog delay (a fine pulse wheel)
COGS_RANGE = (2.0, 1e5)



@dataclass(frozen=True)
class ParameterSpec:
    """Metadata of one model parameter."""

    name: str
    unit: str
    description: str
    default: float
    lower: float
    upper: float
    positive: bool
    scale: float
    fixed_by_default: bool = False
    #: estimated through its reciprocal (scale / value): the cogs of a sensor, whose
    #: effect, the reading delay, is proportional to 1/cogs and vanishes for a fine
    #: pulse wheel (cogs -> infinity)
    reciprocal: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "unit": self.unit, "description": self.description,
            "default": self.default, "lower": self.lower, "upper": self.upper,
            "positive": self.positive, "scale": self.scale, "fixed": self.fixed_by_default,
        }


#: a physical -> lumped expression: f(phys, truck, i_t, i_f) -> value
Mapping = Callable[[dict, dict, float, float], Any]


def _j_total_trans(ph: dict, i_t: float) -> Any:
    # (6.11): J_t = i_t^2 J_t1 + J_t2, referred to the transmission output
    return i_t * i_t * ph["J_t1"] + ph["J_t2"]


def _b_total_trans(ph: dict, i_t: float) -> Any:
    # (6.12): b_t = i_t^2 b_t1 + b_t2
    return i_t * i_t * ph["b_t1"] + ph["b_t2"]


def _vehicle_inertia(ph: dict, tr: dict) -> Any:
    return ph["J_w"] + tr["m"] * tr["r_w"] ** 2


def _wheel_friction(ph: dict, tr: dict, linear_air: bool) -> Any:
    # (4.5) b2 = b_w + c_w A_a rho_a r_w^3 + m c_r2 r_w^2 ; without the air part when the
    # quadratic drag (2.52) models it
    b = ph["b_w"] + tr["m"] * tr["c_r2"] * tr["r_w"] ** 2
    if linear_air:
        b = b + tr["c_w"] * tr["A_a"] * tr["rho_a"] * tr["r_w"] ** 3
    return b


def lumped_map(name: str, structure: dict) -> Mapping:
    """The physical -> lumped expression of parameter ``name`` in a model structure.

    ``structure`` holds booleans: ``clutch`` (model 2/3 family), ``propeller``,
    ``quadratic_drag``.
    """
    clutch = structure["clutch"]
    prop = structure["propeller"]
    lin_air = not structure["quadratic_drag"]

    def j1(ph, tr, it, i_f):
        if clutch:
            return ph["J_m"]
        # (4.5) J1 = J_m + J_t/i_t^2 + J_f/(i_t i_f)^2 ; J_f is separate with a flexible
        # propeller shaft
        j = ph["J_m"] + _j_total_trans(ph, it) / it**2
        return j if prop else j + ph["J_f"] / (it * i_f) ** 2

    def j2(ph, tr, it, i_f):
        if not clutch:
            return _vehicle_inertia(ph, tr)
        # (4.8) J2 = J_t + J_f / i_f^2
        j = _j_total_trans(ph, it)
        return j if prop else j + ph["J_f"] / i_f**2

    def b1(ph, tr, it, i_f):
        b = _b_total_trans(ph, it) / it**2
        return b if prop else b + ph["b_f"] / (it * i_f) ** 2

    def b2(ph, tr, it, i_f):
        if not clutch:
            return _wheel_friction(ph, tr, lin_air)
        b = _b_total_trans(ph, it)
        return b if prop else b + ph["b_f"] / i_f**2

    table: dict[str, Mapping] = {
        "J1": j1,
        "J2": j2,
        "J3": lambda ph, tr, it, i_f: _vehicle_inertia(ph, tr),
        "J_f": lambda ph, tr, it, i_f: ph["J_f"],
        "b1": b1,
        "b2": b2,
        "b3": lambda ph, tr, it, i_f: _wheel_friction(ph, tr, lin_air),
        "b_f": lambda ph, tr, it, i_f: ph["b_f"],
        "k": lambda ph, tr, it, i_f: ph["k_d"],
        "c": lambda ph, tr, it, i_f: ph["c_d"],
        "c_w": lambda ph, tr, it, i_f: tr["c_w"],
        # Coulomb friction referred to the first / the last inertia; a truck config
        # states none (0: the model starts from a small value)
        "Fc1": lambda ph, tr, it, i_f: ph.get("F_c1", 0.0),
        "Fc2": lambda ph, tr, it, i_f: ph.get("F_c2", 0.0),
    }
    for same in ("k_d", "c_d", "k_c", "c_c", "k_c1", "k_c2", "theta_c1", "theta_c2",
                 "k_p", "c_p", "alpha", "alpha_b"):
        table[same] = (lambda key: (lambda ph, tr, it, i_f: ph[key]))(same)
    if name not in table:
        raise KeyError(name)
    return table[name]


def spec_for(name: str, default: float, fixed: bool = False) -> ParameterSpec:
    """Metadata of ``name`` with a default value; bounds wide around physical values."""
    unit, desc = PARAMETER_INFO[name]
    if name == "l":
        scale = max(1000.0, abs(default))
        return ParameterSpec(name, unit, desc, default, -1e6, 1e6, False, scale, fixed)
    if name == "c_w":
        return ParameterSpec(name, unit, desc, default, 0.0, 5.0, True, 1.0, fixed)
    if name == "alpha_b":
        return ParameterSpec(name, unit, desc, default, 0.0, 0.5, True, max(default, 1e-3), fixed)
    if name.startswith("cogs_"):
        return ParameterSpec(name, unit, desc, default, COGS_RANGE[0], COGS_RANGE[1], True,
                             default, fixed, reciprocal=True)
    if name.startswith("theta_c"):
        return ParameterSpec(name, unit, desc, default, 1e-4, 1.0, True, default, fixed)
    scale = abs(default) if default != 0 else 1.0
    return ParameterSpec(name, unit, desc, default, 0.0, 1e3 * scale, True, scale, fixed)
