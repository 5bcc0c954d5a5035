"""Quantities a model cannot do without, and the message that names a missing one.

A config that lacks a quantity a model needs (a bench has no transmission
inertia, final drive or air-drag constants; a hand-made truck config may have a
zero J_f) would make the right-hand side divide by zero, and the fit would fail
with a NaN message that names nothing. :func:`check_needed` refuses such a model
when it is built, naming the parameter and the config quantities it comes from.
"""

from __future__ import annotations

from typing import Any

from ..errors import ModelError
from .parameters import spec_for

#: parameters a model cannot do without (> 0), with the config quantities they come from
NEEDED = {
    "J1": "physical J_m, J_t1, J_t2, J_f (bench: plant.J1)",
    "J2": "physical J_w, truck m, r_w (bench: plant.J2)",
    "J2_clutch": "physical J_t1, J_t2, J_f (a bench has no transmission inertia)",
    "J3": "physical J_w, truck m, r_w",
    "J_f": "physical J_f (a bench has no final drive)",
    "k": "physical k_d (bench: plant.k)", "k_d": "physical k_d",
    "k_c": "physical k_c (a bench has no clutch)", "k_c1": "physical k_c1",
    "k_c2": "physical k_c2", "theta_c1": "physical theta_c1", "theta_c2": "physical theta_c2",
    "k_p": "physical k_p (a bench has no propeller shaft)",
}


def check_needed(model: Any) -> None:
    """Refuse a model whose inertia or stiffness is zero in the vehicle config.

    A zero inertia gives NaN in the right-hand side; the message names the quantity
    instead.

    Raises
    ------
    ModelError
        Naming the parameter, the config quantities it comes from and the config.
    """
    for n in model.param_names:
        if n in NEEDED and not model._defaults[n] > 0:
            key = "J2_clutch" if n == "J2" and model.structure["clutch"] else n
            raise ModelError(
                f"{model.name} needs {n} ({spec_for(n, 0.0).description}) > 0, but vehicle "
                f"config {model.vehicle.name!r} gives {model._defaults[n]:g} (from "
                f"{NEEDED[key]}): give the quantity in the config, or use a model without it")
    drag = model.chain.load.quadratic_drag is not None and not model.chain.load.drag_factor > 0
    if drag:
        raise ModelError(f"{model.name} needs the air-drag constants truck.A_a, rho_a, r_w > 0, "
                         f"but vehicle config {model.vehicle.name!r} gives 0 "
                         f"({model.vehicle.kind}): use a model without quadratic_air_drag")
