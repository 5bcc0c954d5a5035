"""The accelerator profile of a synthetic drive, planned on a rigid model of the truck.

The driver alternately presses and releases the pedal and keeps the wheel speed in
a band; each level is the fuel torque that takes the rigid truck (all inertias
lumped) to a drawn target speed (:mod:`driveline_id.synthetic`, section Drive).
The engine friction torque is a polynomial in the engine speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError
from .models import DrivelineModel

if TYPE_CHECKING:
    from .synthetic import DriveSpec


@dataclass
class _Rigid:
    """Rigid truck: J ẇ = r (M_m - m0 - m1 w), w the wheel speed, r = omega_m / w."""

    J: float        # kg m^2, all inertias referred to the wheel
    r: float        # engine speed / wheel speed
    m0: float       # Nm, stationary fuel torque at w = 0 (affine fit)
    m1: float       # Nm s/rad, its slope in the wheel speed

    @property
    def rate(self) -> float:
        return self.r * self.m1 / self.J

    def speed_after(self, w: float, level: float, T: float) -> float:
        w_ss = (level - self.m0) / self.m1
        return w_ss + (w - w_ss) * math.exp(-self.rate * T)

    def level_for(self, w: float, target: float, T: float) -> float:
        e = math.exp(-self.rate * T)
        w_ss = (target - w * e) / (1.0 - e)
        return self.m0 + self.m1 * w_ss


def _friction(coeffs: tuple[float, ...], omega_m):
    """Engine friction torque M_fr:m = f0 + f1 omega_m + ... [Nm] at engine speed omega_m."""
    return np.polynomial.polynomial.polyval(omega_m, np.asarray(coeffs, dtype=float))


def _rigid_model(model: DrivelineModel, p: np.ndarray, w0: float, load: float,
                 friction: tuple[float, ...]) -> tuple[_Rigid, np.ndarray, float]:
    """The rigid truck about wheel speed ``w0`` [rad/s], the model's stationary state there
    and the fuel torque M_m [Nm] that holds it (friction included)."""
    names = model.state_names
    x0, u0 = model.stationary_point(p, w0, load)
    x1, u1 = model.stationary_point(p, 1.05 * w0, load)
    values = model.values_from_vector(p)
    J = 0.0
    for j in model.chain.inertias:
        ratio = x0[names.index(j.speed_state)] / w0
        J += values[j.J] * j.scale * ratio**2
    r = x0[names.index("theta_m_dot")] / w0
    M0 = u0 + float(_friction(friction, x0[names.index("theta_m_dot")]))
    M1 = u1 + float(_friction(friction, x1[names.index("theta_m_dot")]))
    m1 = (M1 - M0) / (0.05 * w0)
    if not m1 > 0:
        raise InputError(f"synthetic drive: the stationary torque of {model.name} does not "
                         f"grow with the speed near {w0:.3g} rad/s; check the parameters")
    return _Rigid(J=J, r=r, m0=M0 - m1 * w0, m1=m1), x0, M0


def _off_clock(t: float) -> float:
    """``t`` moved by half a millisecond if it falls on the 1 ms logging clock."""
    return t + 5e-4 if abs(t * 1000.0 - round(t * 1000.0)) < 1e-6 else t


def _profile(spec: DriveSpec, rigid: _Rigid, w0: float, M0: float, u_max: float,
             duration: float, rng: np.random.Generator) -> dict[str, list[float]]:
    """Step instants [s], new levels [Nm] and ramp times [s] of the accelerator."""
    lo, hi = spec.speed_band[0] * w0, spec.speed_band[1] * w0
    times, levels, ramps = [], [], []
    t = float(rng.uniform(*spec.initial_hold))
    w, level, press = w0, M0, True
    while t < duration:
        T = float(rng.uniform(*spec.step_interval))
        if press:
            target = float(rng.uniform(max(min(w, hi), w0), hi))
        else:
            target = float(rng.uniform(lo, min(max(w, lo), w0)))
        new = rigid.level_for(w, target, T)
        if press:
            new = max(new, level + spec.min_step)
        else:
            new = min(new, level - spec.min_step)
        new = min(max(new, 0.0), u_max)
        # rounded as the truth file records them, so that the record is exact
        new = round(new, 3)
        times.append(_off_clock(round(t, 6)))
        levels.append(new)
        ramps.append(round(float(rng.uniform(*spec.ramp_time)), 6))
        w = rigid.speed_after(w, new, T)
        level, press = new, not press
        t += T
    return {"time": times, "level": levels, "ramp": ramps}


def fuel_torque(profile: dict[str, list[float]], M0: float, t: np.ndarray) -> np.ndarray:
    """Fuel torque M_m [Nm] at times ``t`` [s]: held levels joined by linear ramps."""
    bt, bv = [0.0], [M0]
    prev = M0
    for ts, lv, rp in zip(profile["time"], profile["level"], profile["ramp"], strict=True):
        bt += [ts, ts + rp]
        bv += [prev, lv]
        prev = lv
    return np.interp(np.asarray(t, dtype=float), bt, bv)
