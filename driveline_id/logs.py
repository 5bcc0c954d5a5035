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
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import os
import re
import stat
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from .atomic import note_input
from .errors import ConfigError, InputError, plain, shorten
from .vehicle import SIGNALS, UNITS, ColumnSpec, Vehicle, load_vehicle, parse_columns

#: signals that must be present in every log (``gear`` may come from ``--gear``)
REQUIRED = ("time", "engine_speed", "transmission_speed", "wheel_speed",
            "engine_torque", "friction_torque")
#: signals that are bridged over short gaps of empty cells
BRIDGED = REQUIRED[1:]
SPEEDS = ("engine_speed", "transmission_speed", "wheel_speed")
TORQUES = ("engine_torque", "friction_torque")

MAX_BRIDGE_ROWS = 3        # longest run of empty cells bridged by interpolation
MAX_BRIDGE_SECONDS = 0.5   # s, longest interval (good sample to good sample) bridged
MAX_TIME_GAP = 1.0         # s, longest logging interval accepted
MIN_ROWS = 50              # fewest rows a log may have to be fitted

#: plausibility limits in SI units: above these the declared unit is probably wrong
SPEED_MAX = {"engine_speed": 450.0, "transmission_speed": 450.0, "wheel_speed": 150.0}
SPEED_MIN = -5.0           # rad/s; below this the sign or the column is wrong
TORQUE_MAX = 10000.0       # Nm, |torque|

#: reading limits: a log is a table of numbers, so a longer header or line, a bigger
#: file or more rows is no log (or needs cutting) and must not exhaust the memory
MAX_HEADER_BYTES = 1 << 20     # 1 MiB: about 20000 column names
MAX_LINE_BYTES = 1 << 20       # 1 MiB per data line
MAX_LOG_BYTES = 512 << 20      # 512 MiB per file
MAX_LOG_ROWS = 2_000_000       # 55 h at the thesis's 10 Hz logging

_PARQUET_MAGIC = b"PAR1"
_GZIP_MAGIC = b"\x1f\x8b"
_SCAN_CHUNK = 4 << 20
_PARQUET_SUFFIXES = (".parquet", ".pq", ".parq")
#: names of the logs drvid reads: tables (CSV/TSV, Parquet) and MDF4 recordings; other
#: names are read by their contents
TABLE_SUFFIXES = (".csv", ".tsv", *_PARQUET_SUFFIXES)
MDF_SUFFIXES = (".mf4", ".mdf")
LOG_SUFFIXES = (*TABLE_SUFFIXES, *MDF_SUFFIXES)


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


# --------------------------------------------------------------------------------------
# column maps
# --------------------------------------------------------------------------------------
def read_column_map(path: str | os.PathLike[str],
                    extra_units: dict[str, dict[str, float]] | None = None,
                    places: bool = False) -> dict[str, ColumnSpec]:
    """Read a ``--columns`` YAML file: which log column holds which signal, in what unit.

    The file maps signal names to ``{column: NAME, unit: UNIT}`` (or just a
    column name, keeping the SI unit), either at the top level or under a
    ``columns:`` key (the same block as in a vehicle config)::

        engine_speed: {column: n_eng, unit: rpm}
        engine_torque: {column: M_eng, unit: kNm}
        time: {column: t_ms, unit: ms}

    Signals not named keep their default column name and SI unit.

    Parameters
    ----------
    path
        The YAML file.
    extra_units
        Units a plant adds per signal with their factor to SI (a torque input in A:
        :attr:`driveline_id.vehicle.Vehicle.extra_units`).
    places
        Accept a bench's channel names by place (``motor_speed``, ``load_speed``, ...;
        :data:`driveline_id.plant.PLACES`).

    Returns
    -------
    dict
        Every signal of :data:`driveline_id.vehicle.SIGNALS` -> ColumnSpec.

    Raises
    ------
    ConfigError
        If the file is missing, not YAML, or names an unknown signal or unit.
    """
    p = Path(path)
    source = f"column map {p}"
    if p.exists() and not p.is_file():
        raise ConfigError(f"{source}: not a regular file; a column map is a YAML file")
    note_input(p)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{source}: cannot read ({exc})") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML ({exc})") from None
    if doc is None:
        raise ConfigError(f"{source}: file is empty; expected a mapping signal -> column")
    if isinstance(doc, dict) and set(doc) == {"columns"}:
        doc = doc["columns"]
    if isinstance(doc, dict) and places:
        from .plant import place_signals

        doc = place_signals(doc, source)
    return parse_columns(doc, source, prefix="columns", extra_units=extra_units)


