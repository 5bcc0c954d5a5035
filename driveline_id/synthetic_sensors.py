"""Simulated cog-wheel speed sensors and the logger of a synthetic drive.

An inductive sensor on a cog wheel reports the mean speed over the last complete
cog interval (thesis section 3.2); the logger samples at non-equidistant instants
on a 1 ms clock and writes rounded values. :mod:`driveline_id.synthetic` (sections
Sensors and Logger) describes the simulation in full.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.signal import lfilter

from .errors import InputError

if TYPE_CHECKING:
    from .synthetic import DriveSpec

#: resolution of the written values: time [s], speeds [rad/s], torques [Nm]
TIME_DECIMALS, SPEED_DECIMALS, TORQUE_DECIMALS = 3, 4, 2


@dataclass
class SensorSpec:
    """An inductive cog-wheel speed sensor and its logging channel.

    Attributes
    ----------
    cogs
        Cogs per revolution of the cog wheel.
    noise_std
        Standard deviation of the additive Gaussian noise [rad/s].
    quantum
        Resolution of the logged value [rad/s]; 0 for none.
    """

    cogs: int
    noise_std: float = 0.0
    quantum: float = 0.0


def _engine_sensor() -> SensorSpec:
    return SensorSpec(cogs=120, noise_std=0.3, quantum=0.01)


def _transmission_sensor() -> SensorSpec:
    return SensorSpec(cogs=40, noise_std=0.04, quantum=0.01)


def _wheel_sensor() -> SensorSpec:
    return SensorSpec(cogs=100, noise_std=0.005, quantum=0.001)


# --------------------------------------------------------------------------------------
# cog-wheel sensor
# --------------------------------------------------------------------------------------
def shaft_angle(t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Shaft angle [rad] on the grid ``t`` [s]: trapezoidal integral of ``omega`` [rad/s].

    The angle is 0 at ``t[0]``.
    """
    t = np.asarray(t, dtype=float)
    omega = np.asarray(omega, dtype=float)
    inc = 0.5 * np.diff(t) * (omega[:-1] + omega[1:])
    return np.concatenate(([0.0], np.cumsum(inc)))


