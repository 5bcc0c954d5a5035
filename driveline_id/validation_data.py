"""The data a fitted model is validated on, and whether it can validate it.

* The validation parts of the logs and split a params file records (``data:``), or
  other logs as a whole, prepared with the resampling, filter and cog correction of
  the fit (:class:`ValidationData`).
* The parameters for the data's gear (:func:`values_for_gear`): a params file of gear g
  validates a log of another gear only when it holds the gear-independent
  ``physical:`` set of a fit over several gears; the lumped parameters are then rebuilt
  for the log's ratio i_t (for the Model 1 family ``J1 = J_in + J_out / i_t^2`` and
  ``b1 = b_in + b_out / i_t^2``, for Models 2 and 3 ``J2 = J_out + J_t1 i_t^2`` and
  ``b2 = b_out + b_t1 i_t^2``; every other parameter is shared between the gears).
* The settling time (:func:`settling`): data shorter than ``max(5 s, 3 tau)`` is
  refused, tau the time constant ``1/|Re(p)|`` of the slowest pole p of the
  linearisation, the rigid-body pole left out (see :mod:`driveline_id.validate`).
"""

from __future__ import annotations

import math
import warnings as _warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputError, ModelError
from .logs import RecordingOptions, read_column_map, read_log
from .models import build_model
from .models.gears import GEAR_SPLITS, family, gear_scale
from .models.library import COG_PARAMETERS
from .params import ParamsFile, log_beside
from .preprocess import Prepared, preprocess, split
from .vehicle import Vehicle

#: shortest data validated on [s]; a plant that is no truck (a bench, with resonances of
#: tens of Hz) only needs its settling time, at least a second
MIN_SECONDS = 5.0
PLANT_MIN_SECONDS = 1.0
#: data must also cover this many time constants of the slowest driveline pole
SETTLING_TIME_CONSTANTS = 3.0


# --------------------------------------------------------------------------------------
# parameters for the data's gear, settling time
# --------------------------------------------------------------------------------------
def values_for_gear(pf: ParamsFile, gear: int, vehicle: Vehicle, source: str
                    ) -> tuple[dict[str, float], dict[str, float]]:
    """Lumped parameter values and ratios of ``pf``'s model for ``gear``.

    The params file's own gear keeps its values and ratios; another gear needs
    the gear-independent ``physical:`` set (see the module docstring).

    Raises
    ------
    InputError
        Another gear and no physical set, or a gear the vehicle lacks.
    """
    if gear == pf.gear:
        return dict(pf.values), dict(pf.ratios)
    splits = GEAR_SPLITS[family(pf.model)]
    have = {k: parts for k, parts in splits.items()
            if k in pf.values and all(p in pf.physical for p in parts)}
    if not have:
        raise InputError(
            f"{source} is a log of gear {gear}, but {pf.path} holds the lumped parameters of "
            f"gear {pf.gear} and no gear-independent physical: set to rebuild them for gear "
            f"{gear}. Validate on a log of gear {pf.gear}, or fit logs of several gears "
            f"together (drvid fit LOG_GEAR_{pf.gear} LOG_GEAR_{gear}) to get the physical set."
        )
    try:
        ratios = vehicle.ratios(gear)
    except ConfigError as exc:
        raise InputError(f"{source}: {exc}") from None
    i_t = ratios["i_t"]
    s = gear_scale(family(pf.model), i_t)
    values = dict(pf.values)
    for k, (a, b) in have.items():
        values[k] = pf.physical[a] + pf.physical[b] * s
    values.pop("l", None)
    return values, ratios


@dataclass
class Settling:
    """How long data must be to validate a model."""

    required_s: float
    slowest_time_constant_s: float | None
    poles: list[complex] = field(default_factory=list)