def _complete_columns(columns: dict[str, Any], source: str) -> dict[str, ColumnSpec]:
    """Accept a map of ColumnSpec and/or raw YAML-style entries; fill in the defaults."""
    # a ColumnSpec with its own scale (a plant's torque input) is kept as it is
    raw = {sig: ({"column": v.column, "unit": v.unit}
                 if isinstance(v, ColumnSpec) and v.scale is None else v)
           for sig, v in columns.items()}
    return parse_columns(raw, source)


# --------------------------------------------------------------------------------------
# reading the raw table
# --------------------------------------------------------------------------------------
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


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _is_parquet(path: Path, head: bytes) -> bool:
    if head[:4] == _PARQUET_MAGIC:
        return True
    if path.suffix.lower() in _PARQUET_SUFFIXES:
        raise InputError(
            f"{path}: the name says Parquet but the file is not a Parquet file "
            f"(no PAR1 header); write it again or rename it if it is a CSV"
        )
    return False


def _csv_header(path: Path, name: str) -> tuple[list[str], str]:
    """Return the header names and the delimiter of a CSV file.

    The header line may be at most :data:`MAX_HEADER_BYTES` long.
    """
    try:
        with path.open("r", encoding="utf-8-sig", newline="") as fh:
            first = fh.readline(MAX_HEADER_BYTES + 1)
            if len(first) > MAX_HEADER_BYTES:
                raise InputError(
                    f"{name}: line 1 (the header) is longer than {MAX_HEADER_BYTES >> 20} MiB; "
                    f"a CSV log starts with a header row of column names. Is this a log?"
                )
            rest = first or fh.read(1)
            if not first.strip():
                rest = fh.read(4096)
    except UnicodeDecodeError:
        raise InputError(
            f"{name}: not a text file in UTF-8 encoding; a log must be CSV (UTF-8) or Parquet"
        ) from None
    if not first.strip():
        if not rest.strip():
            raise InputError(f"{name}: the file is empty; expected a header row and data rows")
        raise InputError(f"{name}: line 1 is empty; a CSV log starts with its header row")
    # the delimiter most used in the header; European exports use ';'
    sep = max((",", ";", "\t"), key=first.count)
    try:
        row = next(csv.reader([first.rstrip("\r\n")], delimiter=sep, skipinitialspace=True))
    except csv.Error as exc:
        raise InputError(f"{name}: cannot parse the CSV header ({exc})") from None
    return [str(c).strip() for c in row], sep


def _duplicate_header(name: str, header: list[str], wanted: list[str]) -> None:
    """A column the log is read from must appear once in the header."""
    for col in dict.fromkeys(wanted):
        where = [i + 1 for i, c in enumerate(header) if c == col]
        if len(where) > 1:
            raise InputError(
                f"{name}: the header has {len(where)} columns named {shorten(col)!r} (columns "
                f"{', '.join(map(str, where[:-1]))} and {where[-1]}); it is ambiguous which "
                f"one holds the signal. "
                f"Rename or delete the others."
            )


def _missing_columns_error(name: str, missing: list[tuple[str, ColumnSpec]],
                           found: list[str], used: set[str]) -> InputError:
    parts = []
    # suggest only columns no other signal already reads
    spare = [c for c in found if c not in used]
    low = {c.lower(): c for c in spare}
    for sig, spec in missing:
        what = f"column {spec.column!r}" + (f" (signal {sig})" if spec.column != sig else "")
        close = ([low[spec.column.lower()]] if spec.column.lower() in low
                 else difflib.get_close_matches(spec.column, spare, n=1, cutoff=0.6))
        if close:
            what += f" (is it {shorten(close[0])!r}?)"
        parts.append(what)
    shown = (", ".join(repr(shorten(c)) for c in found[:30])
             + (", ..." if len(found) > 30 else ""))
    return InputError(
        f"{name}: missing {'; '.join(parts)}. Columns found: {shown or 'none'}. If the log "
        f"uses other names or units, map them in a column map (--columns FILE, e.g. a YAML "
        f"line 'engine_speed: {{column: n_eng, unit: rpm}}')."
    )


