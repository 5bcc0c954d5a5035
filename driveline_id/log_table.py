"""Reading a drive log's raw table: the file, its format, its header and its cells.

A log is a regular file of CSV (UTF-8, delimiter ``,``, ``;`` or tab, from the
header) or Parquet (recognised by its ``PAR1`` magic). The reading limits keep a
file that is no log (a device, a compressed or binary file, a huge line) from
exhausting the memory or blocking; each is an :class:`~driveline_id.errors.InputError`
naming the file and the line.

A log whose used columns hold only numbers (a CSV of plain decimal numbers, a Parquet
file of integer and float columns) is read by numpy or pyarrow into
:class:`PlainColumns`; any other (text cells, empty CSV cells, quotes, other column
types) by pandas, whose import alone takes longer than the fit of a 60 s log. Both
routes give the same values bit for bit.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError, shorten

if TYPE_CHECKING:
    import pandas as pd

#: reading limits: a log is a table of numbers, so a longer header or line, a bigger
#: file or more rows is no log (or needs cutting) and must not exhaust the memory
MAX_HEADER_BYTES = 1 << 20     # 1 MiB: about 20000 column names
MAX_LINE_BYTES = 1 << 20       # 1 MiB per data line
MAX_LOG_BYTES = 512 << 20      # 512 MiB per file
MAX_LOG_ROWS = 2_000_000       # 55 h at the thesis's 10 Hz logging

#: a CSV log up to this size whose data hold only plain numbers is read without pandas
#: (whose import alone takes longer than reading a 60 s log); larger or other logs by pandas
PLAIN_CSV_MAX_BYTES = 64 << 20
#: the bytes of a plain number's cell, besides the delimiter: digits, sign, point, exponent
_PLAIN_BYTES = b"0123456789+-.eE \r\n"

_PARQUET_MAGIC = b"PAR1"
_GZIP_MAGIC = b"\x1f\x8b"
_SCAN_CHUNK = 4 << 20
_PARQUET_SUFFIXES = (".parquet", ".pq", ".parq")
#: names of the logs drvid reads: tables (CSV/TSV, Parquet) and MDF4 recordings; other
#: names are read by their contents
TABLE_SUFFIXES = (".csv", ".tsv", *_PARQUET_SUFFIXES)
MDF_SUFFIXES = (".mf4", ".mdf")
LOG_SUFFIXES = (*TABLE_SUFFIXES, *MDF_SUFFIXES)


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks (``data.sha256`` of a params
    file; fit-batch compares it to skip unchanged logs)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


#: the name the readers use
_sha256 = file_sha256


def _is_parquet(path: Path, head: bytes) -> bool:
    """Whether the file starts with the Parquet magic; a .parquet name without it is an error."""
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
    nl_b = 10
    carry = b""
    done = 0                                  # complete lines before ``carry``

    def check(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, first_line: int) -> None:
        _check_lines(arr, starts, ends, first_line, name, sep, n_fields)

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


def _check_lines(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, first_line: int,
                 name: str, sep: str, n_fields: int) -> None:
    """Check the lines ``arr[starts[k]:ends[k]]`` (bytes; the first is file line
    ``first_line + 1``): none longer than :data:`MAX_LINE_BYTES`, none after the header
    with more than ``n_fields`` fields."""
    sepb, quote_b = ord(sep), ord('"')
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
        fields = int(counts[k]) + 1
        if q[ends[k]] - q[starts[k]]:
            # a quoted field may hold the delimiter: count the fields properly
            text = bytes(arr[starts[k]:ends[k]]).decode("utf-8", "replace")
            fields = _quoted_fields(text, sep, fields)
        if fields > n_fields:
            line = int(lines[k])
            raise InputError(
                f"{name}, line {line} (row {line - 1}): {fields} fields, but the header "
                f"has {n_fields} (delimiter {sep!r}); a value too many or a header name "
                f"missing shifts the columns. Fix the line or the header."
            )


def _quoted_fields(text: str, sep: str, unquoted: int) -> int:
    """Fields of a CSV line with quotes; ``unquoted`` (delimiters + 1) if it does not parse."""
    try:
        return len(next(csv.reader([text.rstrip("\r")], delimiter=sep)))
    except csv.Error:
        return unquoted


class PlainColumns:
    """The columns of a log of plain numbers, by header name (float64 arrays, NaN for an
    empty cell).

    The part of a pandas DataFrame that the signal checks read: ``len`` (data rows),
    ``columns`` and ``frame[name]``.
    """

    def __init__(self, names: Sequence[str], values: Sequence[np.ndarray]) -> None:
        self.columns = list(names)
        self._values = {c: np.ascontiguousarray(v, dtype=np.float64)
                        for c, v in zip(self.columns, values, strict=True)}
        self._rows = len(values[0]) if len(values) else 0

    def __len__(self) -> int:
        return self._rows

    def __getitem__(self, name: str) -> np.ndarray:
        return self._values[name]


def _read_plain_csv(path: Path, sep: str, header: list[str], idx: list[int]
                    ) -> PlainColumns | None:
    """The columns ``idx`` of a CSV log whose data lines hold only plain numbers, or
    None when the log is anything else (text, empty cells, quotes, blank lines, ``\\r``
    line ends, more than :data:`PLAIN_CSV_MAX_BYTES`): those are read by pandas, whose
    reading the checks' messages describe.

    The values are the correctly rounded float64 of each cell; every data line must
    give a row (a blank line or an empty cell makes the log not plain).
    """
    try:
        if os.stat(path).st_size > PLAIN_CSV_MAX_BYTES:
            return None
        data = path.read_bytes()
    except OSError:
        return None
    start = data.find(b"\n") + 1
    body = data[start:].rstrip(b" \t\r\n")
    if not start or not body:
        return None
    allowed = np.zeros(256, dtype=bool)
    allowed[np.frombuffer(_PLAIN_BYTES + sep.encode(), dtype=np.uint8)] = True
    if not allowed[np.frombuffer(body, dtype=np.uint8)].all():
        return None
    if body.count(b"\r") != body.count(b"\r\n"):
        return None
    rows = body.count(b"\n") + 1
    try:
        values = np.loadtxt(io.StringIO(body.decode("ascii")), delimiter=sep,
                            usecols=idx, ndmin=2, comments=None, dtype=np.float64)
    except ValueError:
        return None
    if values.shape[0] != rows:            # a blank line skipped
        return None
    return PlainColumns([header[i] for i in idx], list(values.T))


def _read_plain_parquet(path: Path, use: list[str]) -> PlainColumns | None:
    """The columns ``use`` of a Parquet log if every one holds integers or floats (nulls
    as NaN), else None: other types (text, true/false, time stamps) are read by pandas,
    whose types the checks' messages name."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.ParquetFile(path).read(columns=use)
        columns = [table.column(c) for c in use]
    except (OSError, ValueError, KeyError, pa.ArrowException):
        return None
    if not all(pa.types.is_integer(c.type) or pa.types.is_floating(c.type) for c in columns):
        return None
    return PlainColumns(use, [_chunked_values(c) for c in columns])


