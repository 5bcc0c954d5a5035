"""Which effects ``diagnose`` tests, and how long it may take, for a plant and its logs.

Candidate rule
    Every effect of the model library, except

    * ``coulomb_friction``, unless the plant is no truck (``kind: bench``) or a
      log's speeds cross zero (some speed both above +0.5 and below -0.5 rad/s,
      :data:`CROSSING_SPEED`): a Coulomb friction is told from viscous friction
      only by the sign change of the speed, and a truck driving forwards never
      shows one, so the truck's candidate set and timing stay those of the thesis
      workflow;
    * effects whose quantities the config does not have (a bench has no clutch,
      propeller shaft, final drive or air drag): the model library refuses them
      with the quantity named (:func:`driveline_id.models.library.check_needed`),
      and :func:`unavailable` reports that reason;
    * ``cog_wheel_averaging`` for a plant that is no truck and whose config states
      no cog-wheel sensor (``sensors:``): encoders and resolvers have no cog delay;
    * ``transmission_sensor_lag`` for a plant that is no truck whose logs have no
      shaft-input speed (the lag would filter a speed nobody measured).

Windows
    The residual windows of the test are 2 s for trucks (several drive-shaft
    periods of every gear). A bench's logs are shorter and its resonances faster:
    its windows are at most an eighth of the shortest part (:data:`MIN_WINDOWS`
    windows per part, twice the four the test needs).

Time budget
    The default limits (120 s per candidate, 480 s for the search) were measured
    on truck logs of up to 60 s at 100 Hz (6000 grid samples). A refit's time
    grows about linearly with the grid samples (notes in the estimator), so for
    longer or faster logs both scale by the estimation samples over
    :data:`REFERENCE_SAMPLES` (never below 1: a truck log keeps its limits).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..errors import ModelError
from ..models import EFFECTS, build_model
from ..vehicle import Vehicle
from .options import DiagnoseOptions

#: a speed crosses zero when it is above +this and below -this somewhere [rad/s]
CROSSING_SPEED = 0.5
#: grid samples of the logs the default time limits were measured on
REFERENCE_SAMPLES = 6000
#: windows per part of a bench's logs at least
MIN_WINDOWS = 8
#: effects tested only for a plant that is no truck or for speeds that cross zero
ZERO_CROSSING_EFFECTS = ("coulomb_friction",)


def speeds_cross_zero(datasets: Sequence) -> bool:
    """Whether some speed of some dataset (``.y`` (N, 3) [rad/s]) changes sign."""
    for d in datasets:
        y = np.asarray(d.y, dtype=float)
        with np.errstate(invalid="ignore"):
            up = np.nanmax(y, axis=0) > CROSSING_SPEED
            down = np.nanmin(y, axis=0) < -CROSSING_SPEED
        if np.any(up & down):
            return True
    return False


def _has_shaft_input_speed(datasets: Sequence) -> bool:
    return any(np.isfinite(np.asarray(d.y, dtype=float)[:, 1]).any() for d in datasets)


def unavailable(effect: str, model_name: str, vehicle: Vehicle, gear: int) -> str | None:
    """Why ``model_name + effect`` cannot be built for ``vehicle`` (None: it can)."""
    from .warmstart import extended_name

    name = extended_name(model_name, effect)
    if name is None:
        return None
    try:
        build_model(name, gear=gear, vehicle=vehicle)
    except ModelError as exc:
        return str(exc)
    return None


def default_candidates(vehicle: Vehicle, datasets: Sequence, model_name: str,
                       gear: int) -> tuple[tuple[str, ...], dict[str, str]]:
    """The effects to test by the module's rule, and those left out with the reason."""
    zero = not vehicle.is_truck or speeds_cross_zero(datasets)
    out, left = [], {}
    for e in EFFECTS:
        if e in ZERO_CROSSING_EFFECTS and not zero:
            continue
        if e == "transmission_sensor_lag" and not vehicle.is_truck and \
                not _has_shaft_input_speed(datasets):
            left[e] = "no log has the shaft-input speed the sensor lag would act on"
            continue
        if e == "cog_wheel_averaging" and not vehicle.is_truck and not vehicle.sensor_cogs:
            left[e] = "the config states no cog-wheel sensor (sensors:): no cog delay to model"
            continue
        why = unavailable(e, model_name, vehicle, gear)
        if why:
            left[e] = why
            continue
        out.append(e)
    return tuple(out), left


def scaled_limit(seconds: float, samples: int) -> float:
    """A default time limit [s] scaled by the estimation grid ``samples`` (module doc)."""
    if not seconds:
        return seconds
    return float(seconds) * max(1.0, samples / REFERENCE_SAMPLES)


def plant_window(window_s: float, datasets: Sequence) -> float:
    """Residual window [s] for a plant that is no truck: at most the shortest part
    (``.t`` [s]) over :data:`MIN_WINDOWS` (module doc)."""
    shortest = min(float(d.t[-1] - d.t[0]) for d in datasets)
    return min(window_s, shortest / MIN_WINDOWS)


def _say(opts: DiagnoseOptions, msg: str) -> None:
    if opts.progress is not None:
        opts.progress(msg)


def plant_options(opts: DiagnoseOptions, est: Sequence, val: Sequence, start_model: str,
                  vehicle: Vehicle) -> DiagnoseOptions:
    """``opts`` with the candidates by this module's rule (when none are given) and, for
    a plant that is no truck, the time limits scaled with the estimation grid samples
    and the residual windows cut to the logs (module docstring).

    Parameters
    ----------
    opts
        The options as given; ``candidates`` None asks for the rule.
    est, val
        Estimation and validation parts (``.t`` [s], ``.y`` (N, 3) [rad/s]).
    start_model
        The model the search starts from.
    vehicle
        The plant config.
    """
    if opts.candidates is None:
        cands, left = default_candidates(vehicle, (*est, *val), start_model, est[0].gear)
        opts = replace(opts, candidates=cands)
        for e, why in left.items():
            _say(opts, f"not a candidate: {e}: {why}")
    if opts.scale_time and not vehicle.is_truck:
        n = max(len(d.t) for d in est)
        opts = replace(opts, candidate_time_s=scaled_limit(opts.candidate_time_s, n),
                       time_budget_s=scaled_limit(opts.time_budget_s, n))
    if not vehicle.is_truck:
        opts = replace(opts, window_s=plant_window(opts.window_s, (*est, *val)))
    return opts
