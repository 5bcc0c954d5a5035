"""The speed sensors' timing in the workflow: estimated first, free where determined.

A cog-wheel reading is on average one cog interval old, 2 pi / (cogs |omega|):
at 2 rad/s wheel speed 30 ms for 100 cogs, 60 ms for 50. A vehicle config with
other cog counts than the logs' sensors leaves a timing error that looks like a
missing effect (a sensor lag, a softer shaft) and hides real ones. So before
the search (``sensors = "estimate"``, the default) the cogs of the three sensors
are estimated from the data (:func:`estimate_sensor_timing`) and reported, and
every model of the search carries the reading model (``cog_wheel_averaging``)
with the cogs that the data determine free (:func:`split_sensor_timing`; the
others held): each fit moves the data's timing with its own cogs
(:func:`driveline_id.estimate.fit`), so the search runs as it would with a config
that states the logs' sensors, and a candidate is judged by what it adds to a
model that may adjust the timing.

That matters for the transmission sensor filter (3.6): on the transmission
channel a cog delay and a first-order lag both delay the reading, and only the
speed dependence of the cog delay (1/omega) and the filter's attenuation tell
them apart. The timing is
therefore estimated with the start model plus the reading model *and* the
sensor filter (a gear-1 log with alpha = 0.1 s: alpha 0.103 +- 0.005 s and
46 +- 10 transmission cogs, true 0.10 s and 40), and a sensor lag counts as a
finding only if it improves a model whose cogs are free (on that log the lag
then cuts the gap by 17 %, p = 2e-8: the cogs took up the rest). A clean log
recorded with half the config's transmission cogs is not taken for a lag. The
estimated counts are reported beside the findings and compared with the
config's (:func:`driveline_id.sensors.sensor_timing`).
"""

from __future__ import annotations

from collections.abc import Sequence

from ..estimate import Dataset
from ..models import parse_model_name
from ..models.library import COG_PARAMETERS
from ..sensors import is_determined, sensor_timing
from ..vehicle import Vehicle
from .stages import RefitStart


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
                           ) -> tuple[dict[str, float], dict, RefitStart]:
    """The cogs per revolution of the speed sensors that the estimation parts imply, from
    a fit of :func:`start_model_for` ``(model_name, "estimate")``, the report of
    :func:`sensor_timing`, and that fit as a start for the search's refit of the same
    model (from the current model's fit a refit can stay where free cogs imitate the
    lag): its values, and its states for the fold fitted on the same parts."""
    sensor_model = start_model_for(model_name, "estimate")
    res = fit_model(sensor_model, est, vehicle, init, opts, ratios, fix,
                    max_iter=opts.max_iter_start, cog_passes=SENSOR_FIT_PASSES)
    cogs = {out: float(res.values[0][name]) for out, name in COG_PARAMETERS.items()}
    return cogs, sensor_timing(res, vehicle), RefitStart.of_fit(res)


#: passes of the data-preparation alternation in the sensor-timing fit
#: (:func:`driveline_id.estimate.fit`)
SENSOR_FIT_PASSES = 4


def split_sensor_timing(report: dict, cogs: dict[str, float], vehicle: Vehicle
                        ) -> tuple[dict[str, float], dict[str, float]]:
    """(held, free): the sensors whose delay the data do not determine
    (:func:`driveline_id.sensors.is_determined`: an engine flywheel at engine speeds, any
    sensor in the top gears), held at the config's count (the estimate where
    the config has none); and the others, whose cogs stay free in the search, starting
    from the config's counts. A count the data cannot determine would wander in every
    refit (in gear 14 a free transmission count tried to take up a 0.2 s sensor lag and
    the start model's fit did not converge); and the estimated values themselves are
    not carried into the search, because an effect the estimating model lacks can
    distort them (a 0.05 rad drive-shaft backlash made a 50-cog wheel sensor look like
    one of 21 cogs): each model of the search finds its own timing."""
    held, free = {}, {}
    for out, n in cogs.items():
        e = report.get(out, {})
        cfg = vehicle.sensor_cogs.get(out)
        (free if e and is_determined(e) else held)[out] = float(cfg) if cfg else float(n)
    return held, free