def cog_passage_times(t: np.ndarray, omega: np.ndarray, cogs: int,
                      phase: float = 0.0) -> np.ndarray:
    """Times [s] at which the cogs of a cog wheel pass the sensor.

    Parameters
    ----------
    t
        Time grid [s], increasing.
    omega
        Shaft speed on the grid [rad/s], positive.
    cogs
        Cogs per revolution.
    phase
        Angle of the first cog [rad] relative to the shaft angle at ``t[0]``.

    The angle between grid points is the cubic Hermite polynomial through the
    angles (:func:`shaft_angle`) and speeds at the grid points; the passages
    ``theta = phase + n 2 pi / cogs`` are located with ``np.searchsorted`` and
    refined by Newton steps, all cogs at once.
    """
    t = np.asarray(t, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if np.min(omega) <= 0.0:
        raise InputError("cog sensor: the shaft speed must stay positive")
    theta = shaft_angle(t, omega)
    pitch = 2.0 * math.pi / cogs
    n0 = math.ceil((theta[0] - phase) / pitch)
    n1 = math.floor((theta[-1] - phase) / pitch)
    if n1 < n0:
        return np.empty(0)
    levels = phase + pitch * np.arange(n0, n1 + 1)
    seg = np.clip(np.searchsorted(theta, levels, side="right") - 1, 0, len(t) - 2)
    h = t[seg + 1] - t[seg]
    a0, a1 = theta[seg], theta[seg + 1]
    d0, d1 = h * omega[seg], h * omega[seg + 1]
    s = np.clip((levels - a0) / (a1 - a0), 0.0, 1.0)
    for _ in range(6):
        s2, s3 = s * s, s * s * s
        val = ((2 * s3 - 3 * s2 + 1) * a0 + (s3 - 2 * s2 + s) * d0
               + (-2 * s3 + 3 * s2) * a1 + (s3 - s2) * d1) - levels
        der = ((6 * s2 - 6 * s) * a0 + (3 * s2 - 4 * s + 1) * d0
               + (-6 * s2 + 6 * s) * a1 + (3 * s2 - 2 * s) * d1)
        s = np.clip(s - val / der, 0.0, 1.0)
    return t[seg] + s * h


def cog_speed(t: np.ndarray, omega: np.ndarray, cogs: int, t_query: np.ndarray,
              phase: float = 0.0) -> np.ndarray:
    """Speed [rad/s] an inductive cog-wheel sensor reports at the instants ``t_query``.

    The mean speed over the last complete cog interval before each instant,
    ``(2 pi / cogs) / (T_n - T_{n-1})`` with T_n the last passage at or before
    the instant (:func:`cog_passage_times`); NaN where fewer than two cogs have
    passed yet. Exact for a constant speed; for a ramp it is the true speed at
    the middle of the last cog interval.
    """
    passages = cog_passage_times(t, omega, cogs, phase)
    tq = np.asarray(t_query, dtype=float)
    idx = np.searchsorted(passages, tq, side="right") - 1
    ok = idx >= 1
    out = np.full(tq.shape, np.nan)
    k = idx[ok]
    out[ok] = (2.0 * math.pi / cogs) / (passages[k] - passages[k - 1])
    return out


def first_order_filter(c: np.ndarray, h: float, alpha: float, y0: float) -> np.ndarray:
    """1 / (1 + alpha s) applied to a signal held over each step of a uniform grid.

    ``y_{n+1} = a y_n + (1 - a) c_n`` with ``a = exp(-h / alpha)``, ``y_0 = y0``;
    ``h`` and ``alpha`` in s.
    """
    c = np.asarray(c, dtype=float)
    a = math.exp(-h / alpha)
    if len(c) < 2:
        return np.full(len(c), float(y0))
    rest, _ = lfilter([1.0 - a], [1.0, -a], c[:-1], zi=[a * y0])
    return np.concatenate(([y0], rest))


def _measure(model_t: np.ndarray, omega: np.ndarray, cogs: int, phase: float,
             t_query: np.ndarray, h: float) -> np.ndarray:
    """Cog measurement with a stationary pre-history before t = 0."""
    pitch = 2.0 * math.pi / cogs
    n_pre = int(math.ceil(max(1.0, 3.0 * pitch / omega[0]) / h))
    t_ext = np.concatenate((model_t[0] - h * np.arange(n_pre, 0, -1), model_t))
    w_ext = np.concatenate((np.full(n_pre, omega[0]), omega))
    return cog_speed(t_ext, w_ext, cogs, t_query, phase)


# --------------------------------------------------------------------------------------
# logger
# --------------------------------------------------------------------------------------
def _log_times(spec: DriveSpec, rng: np.random.Generator) -> np.ndarray:
    """Logging instants [s] from 0 to at most ``spec.duration``, whole-millisecond intervals."""
    lo = math.ceil(round(1000 * spec.log_interval[0], 9))
    hi = math.floor(round(1000 * spec.log_interval[1], 9))
    n = int(spec.duration * 1000 / lo) + 2
    ms = np.concatenate(([0], np.cumsum(rng.integers(lo, hi + 1, size=n))))
    ms = ms[ms <= round(spec.duration * 1000)]
    return ms / 1000.0


def _logged(x: np.ndarray, sensor: SensorSpec, rng: np.random.Generator) -> np.ndarray:
    """A sensor's readings [rad/s] with its Gaussian noise and quantum, as written."""
    y = x + rng.normal(0.0, 1.0, size=x.shape) * sensor.noise_std
    if sensor.quantum > 0:
        y = np.round(y / sensor.quantum) * sensor.quantum
    return np.round(y, SPEED_DECIMALS)