def _check_file(path: Path, name: str) -> os.stat_result:
    """A log must be an existing regular file of at most :data:`MAX_LOG_BYTES`.

    A device (``/dev/zero``), a FIFO or a socket is refused before it is opened:
    reading one would never end or block.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{name}: file not found") from None
    except OSError as exc:
        raise InputError(f"{name}: cannot read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{name}: is a directory, expected a log file (CSV or Parquet)")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a character device" if stat.S_ISCHR(st.st_mode) else
                "a block device" if stat.S_ISBLK(st.st_mode) else
                "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise InputError(f"{name}: is {kind}, not a regular file; a log must be a file "
                         f"(CSV or Parquet). Save the data to a file first.")
    if st.st_size > MAX_LOG_BYTES:
        raise InputError(
            f"{name}: the file has {st.st_size / 2**20:.0f} MiB, more than the "
            f"{MAX_LOG_BYTES >> 20} MiB a log may have (days of driving); cut it into the "
            f"drives or parts to fit, one file each"
        )
    return st


def _open_table(path: Path, name: str) -> tuple[bool, list[str], str]:
    """Find the format and the header of a log: (is_csv, column names, CSV delimiter)."""
    _check_file(path, name)
    try:
        with path.open("rb") as fh:
            head = fh.read(65536)
    except OSError as exc:
        raise InputError(f"{name}: cannot read ({exc.strerror})") from None
    if not head:
        raise InputError(f"{name}: the file is empty; expected a header row and data rows")
    if _is_parquet(path, head[:4]):
        import pyarrow.parquet as pq

        try:
            meta = pq.read_metadata(path)
            names = list(meta.schema.to_arrow_schema().names)
        except Exception as exc:  # pyarrow raises several types for corrupt files
            raise InputError(f"{name}: not a readable Parquet file "
                             f"({shorten(str(exc), 200)})") from None
        if meta.num_rows > MAX_LOG_ROWS:
            raise InputError(f"{name}: {meta.num_rows} rows, more than the {MAX_LOG_ROWS} a "
                             f"log may have; cut it into parts, one file each")
        return False, names, ""
    if head[:2] == _GZIP_MAGIC:
        raise InputError(f"{name}: is gzip-compressed; decompress it (gunzip) and give the "
                         f"CSV or Parquet file")
    if b"\x00" in head:
        raise InputError(f"{name}: not a text file: it holds binary data (NUL bytes near "
                         f"the start); a log must be CSV (UTF-8) or Parquet")
    header, sep = _csv_header(path, name)
    return True, header, sep


def _scan_csv(path: Path, name: str, sep: str, n_fields: int) -> tuple[str, int]:
    """One pass over a CSV log: its SHA-256, and the line checks pandas does not make.

    Every line must be at most :data:`MAX_LINE_BYTES` long and have no more fields
    than the header (with ``usecols`` pandas would ignore a field too many, or
    shift every column of a row by one); the log may have at most
    :data:`MAX_LOG_ROWS` data rows. Returns ``(sha256, data lines)``.
    """
    h = hashlib.sha256()
    sepb, nl_b, quote_b = ord(sep), 10, ord('"')
    carry = b""
    done = 0                                  # complete lines before ``carry``

    def check(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, first_line: int) -> None:
        lengths = ends - starts
        long = np.flatnonzero(lengths > MAX_LINE_BYTES)
        if long.size:
            line = first_line + int(long[0]) + 1
            raise InputError(f"{name}, line {line}: longer than {MAX_LINE_BYTES >> 20} MiB; "
                             f"a log line is a row of numbers. Is this a log?")
        c = np.concatenate(([0], np.cumsum(arr == sepb, dtype=np.int64)))
        counts = c[ends] - c[starts]
        lines = first_line + np.arange(1, len(starts) + 1)
        bad = np.flatnonzero((counts > n_fields - 1) & (lines > 1))
        if not bad.size:
            return
        q = np.concatenate(([0], np.cumsum(arr == quote_b, dtype=np.int64)))
        for k in bad:
            text = bytes(arr[starts[k]:ends[k]]).decode("utf-8", "replace")
            if q[ends[k]] - q[starts[k]]:
                # a quoted field may hold the delimiter: count the fields properly
                try:
                    fields = len(next(csv.reader([text.rstrip("\r")], delimiter=sep)))
                except csv.Error:
                    fields = int(counts[k]) + 1
            else:
                fields = int(counts[k]) + 1
            if fields > n_fields:
                line = int(lines[k])
                raise InputError(
                    f"{name}, line {line} (row {line - 1}): {fields} fields, but the header "
                    f"has {n_fields} (delimiter {sep!r}); a value too many or a header name "
                    f"missing shifts the columns. Fix the line or the header."
                )

    try:
        with path.open("rb") as fh:
            while True:
                chunk = fh.read(_SCAN_CHUNK)
                if not chunk:
                    break
                if not done and not carry and b"\n" not in chunk and b"\r" in chunk:
                    nl_b = ord("\r")             # classic Mac line ends
                h.update(chunk)
                buf = carry + chunk
                arr = np.frombuffer(buf, dtype=np.uint8)
                nl = np.flatnonzero(arr == nl_b)
                if nl.size == 0:
                    if len(buf) > MAX_LINE_BYTES:
                        check(arr, np.array([0]), np.array([len(buf)]), done)
                    carry = buf
                    continue
                starts = np.concatenate(([0], nl[:-1] + 1))
                check(arr, starts, nl, done)
                done += int(nl.size)
                if done - 1 > MAX_LOG_ROWS:
                    raise InputError(f"{name}: more than {MAX_LOG_ROWS} rows, more than a log "
                                     f"may have; cut it into parts, one file each")
                carry = buf[int(nl[-1]) + 1:]
    except OSError as exc:
        raise InputError(f"{name}: cannot read ({exc.strerror})") from None
    if carry.strip():
        arr = np.frombuffer(carry, dtype=np.uint8)
        check(arr, np.array([0]), np.array([len(carry)]), done)
        done += 1
    return h.hexdigest(), max(0, done - 1)


def _read_frame(path: Path, name: str, is_csv: bool, header: list[str], sep: str,
                use: list[str]) -> pd.DataFrame:
    """Read the columns ``use`` (all present in ``header``) of a CSV or Parquet log."""
    try:
        if is_csv:
            # read by position so that header names with stray spaces still match
            idx = sorted(header.index(c) for c in use)
            df = pd.read_csv(
                path, sep=sep, header=0, usecols=idx, encoding="utf-8-sig",
                skipinitialspace=True, skip_blank_lines=False, low_memory=False,
            )
            df.columns = [header[i] for i in idx]
        else:
            df = pd.read_parquet(path, columns=use, engine="pyarrow")
    except pd.errors.EmptyDataError:
        raise InputError(
            f"{name}: the file is empty; expected a header row and data rows"
        ) from None
    except pd.errors.ParserError as exc:
        msg = str(exc).replace("Error tokenizing data. C error: ", "")
        raise InputError(
            f"{name}: cannot parse as CSV ({msg.strip()}); every line must have as many "
            f"fields as the header (delimiter {sep!r})"
        ) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{name}: cannot read ({exc})") from None
    if is_csv and len(df):
        # blank lines at the end of a CSV are not data rows
        last = np.flatnonzero(df.notna().any(axis=1).to_numpy())
        df = df.iloc[: (last[-1] + 1 if last.size else 0)]
    return df


def _numeric(series: pd.Series, name: str, column: str, where: _Where,
             hint: str = "Fix or delete that cell") -> np.ndarray:
    """Column as float64 with NaN for empty cells; non-numeric cells are an error."""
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
    inf = np.flatnonzero(np.isinf(values))
    if inf.size:
        i = int(inf[0])
        cell = series.iloc[i]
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

    Returns
    -------
    Log
        Signals in SI units (s, rad/s, Nm); short gaps of empty cells bridged
        by linear interpolation, each listed in ``Log.warnings``.

    Raises
    ------
    InputError
        With one message naming the file, the column, the row or time and what
        to do, for: a missing file or column, a path that is no regular file (a
        device, a FIFO), a file over 512 MiB or 2 million rows, a header or
        line over 1 MiB, binary or compressed data, a row with more fields than
        the header, a used column named twice in the header, two signals mapped
        to one column, an empty file or header only, a non-numeric or infinite
        cell, a gap of empty cells longer than 3 rows or 0.5 s (or at the
        start/end of the log), an empty, duplicate or decreasing
        time stamp, a logging gap over 1.0 s, a log shorter than ``min_duration``
        or 50 rows, a gear that changes or does not exist, and values implausible
        for the declared unit (engine or transmission speed above 450 rad/s,
        wheel speed above 150 rad/s, a speed below -5 rad/s, |torque| above
        10000 Nm; for a plant whose config gives ``speed_limit`` (a bench), a
        |speed| above it instead). A bench config's optional signals
        (``Vehicle.optional_signals``) may be absent: a speed is then NaN, the
        friction torque 0; a plant with one ratio needs no gear.

    Notes
    -----
    Gap policy: a run of at most 3 empty cells whose interval from the good
    sample before to the good sample after is at most 0.5 s is bridged by
    linear interpolation in time; longer runs are an error naming the column
    and the time range (see the module docstring for why).
    """
    p = Path(path)
    name = str(path)
    if vehicle is None or isinstance(vehicle, (str, os.PathLike)):
        vehicle = load_vehicle(vehicle)
    cmap = (_complete_columns(columns, "column map") if columns is not None
            else _complete_columns(vehicle.columns, f"vehicle {vehicle.name}"))
    from . import mdf
    from .drive import is_long_header, read_drive

    own_clocks = mdf.is_mdf(p) or (recording is not None and (recording.dbc or recording.j1939))
    table = None
    if not own_clocks and segment is None:
        table = _open_table(p, name)
        own_clocks = is_long_header(table[1])
    if own_clocks or segment is not None:
        drive = read_drive(name, vehicle, cmap, recording)
        a, b = segment if segment is not None else (None, None)
        return drive.to_log(vehicle, t0=a, t1=b, gear=gear, min_duration=min_duration)
    if gear is not None:
        try:
            gear = vehicle.check_gear(gear)
        except ConfigError:
            raise InputError(
                f"{name}: gear {gear} (from --gear) does not exist for vehicle "
                f"{vehicle.name!r} (gears {vehicle.gears[0]}-{vehicle.gears[-1]})"
            ) from None

    wanted = [cmap[s].column for s in REQUIRED]
    gear_col = cmap["gear"].column
    _one_column_per_signal(cmap, gear is None, name,
                           "the column map" if columns is not None
                           else f"the column map of vehicle {vehicle.name!r}")
    is_csv, header, sep = table          # read once, above
    note_input(p)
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
    sha = _scan_csv(p, name, sep, len(header))[0] if is_csv else _sha256(p)
    df = _read_frame(p, name, is_csv, header, sep, use)
    if len(df) == 0:
        raise InputError(f"{name}: the file has a header but no data rows")

    where = _Where(name, is_csv)
    tspec = cmap["time"]
    t = _numeric(df[tspec.column], name, tspec.column, where,
                 hint=f"Time stamps must be numbers in {' or '.join(UNITS['time'])} "
                      f"(declare the unit in a column map, --columns FILE)")
    where.time = t * tspec.factor
    raw = {s: _numeric(df[cmap[s].column], name, cmap[s].column, where)
           for s in BRIDGED if s not in absent}
    gear_raw = (_numeric(df[gear_col], name, gear_col, where,
                         hint="Fix the cell, or pass --gear G to ignore the gear column")
                if gear is None else None)

    t = t * tspec.factor
    _check_time(t, tspec.column, tspec.unit, name, where)
    n = t.size
    duration = float(t[-1] - t[0])
    if n < MIN_ROWS or duration < min_duration:
        raise InputError(
            f"{name}: the log is too short to fit: {n} rows over {duration:.2f} s "
            f"(time {t[0]:.3f}-{t[-1]:.3f} s); at least {MIN_ROWS} rows and "
            f"{min_duration:g} s are needed. Use a longer log."
        )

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

    if gear is None:
        gear = _gear(gear_raw, gear_col, name, where, vehicle)
    return Log(path=name, sha256=sha, time=t, gear=int(gear), warnings=warnings,
               **signals)


def _one_column_per_signal(cmap: dict[str, ColumnSpec], with_gear: bool, name: str,
                           source: str) -> None:
    """Two signals read from one column (a copy-paste slip in a column map) is an error."""
    signals = list(REQUIRED) + (["gear"] if with_gear else [])
    by_column: dict[str, str] = {}
    for sig in signals:
        col = cmap[sig].column
        if col in by_column:
            raise InputError(
                f"{name}: {source} reads signals {by_column[col]} and {sig} from the same "
                f"column {col!r}; each signal needs its own column. Fix the column map."
            )
        by_column[col] = sig