def _chunked_values(column) -> np.ndarray:
    """A pyarrow integer or float column as float64, NaN for a null, from its buffers
    (pyarrow's own conversions import pandas)."""
    import pyarrow as pa

    t = column.type
    kind = "f" if pa.types.is_floating(t) else "i" if pa.types.is_signed_integer(t) else "u"
    dtype = np.dtype(f"{kind}{t.bit_width // 8}")
    parts = []
    for chunk in column.chunks:
        validity, data = chunk.buffers()[:2]
        n, off = len(chunk), chunk.offset
        if data is None:                   # no values at all: every cell null
            parts.append(np.full(n, np.nan))
            continue
        values = np.frombuffer(data, dtype=dtype, count=n, offset=off * dtype.itemsize)
        values = values.astype(np.float64)
        if chunk.null_count:
            bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
            values[bits[off:off + n] == 0] = np.nan
        parts.append(values)
    return np.concatenate(parts) if parts else np.zeros(0)


def _read_frame(path: Path, name: str, is_csv: bool, header: list[str], sep: str,
                use: list[str], text: bool = False) -> pd.DataFrame | PlainColumns:
    """Read the columns ``use`` (all present in ``header``) of a CSV or Parquet log;
    ``text``: a column is read as text even if its cells are numbers (a DataFrame)."""
    # read by position so that header names with stray spaces still match
    idx = sorted(header.index(c) for c in use) if is_csv else []
    plain = (None if text else _read_plain_csv(path, sep, header, idx) if is_csv else
             _read_plain_parquet(path, use))
    if plain is not None:
        return plain
    import pandas as pd

    try:
        if is_csv:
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
