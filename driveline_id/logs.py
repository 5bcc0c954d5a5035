"""Log ingestion: read a drive log, map columns and units, validate, convert to SI.

A log is one file per drive (README, Log format): CSV with a header row, or
Parquet. :func:`read_log` returns a :class:`Log` whose signals are in SI units
(s, rad/s, Nm) and whose model input is ``u = engine_torque - friction_torque``.

Every problem in the data is an :class:`~driveline_id.errors.InputError` with
one message that names the file, the column, the row (1-based data row; for a
CSV also the line of the file, the header being line 1) or the time, and what
to do about it.

Gap policy
----------
Empty (or NaN) cells in a signal column are *bridged* by linear interpolation
in time when the gap is short: at most :data:`MAX_BRIDGE_ROWS` (3) consecutive
rows, and at most :data:`MAX_BRIDGE_SECONDS` (0.5 s) from the last good sample
before the gap to the first good sample after it. The 6 Hz analysis band of the
thesis (section 3.2) is barely touched by such a bridge, while a longer one
would invent dynamics the fit then explains; so a longer gap is an error naming
the column and its time range. Each bridged gap is reported in
:attr:`Log.warnings`. A gap at the very start or end of the log cannot be
interpolated (there is no sample on one side) and is an error too. Time stamps
and the gear column are never bridged.

Refused input
-------------
:func:`read_log` refuses, with one message naming the file, the column, the row or
time and what to do: a missing file or column, a path that is no regular file (a
device, a FIFO), a file over 512 MiB or 2 million rows, a header or line over 1 MiB,
binary or compressed data, a row with more fields than the header, a used column
named twice in the header, two signals mapped to one column, an empty file or header
only, a non-numeric or infinite cell, a gap of empty cells longer than 3 rows or
0.5 s (or at the start/end of the log), an empty, duplicate or decreasing time
stamp, a logging gap over 1.0 s, a log shorter than ``min_duration`` or 50 rows, a
gear that changes or does not exist, and values implausible for the declared unit
(engine or transmission speed above 450 rad/s, wheel speed above 150 rad/s, a speed
below -5 rad/s, |torque| above 10000 Nm; for a plant whose config gives
``speed_limit`` (a bench), a |speed| above it instead). A bench config's optional
signals (``Vehicle.optional_signals``) may be absent: a speed is then NaN, the
friction torque 0; a plant with one ratio needs no gear.

The reading of the raw table is in :mod:`driveline_id.log_table`, the column maps in
:mod:`driveline_id.log_columns` and the checks of the signals in
:mod:`driveline_id.log_signals`; this module re-exports their names.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import note_input
from .errors import ConfigError, InputError, shorten
from .log_columns import (
    BRIDGED,
    REQUIRED,
    SPEEDS,
    TORQUES,
    _complete_columns,
    _duplicate_header,
    _missing_columns_error,
    _one_column_per_signal,
    read_column_map,
)
from .log_signals import (
    MAX_BRIDGE_ROWS,
    MAX_BRIDGE_SECONDS,
    MAX_TIME_GAP,
    SPEED_MAX,
    SPEED_MIN,
    TORQUE_MAX,
    _bridge,
    _check_plausible,
    _check_time,
    _gear,
    _numeric,
    _Where,
)
from .log_table import (
    LOG_SUFFIXES,
    MAX_HEADER_BYTES,
    MAX_LINE_BYTES,
    MAX_LOG_BYTES,
    MAX_LOG_ROWS,
    MDF_SUFFIXES,
    TABLE_SUFFIXES,
    _open_table,
    _read_frame,
    _scan_csv,
    _sha256,
)
from .log_table import _check_file as _check_file
from .vehicle import SIGNALS, UNITS, ColumnSpec, Vehicle, load_vehicle

MIN_ROWS = 50              # fewest rows a log may have to be fitted


@dataclass(eq=False)
class Log:
    """One drive log in SI units, validated.

    Attributes
    ----------
    path : str
        The file the log was read from, as given.
    sha256 : str
        Hex SHA-256 of the file's bytes (provenance in the params file).
    time : numpy.ndarray
        Logging instants [s], float64, strictly increasing; spacing may vary.
    engine_speed, transmission_speed, wheel_speed : numpy.ndarray
        Flywheel, transmission output shaft and driven wheel speeds [rad/s].
    engine_torque : numpy.ndarray
        Driving torque M_m [Nm].
    friction_torque : numpy.ndarray
        Engine friction torque M_fr:m [Nm].
    gear : int
        Engaged gear, constant over the log.
    warnings : list of str
        What was repaired on reading (bridged gaps, ...), one sentence each.
    own_clocks : bool
        True when each speed signal has its own instants (a CAN or MDF4 recording,
        a long table; :mod:`driveline_id.drive`): ``time`` is the union of them and a
        speed is NaN where its sensor gave no reading; the torques are interpolated
        from their own instants.
    notes : list of str
        What reading a recording did (decoded messages, senders, skipped frames).
    sources : dict
        Signal -> where it came from (channel, SPN and sender), for recordings with
        their own clocks.
    """

    path: str
    sha256: str
    time: np.ndarray
    engine_speed: np.ndarray
    transmission_speed: np.ndarray
    wheel_speed: np.ndarray
    engine_torque: np.ndarray
    friction_torque: np.ndarray
    gear: int
    warnings: list[str] = field(default_factory=list)
    own_clocks: bool = False
    notes: list[str] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def u(self) -> np.ndarray:
        """Model input u = M_m - M_fr:m [Nm], the torque acting on the driveline."""
        return self.engine_torque - self.friction_torque

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.time[-1] - self.time[0]) if self.time.size else 0.0

    def __len__(self) -> int:
        return int(self.time.size)

    def select(self, t0: float, t1: float) -> Log:
        """Return the rows with ``t0 <= time <= t1`` [s] as a new Log.

        Raises
        ------
        InputError
            If no row lies in the interval.
        """
        keep = (self.time >= t0) & (self.time <= t1)
        if not keep.any():
            raise InputError(
                f"{self.path}: no rows between time {t0:g} s and {t1:g} s "
                f"(the log covers {self.time[0]:g}-{self.time[-1]:g} s)"
            )
        arrays = {name: getattr(self, name)[keep].copy() for name in ("time", *BRIDGED)}
        return replace(self, warnings=list(self.warnings), **arrays)


@dataclass(frozen=True)
class RecordingOptions:
    """How to decode a raw CAN recording (MDF4): with a DBC file, or as J1939."""

    dbc: str | None = None
    j1939: bool = False


def read_log(
    path: str | os.PathLike[str],
    *,
    vehicle: Vehicle | str | None = None,
    columns: dict[str, Any] | None = None,
    gear: int | None = None,
    min_duration: float = 5.0,
    recording: RecordingOptions | None = None,
    segment: tuple[float, float] | None = None,
) -> Log:
    """Read, validate and convert one drive log (CSV with header, or Parquet).

    Parameters
    ----------
    path
        The log file. Parquet is recognised by its content (``PAR1``), anything
        else is read as CSV (delimiter ``,``, ``;`` or tab, from the header).
    vehicle
        The vehicle (:func:`~driveline_id.vehicle.load_vehicle` result, or a
        name/path to load); default the bundled default vehicle. Gives the
        gears that exist and, when ``columns`` is None, the column map.
    columns
        Column map signal -> :class:`~driveline_id.vehicle.ColumnSpec` (or raw
        ``{column, unit}`` entries, as in YAML), e.g. from :func:`read_column_map`.
        Signals not named keep their default column and SI unit. Default: the
        vehicle's column map.
    gear
        The engaged gear (``--gear``); overrides the log's gear column, which is
        then not read. Without it the log must have a gear column.
    min_duration
        Shortest log accepted [s]; a log must also have at least 50 rows.
    recording
        How to decode a raw CAN recording (a DBC file, or J1939); None: by the file.
    segment
        ``(t0, t1)`` [s]: only this stretch of a whole drive (:mod:`driveline_id.drive`).

    Returns
    -------
    Log
        Signals in SI units (s, rad/s, Nm); short gaps of empty cells bridged
        by linear interpolation, each listed in ``Log.warnings``.

    Raises
    ------
    InputError
        With one message naming the file, the column, the row or time and what
        to do, for each problem listed under *Refused input* in the module
        docstring.

    Notes
    -----
    Gap policy: short runs of empty cells (at most 3 rows and 0.5 s) are bridged
    by linear interpolation in time; see the module docstring for why.
    """
    p = Path(path)
    name = str(path)
    if vehicle is None or isinstance(vehicle, (str, os.PathLike)):
        vehicle = load_vehicle(vehicle)
    cmap = (_complete_columns(columns, "column map") if columns is not None
            else _complete_columns(vehicle.columns, f"vehicle {vehicle.name}"))
    table = _table_of(p, name, recording, segment)
    if table is None:
        from .drive import read_drive

        drive = read_drive(name, vehicle, cmap, recording)
        a, b = segment if segment is not None else (None, None)
        return drive.to_log(vehicle, t0=a, t1=b, gear=gear, min_duration=min_duration)
    source = ("the column map" if columns is not None
              else f"the column map of vehicle {vehicle.name!r}")
    return _read_table_log(p, name, table, vehicle, cmap, source, gear, min_duration)


def _table_of(p: Path, name: str, recording: RecordingOptions | None,
              segment: tuple[float, float] | None) -> tuple[bool, list[str], str] | None:
    """The format and header of a log read as one table (:func:`_open_table`), or None
    for a log whose signals have their own clocks (an MDF4 or CAN recording, a long
    table, a stretch of a drive: :mod:`driveline_id.drive`)."""
    from . import mdf
    from .drive import is_long_header

    own_clocks = mdf.is_mdf(p) or (recording is not None and (recording.dbc or recording.j1939))
    if own_clocks or segment is not None:
        return None
    table = _open_table(p, name)
    return None if is_long_header(table[1]) else table


def _read_table_log(p: Path, name: str, table: tuple[bool, list[str], str], vehicle: Vehicle,
                    cmap: dict[str, ColumnSpec], source: str, gear: int | None,
                    min_duration: float) -> Log:
    """:func:`read_log` of a table with one time column: its columns, cells and signals.

    ``table`` is ``(is_csv, header, delimiter)`` from :func:`_open_table`; ``source``
    names the column map in messages.
    """
    gear = _given_gear(gear, vehicle, name)
    _one_column_per_signal(cmap, gear is None, name, source)
    is_csv, header, sep = table          # read once, by _table_of
    note_input(p)
    absent, use, gear = _columns_to_read(cmap, header, vehicle, gear, name)
    sha = _scan_csv(p, name, sep, len(header))[0] if is_csv else _sha256(p)
    df = _read_frame(p, name, is_csv, header, sep, use)
    if len(df) == 0:
        raise InputError(f"{name}: the file has a header but no data rows")

    where = _Where(name, is_csv)
    t, raw, gear_raw = _numeric_columns(df, cmap, absent, gear is None, name, where)
    tspec = cmap["time"]
    _check_time(t, tspec.column, tspec.unit, name, where)
    n = t.size
    duration = float(t[-1] - t[0])
    if n < MIN_ROWS or duration < min_duration:
        raise InputError(
            f"{name}: the log is too short to fit: {n} rows over {duration:.2f} s "
            f"(time {t[0]:.3f}-{t[-1]:.3f} s); at least {MIN_ROWS} rows and "
            f"{min_duration:g} s are needed. Use a longer log."
        )
    signals, warnings = _si_signals(raw, t, cmap, absent, vehicle, name, where)
    if gear is None:
        gear = _gear(gear_raw, cmap["gear"].column, name, where, vehicle)
    return Log(path=name, sha256=sha, time=t, gear=int(gear), warnings=warnings,
               **signals)


def _given_gear(gear: int | None, vehicle: Vehicle, name: str) -> int | None:
    """The gear from ``--gear``, checked against the vehicle's gears (None: not given)."""
    if gear is None:
        return None
    try:
        return vehicle.check_gear(gear)
    except ConfigError:
        raise InputError(
            f"{name}: gear {gear} (from --gear) does not exist for vehicle "
            f"{vehicle.name!r} (gears {vehicle.gears[0]}-{vehicle.gears[-1]})"
        ) from None