def settling(model_name: str, values: dict[str, float], ratios: dict[str, float],
             vehicle: Vehicle) -> Settling:
    """``max(5 s, 3 tau)`` of the slowest driveline pole (rigid-body pole left out)."""
    m = build_model(model_name, vehicle=vehicle, i_t=ratios["i_t"], i_f=ratios["i_f"])
    vals = {k: v for k, v in values.items() if k in m.param_names}
    floor = MIN_SECONDS if vehicle.is_truck else PLANT_MIN_SECONDS
    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            A = m.linearise(vals)[0]
            poles = np.linalg.eigvals(A)
    except (ModelError, np.linalg.LinAlgError, RuntimeError):
        return Settling(floor, None)
    if not np.all(np.isfinite(poles)):
        return Settling(floor, None)
    real = [k for k, p in enumerate(poles) if abs(p.imag) <= 1e-9 * max(1.0, abs(p))]
    rest = list(range(len(poles)))
    if real:
        rest.remove(min(real, key=lambda k: abs(poles[k])))
    rates = [abs(poles[k].real) for k in rest]
    if not rates:
        return Settling(floor, None, list(poles))
    slowest = min(rates)
    tau = math.inf if slowest <= 0 else 1.0 / slowest
    return Settling(max(floor, SETTLING_TIME_CONSTANTS * tau), tau, list(poles))


# --------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------
@dataclass
class ValidationData:
    """One log's data to validate on."""

    path: str
    sha256: str
    part: str                  # "validation" (of a fitted log) or "all" (another log)
    prepared: Prepared
    warnings: list[str] = field(default_factory=list)
    index: int | None = None   # position in the params file's data.files
    segment: tuple[float, float] | None = None   # the stretch of a whole drive [s]

    @property
    def gear(self) -> int:
        return self.prepared.gear

    @property
    def label(self) -> str:
        """The log's name in tables and plot names (with the stretch of a whole drive)."""
        if self.segment is None:
            return self.path
        return f"{self.path} [{self.segment[0]:.1f}-{self.segment[1]:.1f} s]"

    @property
    def tag(self) -> str:
        """The log's part of plot file names."""
        stem = Path(self.path).stem
        return stem if self.segment is None else f"{stem}_{self.segment[0]:.0f}s"


def _data_settings(pf: ParamsFile) -> tuple[float, float | None, str | None, bool]:
    """Grid rate, filter cutoff, column map and cog correction of ``pf``'s fit."""
    d = pf.data or {}
    rate = d.get("resample_hz") or 100.0
    filt = d.get("filter_hz", 6.0)
    cols = d.get("columns")
    cog = d.get("cog_correction", True)
    return float(rate), (float(filt) if filt else None), cols, cog is not False


def _recording(pf: ParamsFile) -> RecordingOptions:
    """How the fit decoded raw CAN recordings (``data.dbc``, ``data.j1939``)."""
    d = pf.data or {}
    return RecordingOptions(d.get("dbc") or None, bool(d.get("j1939", False)))


def _data_cogs(pf: ParamsFile, vehicle: Vehicle, cog_correction: bool | None
               ) -> dict[str, float] | None:
    """The cogs the speed samples are moved back with: the params file's own cogs for a
    model with ``cog_wheel_averaging``; else, if the fit moved them
    (``data.cog_correction``, overridden by ``cog_correction``), the counts it used
    (``data.cog_shift``) or the vehicle's."""
    cog_params = {out: name for out, name in COG_PARAMETERS.items() if name in pf.values}
    if cog_params:
        return {out: float(pf.values[name]) for out, name in cog_params.items()}
    cog = _data_settings(pf)[3] if cog_correction is None else cog_correction
    if not cog:
        return None
    recorded = (pf.data or {}).get("cog_shift")
    if isinstance(recorded, dict) and recorded:
        return {str(k): float(v) for k, v in recorded.items()}
    return dict(vehicle.sensor_cogs) if vehicle.sensor_cogs else None


def _prepare(log, pf: ParamsFile, vehicle: Vehicle, cog_correction: bool | None) -> Prepared:
    rate, filt, _, _ = _data_settings(pf)
    return preprocess(log, rate_hz=rate, filter_hz=filt,
                      cogs=_data_cogs(pf, vehicle, cog_correction))


