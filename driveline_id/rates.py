"""The grid rate and the low-pass cutoff a log is prepared with, when not given.

Truck logs keep the thesis's choice, a 100 Hz grid and a 6 Hz zero-phase filter
(section 3.3: the logging intervals are 0.05-0.11 s and the drive-shaft resonances
of gears 1-14 lie below 6 Hz). Any other plant (a ``kind: bench`` config) is
prepared from its data:

* grid rate: the reciprocal of the median logging interval, to 3 significant
  digits (resampling equidistant data onto their own rate keeps every sample;
  a coarser grid would throw information away, a finer one adds none);
* cutoff: :data:`RESONANCE_FACTOR` (5) times the plant's highest resonance, so
  that the filter's phase and gain (zero-phase: none; gain 0.99 at a fifth of
  the cutoff for the 4th-order Butterworth applied twice) leave the resonance
  untouched, but at most :data:`NYQUIST_SHARE` (0.8) of the grid's Nyquist
  frequency, where the filter still removes the noise near Nyquist.

The residual tests of ``validate`` (at the logging instants) look at lags up to
25 readings for a truck log (2.5 s at the thesis's 10 Hz, several drive-shaft
periods). At a bench's kHz rates 25 readings are a few milliseconds, so there the
lags span :data:`RESIDUAL_PERIODS` (10) periods of the shaft resonance, at least 25
and at most 1000 readings (:func:`residual_lags`).

The highest resonance is the shaft mode of Model 1 with the config's starting
values, f = sqrt(k (1/(J1 i^2) + 1/J2)) / (2 pi) ((2.25)-(2.26) linearised).
"""

from __future__ import annotations

import math

import numpy as np

from .vehicle import Vehicle

#: the thesis's grid rate and filter cutoff for truck logs [Hz]
TRUCK_RATE_HZ = 100.0
TRUCK_FILTER_HZ = 6.0
#: cutoff over the plant's highest resonance
RESONANCE_FACTOR = 5.0
#: highest cutoff as a share of the grid's Nyquist frequency
NYQUIST_SHARE = 0.8
#: highest grid rate chosen from the data [Hz] (the fit's memory grows with it)
MAX_AUTO_RATE_HZ = 10000.0
#: periods of the shaft resonance the residual tests' lags span on a bench
RESIDUAL_PERIODS = 10.0
#: lags of the residual tests: a truck's, and the most
TRUCK_LAGS = 25
MAX_LAGS = 1000
#: a log sampled this much faster than the grid is down-sampled noticeably
DOWNSAMPLE_FACTOR = 1.5


def median_interval(t: np.ndarray) -> float:
    """Median logging interval [s] of the instants ``t`` [s]."""
    dt = np.diff(np.asarray(t, dtype=float))
    return float(np.median(dt)) if dt.size else math.nan


def _round3(x: float) -> float:
    return float(f"{x:.3g}")


def shaft_resonance_hz(vehicle: Vehicle, gear: int = 1) -> float:
    """Shaft resonance [Hz] of Model 1 with the config's starting values in ``gear``."""
    from .models import build_model

    v = build_model("model1", gear=gear, vehicle=vehicle).default_values()
    i = vehicle.lumped_ratio(gear)
    return math.sqrt(v["k"] * (1.0 / (v["J1"] * i * i) + 1.0 / v["J2"])) / (2.0 * math.pi)


def grid_rate(vehicle: Vehicle, t: np.ndarray) -> float:
    """The grid rate [Hz] for a log with instants ``t`` [s] (module docstring)."""
    if vehicle.is_truck:
        return TRUCK_RATE_HZ
    dt = median_interval(t)
    if not dt > 0:
        return TRUCK_RATE_HZ
    return min(MAX_AUTO_RATE_HZ, _round3(1.0 / dt))


def filter_cutoff(vehicle: Vehicle, rate_hz: float) -> float:
    """The low-pass cutoff [Hz] on a ``rate_hz`` grid (module docstring)."""
    if vehicle.is_truck:
        return TRUCK_FILTER_HZ
    top = NYQUIST_SHARE * 0.5 * rate_hz
    return _round3(min(top, RESONANCE_FACTOR * shaft_resonance_hz(vehicle)))


def rule_text(vehicle: Vehicle) -> str:
    """One line saying how the grid and the cutoff were chosen."""
    if vehicle.is_truck:
        return "truck log: the thesis's 100 Hz grid and 6 Hz filter"
    return (f"grid at the median logging rate, filter at {RESONANCE_FACTOR:g} x the shaft "
            f"resonance ({shaft_resonance_hz(vehicle):.3g} Hz from the config), at most "
            f"{NYQUIST_SHARE:g} x Nyquist")


def downsampling_warning(t: np.ndarray, rate_hz: float) -> str | None:
    """A sentence when the log's median rate is well above the grid's ``rate_hz``."""
    dt = median_interval(t)
    if not dt > 0 or 1.0 / dt < DOWNSAMPLE_FACTOR * rate_hz:
        return None
    return (f"the log is sampled at {1.0 / dt:.4g} Hz (median interval {dt * 1e3:.4g} ms) and "
            f"resampled to a {rate_hz:g} Hz grid: information above {rate_hz / 2:g} Hz is lost; "
            f"pass --rate {_round3(1.0 / dt):g} (and a --filter-hz below its Nyquist) to keep it")


def residual_lags(vehicle: Vehicle, rate_hz: float) -> int:
    """Largest lag [readings] of the residual tests on readings at ``rate_hz`` [Hz]
    (module docstring: 25 for a truck; 10 shaft periods, 25-1000, otherwise)."""
    if vehicle.is_truck:
        return TRUCK_LAGS
    lags = round(RESIDUAL_PERIODS * rate_hz / shaft_resonance_hz(vehicle))
    return int(min(MAX_LAGS, max(TRUCK_LAGS, lags)))


def grid_hint(vehicle: Vehicle, prepared: list, rate_hz: float | None,
              filter_hz: float | None) -> str | None:
    """Why a failed fit of a plant that is no truck may lie in the grid or the filter.

    ``prepared`` are the logs as prepared (:class:`~driveline_id.preprocess.Prepared`).
    A grid well below the logging rate, or a cutoff below twice the config's shaft
    resonance, hides the dynamics the model must follow. None for a truck (its
    messages stay the thesis workflow's) or when neither holds.
    """
    if vehicle.is_truck:
        return None
    reasons = []
    for p in prepared:
        raw = p.raw_part()
        note = downsampling_warning(raw.t, rate_hz) if raw is not None and rate_hz else None
        if note:
            reasons.append(note)
            break
    f_res = shaft_resonance_hz(vehicle)
    if filter_hz and filter_hz < 2.0 * f_res:
        reasons.append(f"the {filter_hz:g} Hz filter lies below twice the config's shaft "
                       f"resonance {f_res:.3g} Hz")
    if not reasons:
        return None
    return ("the grid or the filter may hide what the model must follow: "
            + "; ".join(reasons) + f". Omit --rate and --filter-hz to take them from the "
            f"data ({rule_text(vehicle)})")
