"""What the speed (ch. 5) and gear-shift (ch. 6) syntheses report alike.

Both designs are LQG/LTR loops (:class:`.lqg.LoopDesign`) on the Model 1 design model;
their ``drvid.controller/2`` documents share the head (params, vehicle, gear, ratios,
design parameters), the operating point, the loop figures (gains, observer, margins of
``F_y G`` (5.39) for both sensors, closed- and open-loop poles) and the pole-zero and
loop-transfer plots. Each synthesis adds its own entries between them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import lqg

if TYPE_CHECKING:
    from .design_model import DesignBasis

SCHEMA = "drvid.controller/2"


def round_sig(v, digits: int = 6):
    """Round floats (also inside lists/dicts) to ``digits`` significant digits."""
    if isinstance(v, dict):
        return {k: round_sig(x, digits) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [round_sig(x, digits) for x in v]
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v == 0 or not math.isfinite(v):
            return v
        return float(f"{v:.{digits}g}")
    if isinstance(v, np.ndarray):
        return round_sig(v.tolist(), digits)
    return v


def check_sensor(sensor: str) -> None:
    """Refuse an observer sensor other than engine (4.11) or wheel (4.12) speed."""
    if sensor not in lqg.SENSORS:
        raise ValueError(f"sensor must be engine or wheel, got {sensor!r}")


def other_sensor(sensor: str) -> str:
    """The sensor the design is compared with (its margins are reported beside)."""
    return "wheel" if sensor == "engine" else "engine"


def torque_limits(vehicle) -> tuple[float, float]:
    """Actuator limits ``(u_min, u_max)`` of the vehicle [Nm]."""
    return (vehicle.limits["u_min"], vehicle.limits["u_max"])


def document_head(kind: str, pf, basis: DesignBasis) -> dict:
    """The document's first entries: what was designed, from which params, for which gear."""
    dm = basis.dm
    return {
        "schema": SCHEMA,
        "kind": kind,
        "params_file": str(pf.path),
        "model": pf.model_name,
        "design_model": "model1",
        "vehicle": basis.vehicle.name,
        "gear": basis.gear,
        "ratios": {"i_t": basis.i_t, "i_f": basis.i_f, "i": dm.i},
        "design_parameters": round_sig(dict(dm.values)),
    }


def operating_point_entries(design, basis: DesignBasis, wheel_speed: float) -> dict:
    """``warnings`` (engine speed out of range at the operating point) and
    ``operating_point`` (wheel speed [rad/s], load [Nm], stationary x0 and u0)."""
    dm = basis.dm
    gear = basis.gear
    x0, u0 = design.operating_point()
    return {
        "warnings": [w for w in [basis.vehicle.engine_speed_warning(
            wheel_speed * dm.i, f"gear {gear} at wheel speed {wheel_speed:g} rad/s")] if w],
        "operating_point": {"wheel_speed": wheel_speed, "load": basis.load,
                            "state_names": list(dm.model.state_names),
                            "x0": round_sig(x0.tolist()), "u0": round_sig(u0)},
    }


def load_estimator_note(observer) -> str:
    """What the control law's ``l`` is when the observer estimates the load (5.53)."""
    return "; l = l_hat from the load estimator (5.53)" if observer.with_load else ""


def loop_entries(design, other) -> dict:
    """Gains, observer, margins for both sensors (robustness) and poles of a design."""
    obs = design.observer
    return {
        "gains": round_sig(design.gains.as_dict()),
        "observer": {"sensor": obs.sensor, "rho": obs.rho,
                     "Kf": round_sig(obs.Kf.ravel().tolist()),
                     "poles": lqg.complex_list(obs.poles),
                     "load_estimator": obs.with_load,
                     **({"load_noise": obs.load_noise} if obs.with_load else {})},
        "margins": round_sig(design.margins.as_dict()),
        "margins_other_sensor": {"sensor": other.sensor, "rho": other.rho,
                                 **round_sig(other.margins.as_dict())},
        "state_feedback_margins": round_sig(design.state_feedback_margins.as_dict()),
        "closed_loop_poles": lqg.complex_list(design.closed_loop_poles),
        "open_loop_poles": lqg.complex_list(design.open_loop_poles),
    }


def model3_plant_entry(plant3) -> dict | None:
    """The parameters of the Model 3 plant simulated (None: no Model 3 simulation)."""
    return None if plant3 is None else round_sig(dict(plant3.values))


def plot_design(d: Path, kind: str, design, other, dm, *, poles_title: str,
                loops_title: str, zeros: dict[str, np.ndarray]) -> list[str]:
    """``KIND_poles.png`` (pole-zero map) and ``KIND_loop.png`` (``F_y G`` (5.39) for both
    sensors and the full-state loop (5.38)) in folder ``d``; the paths written."""
    from .plots import plot_loops, plot_poles

    sensor, other_name = design.sensor, other.sensor
    return [
        plot_poles(d / f"{kind}_poles.png", poles_title, design.closed_loop_poles,
                   design.open_loop_poles, zeros),
        plot_loops(
            d / f"{kind}_loop.png", loops_title,
            {f"F_y G, {sensor} sensor": design.loop, f"F_y G, {other_name} sensor": other.loop,
             "full state": lqg.state_feedback_loop(dm.A, dm.B, design.gains.Kx)},
            {f"F_y G, {sensor} sensor": design.margins,
             f"F_y G, {other_name} sensor": other.margins,
             "full state": design.state_feedback_margins}),
    ]


def plot_folder(plot_dir) -> Path | None:
    """The plot folder, made if need be (None: no plots)."""
    if plot_dir is None:
        return None
    d = Path(plot_dir)
    d.mkdir(parents=True, exist_ok=True)
    return d