def _columns_to_read(cmap: dict[str, ColumnSpec], header: list[str], vehicle: Vehicle,
                     gear: int | None, name: str) -> tuple[list[str], list[str], int | None]:
    """Which signals the header lacks (optional ones only), which columns to read, the gear.

    Returns ``(absent signals, columns to read, gear)``; the gear is 1 for a plant with
    one ratio whose log has no gear column.

    Raises
    ------
    InputError
        A required column or the gear column is missing, or a used column is named twice.
    """
    wanted = [cmap[s].column for s in REQUIRED]
    gear_col = cmap["gear"].column
    absent = [s for s in vehicle.optional_signals if cmap[s].column not in header]
    miss = [(s, cmap[s]) for s in REQUIRED
            if cmap[s].column not in header and s not in absent]
    if miss:
        used = {cmap[s].column for s in SIGNALS}
        raise _missing_columns_error(name, miss, header, used)
    if gear is None and gear_col not in header and len(vehicle.i_t) == 1:
        gear = 1                         # one ratio (a bench): nothing to choose
    if gear is None and gear_col not in header:
        raise InputError(
            f"{name}: no gear column {gear_col!r} and no --gear given; the gear must be known "
            f"to fit. Pass --gear G, or add a gear column (or map yours in a column map). "
            f"Columns found: {', '.join(repr(shorten(c)) for c in header[:30])}."
        )
    wanted = [c for s, c in zip(REQUIRED, wanted, strict=True) if s not in absent]
    use = list(dict.fromkeys(wanted + [gear_col] * (gear is None)))
    _duplicate_header(name, header, use)
    return absent, use, gear


