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
from .rates import TRUCK_FILTER_HZ, TRUCK_RATE_HZ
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
        given = _std_given(fit, name, "alpha", sd)
        if given is not None:
            entry["std_given_lag"] = round(given, 2)
        if cfg:
            entry["config_delay_ms"] = round(1e3 * 2 * math.pi / (cfg * max(speed, 1e-6)), 3)
            sd_inv = sd / (n * n) if math.isfinite(sd) and n > 0 else math.inf
            z = abs(1.0 / n - 1.0 / cfg) / sd_inv if sd_inv > 0 else math.inf
            entry["disagrees_with_config"] = bool(math.isfinite(z) and z > DISAGREE_Z)
        out[signal] = entry
    return out


def _std_given(fit: FitResult, name: str, other: str, sd: float) -> float | None:
    """The std of parameter ``name`` were ``other`` known (linearised: sd sqrt(1 -
    rho^2)), or None if either is not free."""
    if name not in fit.free_names or other not in fit.free_names or not math.isfinite(sd):
        return None
    rho = float(fit.correlation[fit.free_names.index(name), fit.free_names.index(other)])
    return sd * math.sqrt(max(0.0, 1.0 - rho * rho))


def is_determined(entry: dict) -> bool:
    """Whether the data determine a sensor's reading delay: the std of the reciprocal
    count (the delay per unit of 1/speed, linearised: std / cogs^2) below the config's
    reciprocal count (the estimate's where the config has none), i.e. the data tell the
    delay from zero and from twice the config's. The transmission sensor's cog delay
    and the sensor lag (3.6) both delay its reading and trade off in a fit that has
    both (a clean log's 20-cog sensor came out at the bound, 1e5 cogs, with a lag of
    46 ms instead): the delay is judged with the lag known (``std_given_lag``), as a
    model without the lag sees it."""
    sd = entry.get("std_given_lag", entry.get("std"))
    n = entry["estimated_cogs"]
    if sd is None or not n > 0:
        return False
    ref = entry.get("config_cogs") or n
    return sd / (n * n) < 1.0 / ref


def sensor_lines(sensors: dict) -> list[str]:
    """The sensor timing in words, one line per sensor."""
    if "error" in sensors:
        return [str(sensors["error"])]
    lines = []
    for signal, e in sensors.items():
        if not isinstance(e, dict):
            lines.append(str(e))
            continue
        if not math.isfinite(e.get("median_speed_rad_s", math.nan)):
            lines.append(f"{signal.replace('_', ' ')} sensor: not in the log")
            continue
        if not is_determined(e):
            cfg = e.get("config_cogs")
            lines.append(f"{signal.replace('_', ' ')} sensor: not determined by these data "
                         f"(its reading delay is too short to matter at "
                         f"{e['median_speed_rad_s']:.3g} rad/s"
                         + (f"; config {cfg}, {e['config_delay_ms']:.3g} ms)" if cfg else ")"))
            continue
        cfg = e.get("config_cogs")
        cmp = ""
        if cfg:
            cmp = (f"; config {cfg} ({e['config_delay_ms']:.3g} ms)"
                   + (" - DISAGREES" if e.get("disagrees_with_config") else ", agrees"))
        name = signal.replace("_", " ")
        n, w = e["estimated_cogs"], e["median_speed_rad_s"]
        if e.get("std") is not None and e["std"] > n:
            # a count known to no digit: its delay is what the data tell
            d_sd = [1e3 * 2 * math.pi / max(w, 1e-6) * e[k] / (n * n)
                    for k in ("std", "std_given_lag") if e.get(k) is not None]
            known = f" ({d_sd[1]:.3g} ms with the sensor lag known)" if len(d_sd) > 1 else ""
            lines.append(f"{name} sensor: reading delay {e['delay_ms']:.3g} +- {d_sd[0]:.3g} "
                         f"ms{known} at {w:.3g} rad/s ({n:.3g} cogs per revolution){cmp}")
            continue
        sd = f" +- {e['std']:.3g}" if e.get("std") is not None else ""
        lines.append(f"{name} sensor: {n:.4g}{sd} cogs per revolution, reading delay "
                     f"{e['delay_ms']:.3g} ms at {w:.3g} rad/s{cmp}")
    return lines


#: longest stretch of a log the sensor check of ``drvid inspect`` fits [s]
CHECK_SECONDS = 40.0
#: the check's solver limits: it is a look before the fit, not the fit
CHECK_MAX_ITER = 60
CHECK_MAX_SECONDS = 10.0
#: the model the check fits: Model 1 with the sensor filter and the reading model
CHECK_MODEL = "model1+transmission_sensor_lag+cog_wheel_averaging"


def check_sensor_timing(log, vehicle: Vehicle, rate_hz: float = TRUCK_RATE_HZ,
                        filter_hz: float | None = TRUCK_FILTER_HZ,
                        time_limit_s: float = CHECK_MAX_SECONDS) -> dict:
    """The cogs per revolution a log's speed readings imply, against the config's.

    Fits :data:`CHECK_MODEL` to the first ``CHECK_SECONDS`` of the log (data prepared
    with the config's counts, the fit moving them on) and returns the report of
    :func:`sensor_timing`, or ``{"error": message}`` if the fit fails or takes longer
    than ``time_limit_s`` (it runs in a child process that is stopped then: on a log
    the model cannot follow, one solver iteration can take seconds).
    """
    import multiprocessing

    if "fork" not in multiprocessing.get_all_start_methods():
        return _check_sensor_timing(log, vehicle, rate_hz, filter_hz)
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_check_in_child, args=(send, log, vehicle, rate_hz, filter_hz),
                       daemon=True)
    proc.start()
    send.close()
    try:
        if receive.poll(time_limit_s):
            return receive.recv()
        return {"error": f"the sensor timing could not be estimated within "
                         f"{time_limit_s:g} s (the model does not follow this log)"}
    except EOFError:
        return {"error": "the sensor timing could not be estimated (the check stopped)"}
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        receive.close()


def _check_in_child(send, log, vehicle, rate_hz, filter_hz) -> None:
    try:
        send.send(_check_sensor_timing(log, vehicle, rate_hz, filter_hz))
    finally:
        send.close()


def _check_sensor_timing(log, vehicle: Vehicle, rate_hz: float, filter_hz: float | None
                         ) -> dict:
    import contextlib
    import io

    from .errors import DrvidError
    from .estimate import Dataset, FitOptions, fit
    from .preprocess import preprocess

    prep = preprocess(log, rate_hz=rate_hz, filter_hz=filter_hz,
                      cogs=dict(vehicle.sensor_cogs) or None)
    part = prep.part(float(prep.t[0]), float(prep.t[0]) + CHECK_SECONDS)
    opts = FitOptions(max_iter=CHECK_MAX_ITER, cog_passes=2)
    try:
        # the solver's warnings on a log it cannot follow are not the user's business
        # here: the check says that it failed
        with contextlib.redirect_stdout(io.StringIO()), \
                contextlib.redirect_stderr(io.StringIO()):
            res = fit(CHECK_MODEL, [Dataset.from_prepared(part)], vehicle=vehicle,
                      options=opts)
    except (DrvidError, RuntimeError) as exc:
        reason = str(exc).split(";")[0]
        return {"error": f"the sensor timing could not be estimated ({reason})"}
    return sensor_timing(res, vehicle)
