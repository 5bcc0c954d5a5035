"""The speed sensors' timing a fit found, against the vehicle config's.

A model with the reading model ``cog_wheel_averaging`` estimates the cogs per
revolution of each speed sensor (:mod:`driveline_id.models.components`). The
report here compares them with the vehicle config's counts: they *disagree*
when the reciprocal counts (the reading delay per unit of 1/speed, which is
what the data determine) differ by more than ``DISAGREE_Z`` (3) standard
deviations. A sensor whose delay is too short to matter at the log's speeds
(an engine flywheel at 120 rad/s: under a millisecond for any count above 50)
comes out with a large standard deviation and agrees with anything.
"""

from __future__ import annotations

import math

import numpy as np

from .estimate import FitResult
from .models.library import COG_PARAMETERS
from .vehicle import Vehicle

#: estimated and configured cogs disagree beyond this many standard deviations
DISAGREE_Z = 3.0


def sensor_timing(fit: FitResult, vehicle: Vehicle) -> dict:
    """Per speed sensor: the cogs a fit with the cog-wheel reading model found (with
    std), the config's, the mean reading delay each implies at the fitted data's median
    speed, and whether they disagree; empty if the model has no reading model."""
    if not fit.models[0].has_cog_sensors:
        return {}
    out = {}
    for c, (signal, name) in enumerate(COG_PARAMETERS.items()):
        n = float(fit.values[0][name])
        sd = float(fit.std[0].get(name, math.nan))
        cfg = vehicle.sensor_cogs.get(signal)
        speed = float(np.median(np.abs(fit.datasets[0].y[:, c])))
        entry = {"estimated_cogs": round(n, 2),
                 "std": round(sd, 2) if math.isfinite(sd) else None, "config_cogs": cfg,
                 "median_speed_rad_s": round(speed, 3),
                 "delay_ms": round(1e3 * 2 * math.pi / (n * max(speed, 1e-6)), 3)}
        if cfg:
            entry["config_delay_ms"] = round(1e3 * 2 * math.pi / (cfg * max(speed, 1e-6)), 3)
            sd_inv = sd / (n * n) if math.isfinite(sd) and n > 0 else math.inf
            z = abs(1.0 / n - 1.0 / cfg) / sd_inv if sd_inv > 0 else math.inf
            entry["disagrees_with_config"] = bool(math.isfinite(z) and z > DISAGREE_Z)
        out[signal] = entry
    return out


def sensor_lines(sensors: dict) -> list[str]:
    """The sensor timing in words, one line per sensor."""
    lines = []
    for signal, e in sensors.items():
        sd = f" +- {e['std']:.3g}" if e.get("std") is not None else ""
        cfg = e.get("config_cogs")
        cmp = ""
        if cfg:
            cmp = (f"; config {cfg} ({e['config_delay_ms']:.3g} ms)"
                   + (" - DISAGREES" if e.get("disagrees_with_config") else ", agrees"))
        lines.append(f"{signal.replace('_', ' ')} sensor: {e['estimated_cogs']:.4g}{sd} cogs "
                     f"per revolution, reading delay {e['delay_ms']:.3g} ms at "
                     f"{e['median_speed_rad_s']:.3g} rad/s{cmp}")
    return lines
