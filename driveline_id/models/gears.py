"""The gear dependence of the lumped parameters: one home for the split and s(gear).

A fit over logs of several gears shares the gear-independent parameters: of the
Model 1 family J1 = J_in + J_out s and b1 = b_in + b_out s with s = 1/i_t^2 (the
transmission output side referred to the engine, (4.5)); of the clutch family
(Models 2 and 3, and Model 1 with ``clutch_flexibility``) J2 = J_out + J_t1 s and
b2 = b_out + b_t1 s with s = i_t^2 ((4.8), the transmission input side referred to
its output). The family is the model's structure: whether it has a flexible clutch.
"""

from __future__ import annotations

#: family -> {lumped parameter: (constant part, part times s(gear))}
GEAR_SPLITS: dict[str, dict[str, tuple[str, str]]] = {
    "model1": {"J1": ("J_in", "J_out"), "b1": ("b_in", "b_out")},
    "clutch": {"J2": ("J_out", "J_t1"), "b2": ("b_out", "b_t1")},
}
#: every gear-independent parameter of a joint fit over gears
SPLIT_NAMES: tuple[str, ...] = ("J_in", "J_out", "J_t1", "b_in", "b_out", "b_t1")
#: (unit, description) of each of them
SPLIT_INFO: dict[str, tuple[str, str]] = {
    "J_in": ("kg m^2", "engine and transmission input side, J_m + J_t1"),
    "J_out": ("kg m^2", "transmission output side and final drive, referred to the "
              "transmission output, J_t2 + J_f/i_f^2"),
    "J_t1": ("kg m^2", "transmission input side J_t1 (6.11)"),
    "b_in": ("Nm s/rad", "viscous friction, transmission input side b_t1"),
    "b_out": ("Nm s/rad", "viscous friction, output side b_t2 + b_f/i_f^2"),
    "b_t1": ("Nm s/rad", "viscous friction, transmission input side b_t1 (6.12)"),
}


def family(model_name: str) -> str:
    """``clutch`` for a model with a flexible clutch (Models 2, 3, ``clutch_flexibility``),
    else ``model1``."""
    from .library import parse_model_name

    # the parser names Model 1 with a flexible clutch model2
    return "clutch" if parse_model_name(model_name).base in ("model2", "model3") else "model1"


def gear_scale(family_name: str, i_t: float) -> float:
    """s(gear) of :data:`GEAR_SPLITS`: 1/i_t^2 for the Model 1 family, i_t^2 else."""
    return 1.0 / i_t**2 if family_name == "model1" else i_t**2
