"""Synthetic logs of a two-inertia test bench (``kind: bench`` configs).

A bench log is made the way a bench records: a multisine motor current (the
torque input divided by the torque constant), the motor and load encoder speeds,
optionally a motor-speed signal filtered by the bench's electronics. The motion
comes from the model library's own right-hand side (:mod:`driveline_id.models`),
integrated with RK4 at :data:`SUBSTEPS` steps per logging interval with the
multisine evaluated at each RK4 stage, so the data have no discretisation error
the fit would have to absorb. The speeds cross zero: a zero-mean multisine
drives the free bench back and forth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pandas as pd

from .models import build_model
from .vehicle import Vehicle, load_vehicle

#: RK4 steps per logging interval of the simulation
SUBSTEPS = 4


@dataclass
class BenchLog:
    """A simulated bench log and what made it."""

    frame: pd.DataFrame
    model: str
    truth: dict[str, float]
    settings: dict[str, float] = field(default_factory=dict)


def multisine(t: np.ndarray, amplitude: float, f_lo: float, f_hi: float, n_lines: int,
              seed: int) -> np.ndarray:
    """A zero-mean multisine [same unit as ``amplitude``] with ``n_lines`` log-spaced lines
    between ``f_lo`` and ``f_hi`` [Hz], random phases, RMS ``amplitude`` / sqrt(2)."""
    rng = np.random.default_rng(seed)
    freqs = np.geomspace(f_lo, f_hi, n_lines)
    phases = rng.uniform(0.0, 2.0 * np.pi, n_lines)
    x = np.sin(2.0 * np.pi * np.outer(t, freqs) + phases).sum(axis=1)
    return amplitude * x / np.sqrt(n_lines)


def _rk4_step(model) -> ca.Function:
    x = ca.SX.sym("x", model.n_states)
    u = ca.SX.sym("u", 3)                 # input at the start, middle and end of the step
    p = ca.SX.sym("p", len(model.param_names))
    h = ca.SX.sym("h")
    k1 = model.f(x, u[0], p)
    k2 = model.f(x + 0.5 * h * k1, u[1], p)
    k3 = model.f(x + 0.5 * h * k2, u[1], p)
    k4 = model.f(x + h * k3, u[2], p)
    return ca.Function("rk4", [x, u, p, h], [x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)])


def simulate_bench(*, vehicle: Vehicle | str | None = "bench_two_mass", duration: float = 8.0,
                   rate_hz: float = 1000.0, current_amplitude: float = 1.5,
                   band_hz: tuple[float, float] = (0.3, 60.0), Fc1: float = 0.0,
                   Fc2: float = 0.0, filtered_alpha: float | None = None,
                   speed_noise: float = 0.01, current_noise: float = 0.002,
                   values: dict[str, float] | None = None, seed: int = 0) -> BenchLog:
    """Simulate a bench log from the vehicle config's plant values.

    Parameters
    ----------
    vehicle
        A bench config (its plant values are the truth unless ``values`` overrides them).
    duration, rate_hz
        Length [s] and logging rate [Hz] (equidistant, as a bench's data acquisition).
    current_amplitude
        Peak of the multisine current [in the config's torque.unit, e.g. A].
    band_hz
        Lowest and highest multisine line [Hz].
    Fc1, Fc2
        Coulomb friction on the motor and the load side [N m] (0: none).
    filtered_alpha
        Time constant [s] of an extra motor-speed channel filtered by the bench,
        logged as ``motor_speed_filtered`` (the model's transmission sensor lag (3.6));
        None: no such channel.
    speed_noise, current_noise
        Standard deviations of white noise on the speeds [rad/s] and the current.
    values
        Model 1 parameter values replacing the config's (J1, J2, k, c, b1, b2).
    seed
        Seed of the phases and the noise.

    Returns
    -------
    BenchLog
        Columns ``time``, ``motor_speed``, ``load_speed``, ``motor_current``
        (and ``motor_speed_filtered``), the model and its true values.
    """
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    name = "model1" + ("+transmission_sensor_lag" if filtered_alpha else "") \
        + ("+coulomb_friction" if Fc1 or Fc2 else "")
    m = build_model(name, gear=1, vehicle=veh)
    truth = {**m.default_values(), **(values or {})}
    truth.update({"l": 0.0})
    if Fc1 or Fc2:
        truth.update(Fc1=float(Fc1), Fc2=float(Fc2))
    if filtered_alpha:
        truth["alpha"] = float(filtered_alpha)
    p = m.parameter_vector(truth)
    n = int(round(duration * rate_hz)) + 1
    h = 1.0 / (rate_hz * SUBSTEPS)
    t_fine = np.arange((n - 1) * SUBSTEPS * 2 + 1) * (h / 2.0)
    current = multisine(t_fine, current_amplitude, band_hz[0], band_hz[1], 40, seed)
    torque = current * veh.torque_scale
    u3 = np.stack([torque[0:-1:2], torque[1::2], torque[2::2]])   # (3, steps)
    step = _rk4_step(m).mapaccum(u3.shape[1])
    X = np.asarray(step(np.zeros(m.n_states), u3, p, h))            # (n_states, steps)
    X = np.hstack([np.zeros((m.n_states, 1)), X])[:, ::SUBSTEPS].T   # (n, n_states)
    Y = np.asarray(m.g.map(n)(X.T, p)).T
    rng = np.random.default_rng(seed + 1)
    t = np.arange(n) / rate_hz
    cols = {"time": t,
            "motor_speed": Y[:, 0] + speed_noise * rng.standard_normal(n),
            "load_speed": Y[:, 2] + speed_noise * rng.standard_normal(n),
            "motor_current": current[::2 * SUBSTEPS] + current_noise * rng.standard_normal(n)}
    if filtered_alpha:
        cols["motor_speed_filtered"] = Y[:, 1] + speed_noise * rng.standard_normal(n)
    truth = {k: float(v) for k, v in truth.items() if k in m.param_names}
    return BenchLog(pd.DataFrame(cols), m.name, truth,
                    {"duration": duration, "rate_hz": rate_hz, "seed": seed,
                     "current_amplitude": current_amplitude})
