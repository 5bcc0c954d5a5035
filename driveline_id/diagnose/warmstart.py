"""Candidates: the extended model's name, and warm starts from the current fit."""

from __future__ import annotations

import numpy as np

from ..models import DrivelineModel, parse_model_name
from ..models.library import SENSOR_EFFECTS, all_effects
from ..vehicle import Vehicle


def extended_name(model_name: str, effect: str) -> str | None:
    """Canonical name of ``model_name`` plus ``effect``, or None if it has it already."""
    if effect in all_effects(model_name):
        return None
    return parse_model_name(model_name + "+" + effect).canonical


def warm_start(before: DrivelineModel, values: dict[str, float], after: DrivelineModel,
               vehicle: Vehicle) -> dict[str, float]:
    """Starting values for ``after`` from a fit of ``before``.

    Same-named parameters keep their values. From the Model 1 family to the
    clutch family (Model 2/3) the inertias and frictions are split at the
    clutch: J1 = J_m of the vehicle, J2 = (J1 - J_m) i_t^2 (the vehicle's J2 if
    that is below a quarter of it), J3 = J2,
    k_d = k, c_d = c, b2 = b1 i_t^2, b3 = b2. When a propeller shaft is added,
    the drive shaft starts where the series connection (3.4)-(3.5) of it and
    the propeller shaft equals the current drive shaft. When the quadratic air
    drag is added, the linear air-drag part leaves the wheel friction (2.52).
    """
    init = {k: float(v) for k, v in values.items() if k in after.param_names and k != "l"}
    it, i_f = after.i_t, after.i_f
    if not before.structure["clutch"] and after.structure["clutch"]:
        jm = float(vehicle.physical["J_m"])
        j1 = float(values["J1"])
        d = after.default_values()
        init["J1"] = jm
        # the split is meaningless when the fitted J1 is not above J_m (a soft clutch
        # makes Model 1's lumped inertia small): then the vehicle's value
        j2 = (j1 - jm) * it**2
        init["J2"] = j2 if j2 > 0.25 * d["J2"] else d["J2"]
        init["J3"] = float(values["J2"])
        init["k_d"] = float(values["k"])
        init["c_d"] = float(values["c"])
        init["b2"] = max(float(values["b1"]), 1e-3) * it**2
        init["b3"] = float(values["b2"])
        for n in ("J2", "b2"):
            if n not in after.param_names:
                init.pop(n, None)
    if after.structure["propeller"] and not before.structure["propeller"]:
        d = after.default_values()
        kname, cname = ("k_d", "c_d") if after.structure["clutch"] else ("k", "c")
        k = init.get(kname, d[kname])
        c = init.get(cname, d[cname])
        kp = init.get("k_p", d["k_p"]) * i_f**2
        cp = init.get("c_p", d["c_p"]) * i_f**2
        if kp > 1.5 * k:
            kd = k * kp / (kp - k)
            init[kname] = kd
            # low-frequency damping of the series connection:
            # c = (c_p' k_d^2 + c_d k_p'^2) / (k_p' + k_d)^2, primes referred to the wheel
            cd = (c * (kp + kd) ** 2 - cp * kd**2) / kp**2
            if cd > 0.5 * c:
                init[cname] = cd
        # the final drive leaves the first (or second) inertia
        jname = "J2" if after.structure["clutch"] else "J1"
        scale = 1.0 / i_f**2 if after.structure["clutch"] else 1.0 / (it * i_f) ** 2
        if jname in init:
            init[jname] = max(init[jname] - d["J_f"] * scale, 0.5 * init[jname])
    if after.structure["quadratic_drag"] and not before.structure["quadratic_drag"]:
        tr = vehicle.truck
        bname = "b3" if after.structure["clutch"] else "b2"
        lin = tr["c_w"] * tr["A_a"] * tr["rho_a"] * tr["r_w"] ** 3
        if bname in init:
            init[bname] = max(init[bname] - lin, 0.1 * init[bname])
    return init


def warm_states(before: DrivelineModel, values: dict[str, float], X: np.ndarray,
                y_hat: np.ndarray, u: np.ndarray, dt: float, after: DrivelineModel,
                init: dict[str, float]) -> np.ndarray:
    """State trajectory guess for ``after`` from the fitted trajectory ``X`` of ``before``.

    Same-named states are copied. A new torsion carries the torque the current
    fit puts through that part of the chain: a propeller shaft in series takes
    its share of the drive-shaft torsion (3.4), a clutch the torque
    u - J1 d(omega_m)/dt, a backlash widens the torsion by alpha_b. A sensor
    state starts at the fitted transmission output.
    """
    names_b = before.state_names
    names_a = after.state_names
    N = X.shape[0]
    out = np.zeros((N, len(names_a)))
    col = {n: X[:, k] for k, n in enumerate(names_b)}
    wm = col["theta_m_dot"]
    if "theta_t_dot" not in col:
        col["theta_t_dot"] = wm / before.i_t
    if "theta_p_dot" not in col:
        col["theta_p_dot"] = col["theta_t_dot"]
    kb = values.get("k_d", values.get("k"))
    M_d = kb * col["drive_shaft_torsion"]          # wheel-side drive-shaft torque
    p = after.default_values()
    p.update(init)
    kd = p.get("k_d", p.get("k"))
    for j, n in enumerate(names_a):
        if n == "drive_shaft_torsion":
            phi = M_d / kd
            if "alpha_b" in p and p["alpha_b"] > 0:
                phi = phi + np.sign(phi) * p["alpha_b"]
            out[:, j] = phi
        elif n == "propeller_torsion":
            out[:, j] = M_d / (after.i_f * p["k_p"])
        elif n == "clutch_torsion":
            if "clutch_torsion" in col and before.base == after.base:
                out[:, j] = col["clutch_torsion"]
                continue
            if "clutch_torsion" in col and "k_c" in values:
                Mc = values["k_c"] * col["clutch_torsion"]
            else:
                Mc = u[:N] - p["J1"] * np.gradient(wm, dt)
            if after.base == "model3":
                out[:, j] = _clutch_angle(Mc, p)
            else:
                out[:, j] = Mc / p["k_c"]
        elif n == "transmission_sensor":
            out[:, j] = col.get("transmission_sensor", y_hat[:N, 1])
        elif n in col:
            out[:, j] = col[n]
    return out


def _clutch_angle(M: np.ndarray, p: dict) -> np.ndarray:
    """Inverse of the piecewise-linear clutch spring (2.48) (without the end stop)."""
    k1, k2, t1 = p["k_c1"], p["k_c2"], p["theta_c1"]
    m1 = k1 * t1
    a = np.abs(M)
    x = np.where(a <= m1, a / k1, t1 + (a - m1) / k2)
    return np.sign(M) * x


def physical_name(model_name: str) -> str:
    """``model_name`` without the sensor reading effects (``cog_wheel_averaging``)."""
    mn = parse_model_name(model_name)
    return "+".join([mn.base, *(e for e in mn.effects if e not in SENSOR_EFFECTS)])
