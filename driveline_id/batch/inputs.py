"""Which logs a batch fits: paths, folders and globs, grouping for joint fits, file names."""

from __future__ import annotations

import glob
import hashlib
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InputError
from ..log_table import file_sha256 as file_sha256  # the batch's hashes are the logs'
from ..logs import TABLE_SUFFIXES

#: log files picked up from a folder: the tables (an MDF4 recording may need a decoder,
#: --j1939 or --dbc, that a batch does not take)
FOLDER_SUFFIXES = TABLE_SUFFIXES

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def expand_inputs(items: Sequence[str], exclude: str | os.PathLike[str] | None = None
                  ) -> tuple[list[str], list[str]]:
    """Log files named by ``items``: paths, folders (their CSV/Parquet files) or globs.

    Returns ``(paths, notes)``: the files in the order given (globs and folders
    sorted), without duplicates and without files under ``exclude`` (the output
    folder), and a note for each pattern that matched nothing. A path that does
    not exist and is no pattern is kept, so that its fit fails with a message.

    Raises
    ------
    InputError
        Nothing at all matched.
    """
    out: list[str] = []
    notes: list[str] = []
    seen: set[str] = set()
    skip = Path(exclude).resolve() if exclude is not None else None

    def add(p: str) -> None:
        key = os.path.realpath(p)
        if key in seen:
            return
        if skip is not None and Path(key).is_relative_to(skip):
            return
        seen.add(key)
        out.append(p)

    for item in items:
        item = str(item)
        if os.path.isdir(item):
            found = sorted(str(p) for p in Path(item).iterdir()
                           if p.is_file() and p.suffix.lower() in FOLDER_SUFFIXES)
            if not found:
                notes.append(f"{item}: no .csv, .tsv or .parquet files in this folder")
            for p in found:
                add(p)
        elif glob.has_magic(item):
            found = sorted(p for p in glob.glob(item, recursive=True) if os.path.isfile(p))
            if not found:
                notes.append(f"{item}: the pattern matches no file")
            for p in found:
                add(p)
        else:
            add(item)
    if not out:
        raise InputError("no log files to fit: " + ("; ".join(notes) if notes else
                                                    "name log files, folders or patterns"))
    return out, notes


@dataclass(frozen=True)
class GroupBy:
    """How logs are grouped for joint fits: by a column or by a file-name regex."""

    kind: str                     # "column" or "regex"
    column: str | None = None
    pattern: re.Pattern | None = None

    @classmethod
    def parse(cls, text: str) -> GroupBy:
        """A regex with exactly one group is a file-name regex, anything else a column.

        Raises
        ------
        InputError
            A regex with more than one group.
        """
        try:
            rx = re.compile(text)
        except re.error:
            rx = None
        if rx is not None and rx.groups == 1:
            return cls("regex", pattern=rx)
        if rx is not None and rx.groups > 1:
            raise InputError(f"--group-by {text!r}: a file-name regex needs exactly one group "
                             f"(it has {rx.groups}); use (?:...) for the others")
        return cls("column", column=text)

    def describe(self) -> str:
        return (f"column {self.column!r}" if self.kind == "column"
                else f"file-name regex {self.pattern.pattern!r}")

    def key(self, path: str) -> str:
        """The group of one log.

        Raises
        ------
        InputError
            The regex does not match, or the column is missing, empty or not
            constant in the log.
        """
        if self.kind == "regex":
            m = self.pattern.search(Path(path).name) or self.pattern.search(
                Path(path).as_posix())
            if m is None or m.group(1) is None or m.group(1) == "":
                raise InputError(f"{path}: the file name does not match --group-by regex "
                                 f"{self.pattern.pattern!r}; rename the file or widen the regex")
            return m.group(1)
        return _column_key(path, self.column)


def _column_key(path: str, column: str) -> str:
    from ..logs import _open_table

    p = Path(path)
    is_csv, header, sep = _open_table(p, path)
    if column not in header:
        shown = ", ".join(repr(c) for c in header[:20])
        raise InputError(f"{path}: no column {column!r} for --group-by (columns: {shown})")
    try:
        if is_csv:
            s = pd.read_csv(p, sep=sep, encoding="utf-8-sig", skipinitialspace=True,
                            usecols=lambda c: str(c).strip() == column).iloc[:, 0]
        else:
            s = pd.read_parquet(p, columns=[column])[column]
    except Exception as exc:  # noqa: BLE001 - pandas/pyarrow raise many types
        raise InputError(f"{path}: cannot read column {column!r} for --group-by ({exc})"
                         ) from None
    vals = pd.unique(s.dropna())
    if len(vals) == 0:
        raise InputError(f"{path}: column {column!r} (--group-by) is empty")
    if len(vals) > 1:
        shown = ", ".join(_key_text(v) for v in vals[:5])
        first = int(np.flatnonzero((s != s.dropna().iloc[0]).to_numpy())[0])
        raise InputError(f"{path}: column {column!r} (--group-by) is not constant (values "
                         f"{shown}; first change at row {first + 1}); a log must belong to "
                         f"one group, split the file")
    return _key_text(vals[0])


def _key_text(v: Any) -> str:
    if isinstance(v, (float, np.floating)) and float(v).is_integer():
        return str(int(v))
    return str(v).strip()


def _unique_names(keys: Sequence[str], sources: Sequence[str]) -> list[str]:
    """File-system-safe names for ``keys``; clashes get a short hash of their source."""
    base = [(_SAFE.sub("_", k).strip("._") or "log") for k in keys]
    count: dict[str, int] = {}
    for b in base:
        count[b.lower()] = count.get(b.lower(), 0) + 1
    out = []
    for b, src in zip(base, sources, strict=True):
        if count[b.lower()] > 1:
            b = f"{b}-{hashlib.sha1(src.encode()).hexdigest()[:8]}"
        out.append(b)
    return out
