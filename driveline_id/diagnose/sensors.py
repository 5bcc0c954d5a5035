"""The speed sensors' timing in the workflow: estimated first, then held.

A cog-wheel reading is on average one cog interval old, 2 pi / (cogs |omega|):
at 2 rad/s wheel speed 30 ms for 100 cogs, 60 ms for 50. A vehicle config with
other cog counts than the logs' sensors leaves a timing error that looks like a
missing effect (a sensor lag, a softer shaft) and hides real ones. So before
the search (``sensors = "estimate"``, the default) the cogs of the three sensors
are estimated from the data (:func:`estimate_sensor_timing`); where a count
disagrees with the config's, the search runs on data prepared with the
estimate, as it would with a config that states the logs' sensors, and where it
agrees, with the config's count (more precise than an estimate from a short
log).

The estimate uses the start model with the reading model
(``cog_wheel_averaging``) *and* the transmission sensor filter (3.6): on the
transmission channel a cog delay and a first-order lag both delay the reading,
and over a narrow speed range a cog count alone would take up most of a sensor
lag (a gear-1 log with alpha = 0.1 s: the lag then cut the gap by 17 % instead
of 85 %). Only the speed dependence of the cog delay (1/omega) tells the two
apart, and the fit with both separates them (alpha 0.103 +- 0.005 s, 46 +- 10
transmission cogs, true 0.10 s and 40). The estimated counts are reported beside
the findings and compared with the config's: they disagree when the reciprocal
counts (the delay per unit of 1/speed) differ by more than ``DISAGREE_Z``
standard deviations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..estimate import Dataset, FitResult
from ..models import parse_model_name
from ..models.library import COG_PARAMETERS
from ..vehicle import Vehicle

#: estimated and configured cogs disagree beyond this many standard deviations
DISAGREE_Z = 3.0


def start_model_for(model_name: str, sensors: str) -> str:
    """The model the sensors' cogs are estimated with: ``model_name`` with the
    transmission sensor filter and the cog-wheel reading model (module docstring);
    ``model_name`` itself when the config's timing is used (``sensors == "config"``)."""
    if sensors not in ("estimate", "config"):
        raise ValueError(f"sensors must be 'estimate' or 'config', not {sensors!r}")
    mn = parse_model_name(model_name)
    if sensors == "config":
        return mn.canonical
    extra = [e for e in ("transmission_sensor_lag", "cog_wheel_averaging")
             if e not in mn.effects]
    return parse_model_name("+".join([model_name, *extra])).canonical


def estimate_sensor_timing(est: Sequence[Dataset], model_name: str, vehicle: Vehicle,
                           fit_model, init: dict | None, opts, ratios, fix: dict
                           ) -> tuple[dict[str, float], dict]:
    """The cogs per revolution of the speed sensors to prepare the data with, and the
    report of :func:`sensor_timing`: from a fit of :func:`start_model_for`
    ``(model_name, "estimate")`` on the estimation parts, each sensor's estimated
    count where it disagrees with the config's (or the config has none), else the
    config's (an estimate from a short log is less precise than a config that is
    right)."""
    sensor_model = start_model_for(model_name, "estimate")
    res = fit_model(sensor_model, est, vehicle, init, opts, ratios, fix,
                    max_iter=opts.max_iter_start)
    report = sensor_timing(res, vehicle)
    cogs = {}
    for out, e in report.items():
        keep = e.get("config_cogs") and not e.get("disagrees_with_config")
        cogs[out] = float(e["config_cogs"]) if keep else float(e["estimated_cogs_exact"])
        e["used_cogs"] = round(cogs[out], 2)
        e.pop("estimated_cogs_exact")
    return cogs, report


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
        entry = {"estimated_cogs": round(n, 2), "estimated_cogs_exact": n,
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
                   + (" - DISAGREES, the estimate is used" if e.get("disagrees_with_config")
                      else ", agrees, the config's count is used"))
        lines.append(f"{signal.replace('_', ' ')} sensor: {e['estimated_cogs']:.4g}{sd} cogs "
                     f"per revolution, reading delay {e['delay_ms']:.3g} ms at "
                     f"{e['median_speed_rad_s']:.3g} rad/s{cmp}")
    return lines
