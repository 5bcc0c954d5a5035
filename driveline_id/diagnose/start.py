"""The start of the search: the speed sensors' timing, then the start model's fit.

With ``sensors = "estimate"`` the cogs are estimated first (:mod:`.sensors`) and,
where the data determine them, left free in every model of the search
(``cog_wheel_averaging``); the start model is then fitted and validated both ways
(:mod:`.stages`). A start model that does not converge is fitted again with the
flat Model 1 inertia held (:data:`FLAT_PARAMETER`), or with the estimated timing
held when the cogs free made it fail.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from ..errors import DrvidError
from ..estimate import Dataset
from ..models import DrivelineModel, parse_model_name
from ..models.library import COG_PARAMETERS, SENSOR_EFFECTS
from ..sensors import sensor_lines
from ..vehicle import Vehicle
from .options import DiagnoseOptions, say
from .sensors import estimate_sensor_timing, split_sensor_timing, start_model_for
from .stages import RefitStart, Stage, check_interrupt, fit_stage, fit_start_model
from .warmstart import physical_name


@dataclass
class StartPoint:
    """What the search starts from; the sensors' estimate and the start fit update it."""

    #: the start model (the reading model added when the cogs are left free)
    model_name: str
    #: estimation and validation parts (prepared again if the estimated timing is held)
    est: Sequence[Dataset]
    val: Sequence[Dataset]
    #: parameters held throughout: name -> value
    fix: dict
    opts: DiagnoseOptions
    #: the sensors' timing report (:func:`driveline_id.sensors.sensor_timing`)
    sensors: dict = field(default_factory=dict)
    #: the sensor-timing fit as a start for the sensor lag's refit
    sensor_start: RefitStart | None = None
    #: parameters held because a fit did not converge with them free
    held: dict = field(default_factory=dict)
    #: the estimated cogs per revolution per speed (None: not estimated)
    cogs: dict | None = None


def search_fix(fix: dict | None, m0: DrivelineModel) -> dict[str, float]:
    """The held values that apply to the start model: its own parameters, not those it
    holds anyway, nor the load l (fitted per log)."""
    default_fixed = {sp.name for sp in m0.parameters if sp.fixed_by_default}
    return {k: float(v) for k, v in (fix or {}).items() if k in m0.param_names
            and k not in default_fixed and k != "l"}


def estimate_timing(sp: StartPoint, m0: DrivelineModel, vehicle: Vehicle, init: dict | None,
                    ratios) -> None:
    """Estimate the sensors' cogs and, where the data determine them, free them in every
    model of the search (the others held); a failed estimate leaves the config's cogs."""
    opts = sp.opts
    say(opts, f"estimating the speed sensors' timing with "
              f"{start_model_for(sp.model_name, 'estimate')} ...")
    try:
        (cogs, sensors, sensor_start), held = _flat_parameter_held_if_needed(
            lambda fx: estimate_sensor_timing(sp.est, sp.model_name, vehicle, fit_start_model, init,
                                              opts, ratios, fx), m0, sp.fix, init, opts)
        sp.cogs, sp.sensors, sp.sensor_start, sp.held = cogs, sensors, sensor_start, held
        sp.fix = {**sp.fix, **{k: v["value"] for k, v in held.items()}}
    except DrvidError as exc:
        # the search can still run with the config's timing; the account says so
        sp.sensors = {"error": f"the sensors' timing could not be estimated ({exc}); the "
                               f"vehicle config's cogs are used"}
        say(opts, "  " + sp.sensors["error"])
        return
    for line in sensor_lines(sp.sensors):
        say(opts, "  " + line)
    held_cogs, free = split_sensor_timing(sp.sensors, sp.cogs, vehicle)
    sp.opts = replace(opts, candidates=tuple(e for e in opts.candidates
                                             if e not in SENSOR_EFFECTS))
    if free:
        # every model reads through cog-wheel sensors: the cogs the data determine
        # free (from the config's counts, each fit moving the data's timing with
        # them), the others held
        sp.model_name = parse_model_name(sp.model_name + "+cog_wheel_averaging").canonical
        sp.fix = {**sp.fix, **{COG_PARAMETERS[o]: n for o, n in held_cogs.items()}}


