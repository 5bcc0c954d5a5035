"""What a diagnosis starts from: the logs a params file names and the data settings.

One home for ``drvid diagnose`` and :func:`driveline_id.api.diagnose`: the data are
prepared as the start model's params file records (its split, grid, filter, column
map, recording decoder and cog correction) unless given otherwise; without a params
file as ``drvid fit`` prepares them. The params file also gives the start model's
values and those it holds (:func:`start_values`).
"""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import InputError
from ..params import ParamsFile, log_beside
from ..pipeline import PreparedLog, Settings, command_line_rates, prepare_logs
from ..vehicle import Vehicle, load_vehicle

#: estimation share of each log when neither the params file nor the caller gives one
DEFAULT_SPLIT = 0.5


def logs_of(pf: ParamsFile, logs: Sequence[str]) -> list[str]:
    """The logs to diagnose a params file on: those given, else those it names.

    Raises
    ------
    InputError
        A fit of a whole drive's stretches without a log given, or a file that names
        no logs.
    """
    logs = [str(p) for p in logs]
    data = pf.data or {}
    if data.get("segments") and not logs:
        raise InputError(
            f"{pf.path} was fitted on the stretches of a whole drive; diagnose works on "
            f"logs in one gear: give one (e.g. a stretch exported with `drvid inspect "
            f"--write`, or a log in one gear) on the command line")
    if not logs:
        logs = [log_beside(str(f), pf.path) for f in data.get("files") or []]
    if not logs:
        raise InputError(f"params file {pf.path} names no logs (data.files); give the LOG "
                         f"on the command line")
    return logs


def _vehicle(settings: Settings, given: str | None) -> Vehicle:
    """The vehicle; a params file's vehicle that cannot be loaded gives way to the
    default truck (a file written on another machine)."""
    try:
        return load_vehicle(settings.vehicle)
    except InputError:
        if given is not None or settings.vehicle is None:
            raise
        settings.vehicle = None
        return load_vehicle(None)


def data_settings(start_model: str, pf: ParamsFile | None, *, gear: int | None = None,
                  vehicle: str | None = None, split: float | None = None,
                  split_time: float | None = None, rate_hz: float | None = None,
                  filter_hz: float | None = None, discretisation: str = "rk4",
                  columns: str | None = None, dbc: str | None = None, j1939: bool = False,
                  cog_correction: bool | None = None) -> tuple[Settings, Vehicle]:
    """The settings the logs are prepared with and the vehicle: each given one, else the
    params file's (``data:``, gear, vehicle), else those of ``drvid fit`` for the plant
    (:func:`driveline_id.pipeline.command_line_rates`).

    ``split``: a params file fitted on all of each log leaves no validation part, so
    its split 1 becomes :data:`DEFAULT_SPLIT`; a ``split`` given drops the file's
    ``split_time``. ``filter_hz`` 0: no filter.
    """
    data = (pf.data or {}) if pf is not None else {}
    sp = split if split is not None else float(data.get("split") or DEFAULT_SPLIT)
    if split is None and split_time is None and sp >= 1.0:
        sp = DEFAULT_SPLIT
    if cog_correction is None:
        cog_correction = data.get("cog_correction") is not False
    settings = Settings(
        model=start_model, gear=gear if gear is not None else (pf.gear if pf else None),
        vehicle=vehicle if vehicle is not None else (pf.vehicle if pf else None),
        discretisation=discretisation, split=sp,
        split_time=split_time if split_time is not None else (
            data.get("split_time") if split is None else None),
        rate_hz=None, filter_hz=None, columns=columns or data.get("columns"),
        dbc=dbc or data.get("dbc"), j1939=j1939 or bool(data.get("j1939", False)),
        cog_correction=bool(cog_correction))
    veh = _vehicle(settings, vehicle)
    settings.rate_hz, settings.filter_hz, settings.auto_filter = command_line_rates(
        veh, rate_hz if rate_hz is not None else data.get("resample_hz"),
        filter_hz if filter_hz is not None else data.get("filter_hz"))
    return settings, veh


def start_values(pf: ParamsFile | None) -> tuple[dict[str, float], dict[str, float]]:
    """The start model's starting values and the values it holds: a params file's values
    but the load l (fitted again on each log) and those it marks fixed; none without one."""
    if pf is None:
        return {}, {}
    init = {k: v for k, v in pf.values.items() if k != "l"}
    fixed = {k: pf.values[k] for k, f in pf.fixed.items() if f and k in pf.values}
    return init, fixed


def default_sensors(vehicle: Vehicle) -> str:
    """How the speed sensors' timing is found when not given: estimated for a truck's
    cog-wheel sensors, the config's for a bench."""
    return "estimate" if vehicle.is_truck else "config"


def prepare_parts(logs: Sequence[str], settings: Settings, vehicle: Vehicle,
                  split_hint: str) -> list[PreparedLog]:
    """The logs prepared and split.

    Raises
    ------
    InputError
        A log without a validation part (``split_hint`` says how to get one).
    """
    prepared = prepare_logs(list(logs), settings, vehicle)
    if any(lg.validation is None for lg in prepared):
        raise InputError(f"diagnose needs a validation part: {split_hint}")
    return prepared


def data_sources(pf: ParamsFile | None, prepared: Sequence[PreparedLog],
                 settings: Settings) -> dict:
    """The ``data:`` section of the diagnosis: the params file, the logs with their
    SHA-256, the split, the grid rate [Hz] and the filter cutoff [Hz]."""
    return {"params_file": pf.path if pf is not None else None,
            "files": [lg.path for lg in prepared],
            "sha256": [lg.sha256 for lg in prepared], "split": settings.split,
            "split_time": settings.split_time, "resample_hz": settings.rate_hz,
            "filter_hz": settings.filter_hz}
