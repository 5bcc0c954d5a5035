"""Validating the signals of a drive log: numbers, gaps, time stamps, plausible values, gear.

Each check raises one :class:`~driveline_id.errors.InputError` that names the file,
the column and the row (:class:`_Where`: data row, file line, time). Short gaps of
empty cells are bridged by linear interpolation (:func:`_bridge`, the gap policy of
:mod:`driveline_id.logs`).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError, plain, shorten
from .log_columns import TORQUES
from .vehicle import UNITS, ColumnSpec, Vehicle

if TYPE_CHECKING:
    import pandas as pd

MAX_BRIDGE_ROWS = 3        # longest run of empty cells bridged by interpolation
MAX_BRIDGE_SECONDS = 0.5   # s, longest interval (good sample to good sample) bridged
MAX_TIME_GAP = 1.0         # s, longest logging interval accepted

#: plausibility limits in SI units: above these the declared unit is probably wrong
SPEED_MAX = {"engine_speed": 450.0, "transmission_speed": 450.0, "wheel_speed": 150.0}
SPEED_MIN = -5.0           # rad/s; below this the sign or the column is wrong
TORQUE_MAX = 10000.0       # Nm, |torque|


class _Where:
    """Formats the location of a row for messages: data row, file line, time."""

    def __init__(self, path: str, is_csv: bool) -> None:
        self.path = path
        self.is_csv = is_csv
        self.time: np.ndarray | None = None

    def row(self, i: int, time: bool = True) -> str:
        """Location of 0-based data row ``i``, e.g. ``row 12 (file line 13, time 1.10 s)``."""
        extra = []
        if self.is_csv:
            extra.append(f"file line {i + 2}")
        if time and self.time is not None and np.isfinite(self.time[i]):
            extra.append(f"time {self.time[i]:.3f} s")
        return f"row {i + 1}" + (f" ({', '.join(extra)})" if extra else "")

    def rows(self, i: int, j: int) -> str:
        """Location of 0-based data rows ``i..j`` inclusive."""
        if i == j:
            return self.row(i)
        extra = []
        if self.is_csv:
            extra.append(f"file lines {i + 2}-{j + 2}")
        if self.time is not None:
            extra.append(f"time {self.time[i]:.3f}-{self.time[j]:.3f} s")
        return f"rows {i + 1}-{j + 1}" + (f" ({', '.join(extra)})" if extra else "")


def _numeric(series: pd.Series | np.ndarray, name: str, column: str, where: _Where,
             hint: str = "Fix or delete that cell") -> np.ndarray:
    """Column as float64 with NaN for empty cells; non-numeric cells are an error.

    ``series`` is a column of a pandas DataFrame, or the float64 array of a plain CSV
    log's (:class:`~driveline_id.log_table.PlainColumns`).
    """
    if isinstance(series, np.ndarray):
        return _finite(series.astype(np.float64, copy=False), series, name, column, where)
    import pandas as pd

    if pd.api.types.is_bool_dtype(series.dtype):
        raise InputError(f"{name}, column {column!r}: holds true/false values, expected numbers")
    if pd.api.types.is_numeric_dtype(series.dtype):
        values = series.to_numpy(dtype="float64", na_value=np.nan)
    elif pd.api.types.is_string_dtype(series.dtype) or series.dtype == object:
        values = pd.to_numeric(series, errors="coerce").to_numpy(dtype="float64", na_value=np.nan)
        text = series.astype("string").str.strip().str.lower().fillna("")
        blank = text.isin(["", "nan", "na", "null", "none"]).to_numpy()
        bad = np.flatnonzero(np.isnan(values) & ~blank)
        if bad.size:
            i = int(bad[0])
            value = str(series.iloc[i])
            if re.fullmatch(r"\s*-?\d+,\d+\s*", value):
                hint = "The log seems to use a decimal comma; export it with a decimal point"
            more = f" ({bad.size - 1} more such cells)" if bad.size > 1 else ""
            raise InputError(
                f"{name}, column {column!r}, {where.row(i)}: value '{shorten(value)}' is not "
                f"a number{more}. {hint}."
            )
    else:
        raise InputError(
            f"{name}, column {column!r}: has type {series.dtype}, expected numbers "
            f"(time in s or ms, speeds, torques)"
        )
    return _finite(values, series, name, column, where)


def _finite(values: np.ndarray, cells: pd.Series | np.ndarray, name: str, column: str,
            where: _Where) -> np.ndarray:
    """``values`` (a column as float64) unless a cell is infinite, which is an error."""
    inf = np.flatnonzero(np.isinf(values))
    if inf.size:
        i = int(inf[0])
        cell = cells[i] if isinstance(cells, np.ndarray) else cells.iloc[i]
        shown = f"'{shorten(cell)}'" if isinstance(cell, str) else plain(cell)
        raise InputError(
            f"{name}, column {column!r}, {where.row(i)}: value {shown} is not a "
            f"finite number. Fix or delete that cell."
        )
    return values


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of True in ``mask``."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _bridge(x: np.ndarray, t: np.ndarray, sig: str, column: str, name: str,
            where: _Where) -> tuple[np.ndarray, str | None]:
    """Interpolate short runs of NaN in ``x``; raise InputError for long or edge runs."""
    nan = np.isnan(x)
    if not nan.any():
        return x, None
    n = x.size
    if nan.all():
        raise InputError(f"{name}, column {column!r}: has no values (every cell is empty)")
    starts, ends = _runs(nan)
    if starts[0] == 0 or ends[-1] == n:
        edge_start = starts[0] == 0
        i, j = (0, int(ends[0]) - 1) if edge_start else (int(starts[-1]), n - 1)
        side = "start" if edge_start else "end"
        raise InputError(
            f"{name}, column {column!r}: empty at the {side} of the log, {where.rows(i, j)}; "
            f"an empty cell can only be interpolated between two good samples. "
            f"Cut the log to start{' after' if edge_start else ' before'} these rows."
        )
    lengths = ends - starts
    span = t[ends] - t[starts - 1]
    bad = np.flatnonzero((lengths > MAX_BRIDGE_ROWS) | (span > MAX_BRIDGE_SECONDS + 1e-9))
    if bad.size:
        k = int(bad[0])
        i, j = int(starts[k]), int(ends[k]) - 1
        raise InputError(
            f"{name}, column {column!r}: {lengths[k]} consecutive empty cells in "
            f"{where.rows(i, j)}; the signal is unknown from time {t[i - 1]:.3f} s to "
            f"{t[j + 1]:.3f} s ({span[k]:.2f} s), and only gaps of at most {MAX_BRIDGE_ROWS} rows "
            f"and {MAX_BRIDGE_SECONDS:g} s are bridged by interpolation. Fill in the values or "
            f"cut the log at the gap (fit the parts as separate logs)."
        )
    out = x.copy()
    out[nan] = np.interp(t[nan], t[~nan], x[~nan])
    locs = [where.rows(int(a), int(b) - 1) for a, b in zip(starts[:5], ends[:5], strict=True)]
    more = f" and {starts.size - 5} more" if starts.size > 5 else ""
    warning = (
        f"{sig} (column {column!r}): bridged {int(nan.sum())} empty cell"
        f"{'s' if nan.sum() > 1 else ''} in {starts.size} gap{'s' if starts.size > 1 else ''} "
        f"by linear interpolation: {'; '.join(locs)}{more}"
    )
    return out, warning


def _check_time(t: np.ndarray, column: str, unit: str, name: str, where: _Where) -> None:
    """Time stamps [s] must be present, strictly increasing and at most
    :data:`MAX_TIME_GAP` apart (a median in the tens of seconds hints at ms)."""
    nan = np.flatnonzero(np.isnan(t))
    if nan.size:
        i = int(nan[0])
        raise InputError(
            f"{name}, column {column!r}, {where.row(i)}: the time stamp is empty; every row "
            f"needs one. Fill it in or delete the row."
        )
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0])
        kind = "the same as" if dt[i] == 0 else "before"
        raise InputError(
            f"{name}, column {column!r}: time {t[i + 1]:.6g} s at {where.row(i + 1, False)} is "
            f"{kind} time {t[i]:.6g} s at {where.row(i, False)}; time stamps must be strictly "
            f"increasing. Delete the {'duplicate' if dt[i] == 0 else 'out-of-order'} row or "
            f"sort the log by time."
        )
    gap = np.flatnonzero(dt > MAX_TIME_GAP)
    if gap.size:
        i = int(gap[0])
        hint = "Cut the log at the gap and fit the parts as separate logs."
        med = float(np.median(dt))
        if unit == "s" and 10.0 <= med <= 500.0:
            hint = (f"The median interval is {med:g} s, so the time stamps look like "
                    f"milliseconds: declare 'time: {{column: {column}, unit: ms}}' in a column "
                    f"map (--columns FILE).")
        more = f" ({gap.size} such gaps)" if gap.size > 1 else ""
        raise InputError(
            f"{name}, column {column!r}: logging gap of {dt[i]:.3f} s between time "
            f"{t[i]:.3f} s (row {i + 1}) and {t[i + 1]:.3f} s (row {i + 2}){more}; the longest "
            f"interval accepted is {MAX_TIME_GAP:g} s. {hint}"
        )


def _check_plausible(sig: str, x: np.ndarray, spec: ColumnSpec, name: str,
                     where: _Where, limits: tuple[float, float] | None = None) -> None:
    """Values far outside what a truck does (or outside the plant's signed speed
    ``limits`` [rad/s], when its config gives them) mean a wrong unit or column."""
    col = spec.column
    if sig in SPEED_MAX:
        hi = SPEED_MAX[sig] if limits is None else limits[1]
        over = np.flatnonzero(x > hi)
        if over.size:
            i = int(over[0])
            raw = x[i] / spec.factor
            declare = (f"declare the unit in a column map and pass it with --columns FILE, "
                       f"e.g. a YAML file with the line '{sig}: {{column: {col}, unit: rpm}}'")
            # mostly above the limit (or far above) and plausible as rpm: a unit mix-up
            mostly = over.size >= 0.5 * x.size or np.nanmax(x) > 2 * hi
            as_rpm = np.nanmax(x) / spec.factor * UNITS[sig]["rpm"]
            if spec.unit == "rad/s" and mostly and as_rpm <= hi:
                hint = f"the column is probably in rpm ({raw:g} rpm = "
                hint += f"{raw * UNITS[sig]['rpm']:.1f} rad/s): {declare}"
            elif spec.unit == "rad/s":
                hint = (f"{over.size} rows are above the limit; check column {col!r} for "
                        f"spikes, or if it is in rpm, {declare}")
            else:
                hint = f"check that column {col!r} holds {sig.replace('_', ' ')} in {spec.unit}"
            value = f"{raw:g} {spec.unit}" + (f" = {x[i]:.1f} rad/s" if spec.factor != 1 else "")
            raise InputError(
                f"{name}, column {col!r}, {where.row(i)}: {sig.replace('_', ' ')} "
                f"{value} is implausible (above {hi:g} rad/s); "
                f"{hint}."
            )
        lo = SPEED_MIN if limits is None else limits[0]
        under = np.flatnonzero(x < lo)
        if under.size and limits is not None:
            i = int(under[0])
            raise InputError(
                f"{name}, column {col!r}, {where.row(i)}: {sig.replace('_', ' ')} "
                f"{x[i]:.2f} rad/s is below {lo:g} rad/s, the plant's speed limit (vehicle "
                f"config speed_limit); check the unit and the column."
            )
        if under.size:
            i = int(under[0])
            raise InputError(
                f"{name}, column {col!r}, {where.row(i)}: {sig.replace('_', ' ')} "
                f"{x[i]:.2f} rad/s is negative (below {SPEED_MIN:g} rad/s); a driving truck's "
                f"shafts turn forwards. Check the sign and the column, or cut the log to the "
                f"part driving forwards."
            )
    elif sig in TORQUES:
        over = np.flatnonzero(np.abs(x) > TORQUE_MAX)
        if over.size:
            i = int(over[0])
            raw = x[i] / spec.factor
            if spec.unit == "kNm" and abs(raw) <= TORQUE_MAX:
                hint = (f"the column is probably in Nm, not kNm: declare "
                        f"'{sig}: {{column: {col}, unit: Nm}}' in the column map")
            else:
                hint = (f"check that column {col!r} holds {sig.replace('_', ' ')} in "
                        f"{spec.unit} (other units: declare them in a column map, "
                        f"--columns FILE)")
            value = f"{raw:g} {spec.unit}" + (f" = {x[i]:.0f} Nm" if spec.factor != 1 else "")
            raise InputError(
                f"{name}, column {col!r}, {where.row(i)}: {sig.replace('_', ' ')} "
                f"{value} is implausible (|torque| above "
                f"{TORQUE_MAX:g} Nm); {hint}."
            )


def _gear(values: np.ndarray, column: str, name: str, where: _Where,
          vehicle: Vehicle) -> int:
    """The one gear of a log's gear column: whole, constant and one the vehicle has."""
    nan = np.flatnonzero(np.isnan(values))
    if nan.size:
        i = int(nan[0])
        raise InputError(
            f"{name}, column {column!r}, {where.row(i)}: the gear is empty. Fill it in, or "
            f"pass --gear G to give the gear and ignore the column."
        )
    frac = np.flatnonzero(values != np.round(values))
    if frac.size:
        i = int(frac[0])
        raise InputError(
            f"{name}, column {column!r}, {where.row(i)}: gear {values[i]:g} is not a whole "
            f"number. Fix the column, or pass --gear G to ignore it."
        )
    change = np.flatnonzero(values[1:] != values[:-1])
    if change.size:
        i = int(change[0]) + 1
        raise InputError(
            f"{name}, column {column!r}: the gear changes from {values[i - 1]:g} to "
            f"{values[i]:g} at {where.row(i)}; a fit needs one gear over the whole log. Cut "
            f"the log to a part in one gear, or pass --gear G to override the gear column."
        )
    g = int(values[0])
    if g not in vehicle.gears:
        raise InputError(
            f"{name}, column {column!r}, {where.row(0)}: gear {g} does not exist for vehicle "
            f"{vehicle.name!r} (gears {vehicle.gears[0]}-{vehicle.gears[-1]}). Check the "
            f"column or the vehicle (--vehicle), or pass --gear G."
        )
    return g