def fit_start(sp: StartPoint, m0: DrivelineModel, vehicle: Vehicle, init: dict | None,
              ratios, pool=None) -> Stage:
    """The start model fitted and validated both ways (the two folds at once in the
    worker processes of ``pool`` if given); if the cogs free made it fail, the data
    prepared with the estimated timing and the model without the reading model fitted
    instead."""
    opts = sp.opts
    say(opts, f"fitting the start model {sp.model_name} ...")
    try:
        current, more = _flat_parameter_held_if_needed(
            lambda fx: fit_stage(sp.model_name, sp.est, sp.val, vehicle, init, opts, ratios,
                                 fx, max_iter=opts.max_iter_start, pool=pool), m0, sp.fix,
            init, opts)
        sp.held = {**sp.held, **more}
        sp.fix = {**sp.fix, **{k: v["value"] for k, v in more.items()}}
    except DrvidError as exc:
        # no estimate to hold: the reading model was the caller's, not the estimate's
        if "cog_wheel_averaging" not in parse_model_name(sp.model_name).effects \
                or sp.cogs is None:
            raise
        check_interrupt()
        current = _fit_with_timing_held(sp, exc, vehicle, init, ratios, pool)
    say(opts, f"  {sp.model_name}: validation gap {current.gap:.4g} per sample "
              f"({current.wall_s:.1f} s)")
    if sp.sensor_start is not None:
        # the sensor-timing fit is a fit of the start model with the sensor lag
        current.starts["transmission_sensor_lag"] = sp.sensor_start
    return current


def _fit_with_timing_held(sp: StartPoint, exc: Exception, vehicle: Vehicle,
                          init: dict | None, ratios, pool=None) -> Stage:
    """The cogs free made the start model's fit fail: the data prepared with the
    estimated timing, which the search then holds."""
    plain = physical_name(sp.model_name)
    say(sp.opts, f"  {sp.model_name} did not converge ({exc}); the sensors' estimated "
                 f"timing is held")
    sp.sensors = {**sp.sensors, "note": f"the cogs were held at the estimate: {sp.model_name} "
                                        f"did not converge with them free"}
    sp.est = [d.reshifted(sp.cogs) for d in sp.est]
    sp.val = [d.reshifted(sp.cogs) for d in sp.val]
    sp.model_name = plain
    return fit_stage(sp.model_name, sp.est, sp.val, vehicle, init, sp.opts, ratios, sp.fix,
                     max_iter=sp.opts.max_iter_start, pool=pool)


#: held when the start model does not converge with it free: in the top gears the
#: engine-side inertia seen at the wheel, J1 i^2, is a percent of J2; the data barely
#: determine it, and a model that misses an effect wanders along it (with b1 and k)
#: without meeting the continuity constraints
FLAT_PARAMETER = "J1"


def _flat_parameter_held_if_needed(run, m0, fix: dict, init: dict | None,
                                   opts: DiagnoseOptions) -> tuple[object, dict]:
    """``run(fix)``; if it does not converge, again with :data:`FLAT_PARAMETER` held at its
    start value. Returns the result and what was held (name -> value and reason)."""
    try:
        return run(fix), {}
    except DrvidError as exc:
        check_interrupt()
        name = FLAT_PARAMETER
        # a fit stopped by a limit (time, iterations) is not retried
        if m0.base != "model1" or name in fix or "estimation stopped:" in str(exc):
            raise
        value = float((init or {}).get(name, m0.default_values()[name]))
        ratio = m0.i_t * m0.i_f
        share = value * ratio ** 2 / max(float(m0.default_values().get("J2", 0.0)), 1e-12)
        reason = (f"{name} is held at {value:g} {m0.spec(name).unit} through the search: "
                  f"seen at the wheel it is {100 * share:.2g} % of the vehicle's inertia J2 "
                  f"(J1 i^2, i = {ratio:.3g}), too little for these data to determine")
        cause = f"the fit did not converge with {name} free ({exc})"
        say(opts, f"  {cause}; {reason}")
        out = run({**fix, name: value})
        return out, {name: {"value": value, "unit": m0.spec(name).unit, "reason": reason,
                            "cause": cause}}