def recorded_data(pf: ParamsFile, vehicle: Vehicle, *, gear: int | None = None,
                  columns: str | None = None, cog_correction: bool | None = None
                  ) -> list[ValidationData]:
    """The validation parts of the logs and split recorded in ``pf`` (``data:``)."""
    d = pf.data or {}
    files = d.get("files") or []
    if not files:
        raise InputError(f"{pf.path} records no logs (data.files); name a log to validate "
                         f"on: drvid validate {pf.path} LOG")
    frac = d.get("split", 0.5)
    split_time = d.get("split_time")
    if split_time is None and (frac is None or float(frac) >= 1.0):
        raise InputError(f"{pf.path} was fitted on all of its logs (split {frac}), so they "
                         f"hold no validation part; name another log: drvid validate "
                         f"{pf.path} LOG")
    cols = _data_settings(pf)[2]
    cmap = read_column_map(columns or cols) if (columns or cols) else None
    shas = d.get("sha256") or []
    stretches = d.get("segments") or []
    out = []
    for i, f in enumerate(files):
        path = log_beside(str(f), pf.path)
        if not Path(path).exists():
            raise InputError(f"{pf.path} was fitted on {f}, which is not found; run from the "
                             f"folder of the fit or name the log: drvid validate {pf.path} LOG")
        stretch = stretches[i] if i < len(stretches) and stretches[i] else None
        log = read_log(path, vehicle=vehicle, columns=cmap, gear=gear, min_duration=0.0,
                       recording=_recording(pf),
                       segment=tuple(stretch) if stretch else None)
        prep = _prepare(log, pf, vehicle, cog_correction)
        _, val = split(prep, fraction=float(frac) if frac is not None else 0.5,
                       split_time=split_time)
        warns = list(log.warnings)
        if i < len(shas) and shas[i] and shas[i] != log.sha256:
            warns.append(f"{path} has changed since the fit (its SHA-256 differs from the one "
                         f"recorded in {pf.path})")
        out.append(ValidationData(path, log.sha256, "validation", val, warns, index=i,
                                  segment=tuple(stretch) if stretch else None))
    return out


def other_logs(paths: Sequence[str], pf: ParamsFile, vehicle: Vehicle, *,
               gear: int | None = None, columns: str | None = None,
               cog_correction: bool | None = None) -> list[ValidationData]:
    """Whole logs to validate on, prepared with the resampling and filter of ``pf``'s fit."""
    cols = _data_settings(pf)[2]
    cmap = read_column_map(columns or cols) if (columns or cols) else None
    out = []
    for path in paths:
        log = read_log(path, vehicle=vehicle, columns=cmap, gear=gear, min_duration=0.0,
                       recording=_recording(pf))
        prep = _prepare(log, pf, vehicle, cog_correction)
        out.append(ValidationData(str(path), log.sha256, "all", prep, list(log.warnings)))
    return out


def _fitted_load(pf: ParamsFile, data: ValidationData) -> float | None:
    """The load fitted on ``data``'s log, if ``data`` is the validation part of one of
    ``pf``'s logs; else None (the load is then estimated)."""
    if data.part != "validation":
        return None
    d = pf.data or {}
    files = [str(f) for f in d.get("files") or []]
    shas = list(d.get("sha256") or [])
    idx = data.index
    for i, f in enumerate(files if idx is None else ()):
        if (i < len(shas) and shas[i] == data.sha256) or \
                Path(log_beside(f, pf.path)).resolve() == Path(data.path).resolve():
            idx = i
            break
    if idx is None:
        return None
    trials = pf.trials
    if trials and idx < len(trials):
        ld = trials[idx].get("load")
        v = ld.get("value") if isinstance(ld, dict) else ld
        if isinstance(v, (int, float)):
            return float(v)
    if idx == 0 and "l" in pf.values:
        return float(pf.values["l"])
    return None
