"""What a diagnosis starts from: the logs a params file names and the data settings.

One home for ``drvid diagnose`` and :func:`driveline_id.api.diagnose`: the data are
prepared as the start model's params file records (its split, grid, filter, column
map, recording decoder and cog correction) unless given otherwise; without a params
file as ``drvid fit`` prepares them.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..errors import InputError
from ..params import ParamsFile, log_beside
from ..pipeline import Settings, command_line_rates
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