def _numeric_columns(df: Any, cmap: dict[str, ColumnSpec], absent: list[str],
                     with_gear: bool, name: str, where: _Where
                     ) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray | None]:
    """The cells as numbers: (time [s], raw signal -> values in the log's unit, gear or None).

    Sets ``where.time`` so that later messages give the time of a row.
    """
    tspec = cmap["time"]
    t = _numeric(df[tspec.column], name, tspec.column, where,
                 hint=f"Time stamps must be numbers in {' or '.join(UNITS['time'])} "
                      f"(declare the unit in a column map, --columns FILE)")
    where.time = t * tspec.factor
    raw = {s: _numeric(df[cmap[s].column], name, cmap[s].column, where)
           for s in BRIDGED if s not in absent}
    gear_col = cmap["gear"].column
    gear_raw = (_numeric(df[gear_col], name, gear_col, where,
                         hint="Fix the cell, or pass --gear G to ignore the gear column")
                if with_gear else None)
    return t * tspec.factor, raw, gear_raw


def _si_signals(raw: dict[str, np.ndarray], t: np.ndarray, cmap: dict[str, ColumnSpec],
                absent: list[str], vehicle: Vehicle, name: str, where: _Where
                ) -> tuple[dict[str, np.ndarray], list[str]]:
    """Each signal in SI units, short gaps bridged and checked for plausibility.

    Returns ``(signal -> values, warnings of the bridged gaps)``.
    """
    n = t.size
    warnings: list[str] = []
    signals: dict[str, np.ndarray] = {}
    for sig in BRIDGED:
        spec = cmap[sig]
        if sig in absent:
            # an optional channel the log lacks: a speed has no term in (3.2), no
            # friction torque means u is the driving torque
            signals[sig] = np.full(n, np.nan if sig in SPEEDS else 0.0)
            continue
        x, warning = _bridge(raw[sig] * spec.factor, t, sig, spec.column, name, where)
        if warning:
            warnings.append(warning)
        _check_plausible(sig, x, spec, name, where, vehicle.speed_limits)
        signals[sig] = x
    return signals, warnings


__all__ = [
    "Log", "RecordingOptions", "read_log", "read_column_map",
    "REQUIRED", "BRIDGED", "SPEEDS", "TORQUES", "MIN_ROWS",
    "MAX_BRIDGE_ROWS", "MAX_BRIDGE_SECONDS", "MAX_TIME_GAP",
    "SPEED_MAX", "SPEED_MIN", "TORQUE_MAX",
    "MAX_HEADER_BYTES", "MAX_LINE_BYTES", "MAX_LOG_BYTES", "MAX_LOG_ROWS",
    "TABLE_SUFFIXES", "MDF_SUFFIXES", "LOG_SUFFIXES",
]
