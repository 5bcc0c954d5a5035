"""The summary table of a batch folder: one row per log, merged across runs."""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ..atomic import atomic_write
from ..errors import InputError
from ..models import OUTPUT_NAMES

#: file names of the summary table in the output folder
SUMMARY_PARQUET = "summary.parquet"
SUMMARY_CSV = "summary.csv"


_LEAD = ["file", "group", "params_file", "vehicle", "gear", "model", "status", "error",
         "error_type", "cached"]
_TAIL = (["load", "load_std", "road_slope_percent"]
         + [f"fit_{t}_{c}" for t in ("est", "val") for c in OUTPUT_NAMES]
         + ["cost_per_sample_est", "cost_per_sample_val", "solver_status", "iterations",
            "solver_wall_s", "wall_s", "cpu_s", "sha256", "settings_hash", "warnings"])


def summary_frame(rows: Sequence[dict]) -> pd.DataFrame:
    """The summary table: fixed columns first, then ``NAME``/``NAME_std`` per parameter."""
    params: list[str] = []
    for r in rows:
        for k in r:
            if k not in _LEAD and k not in _TAIL and not k.endswith("_std") and k not in params:
                params.append(k)
    cols = _LEAD + [c for n in params for c in (n, f"{n}_std")] + _TAIL
    df = pd.DataFrame([{c: r.get(c) for c in cols} for r in rows], columns=cols)
    df["gear"] = pd.array(df["gear"], dtype="Int64")
    df["iterations"] = pd.array(df["iterations"], dtype="Int64")
    df["cached"] = df["cached"].fillna(False).astype(bool)
    for c in ("file", "group", "params_file", "vehicle", "model", "status", "error",
              "error_type", "solver_status", "sha256", "settings_hash", "warnings"):
        df[c] = df[c].astype("string")
    for c in cols:
        if c in params or c.endswith("_std") or c in _TAIL[:3] or c.startswith(
                ("fit_", "cost_per_sample")) or c in ("solver_wall_s", "wall_s", "cpu_s"):
            df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    return df


def parameter_names(df: pd.DataFrame) -> list[str]:
    """The parameter columns of a summary table (those with a ``_std`` partner)."""
    return [c for c in df.columns if c not in _LEAD and c not in _TAIL
            and not c.endswith("_std") and f"{c}_std" in df.columns]


def write_summary(df: pd.DataFrame, out_dir: str | os.PathLike[str],
                  merge: bool = True) -> tuple[Path, Path]:
    """Write ``summary.parquet`` and ``summary.csv`` atomically into ``out_dir``.

    With ``merge`` the rows already in the folder's summary are kept, except
    those of the logs and params files in ``df`` (which replace them); reading,
    merging and writing happen under an exclusive lock on the folder, so that
    batches running at the same time into one folder lose no rows. The files
    get the permissions of a plain ``open()`` (0666 less the umask).

    Returns
    -------
    tuple of Path
        The Parquet and the CSV file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pq, csv = out / SUMMARY_PARQUET, out / SUMMARY_CSV
    with folder_lock(out):
        table = merge_summaries(_existing_summary(out), df) if merge else df
        atomic_write(pq, lambda tmp: table.to_parquet(tmp, index=False))
        atomic_write(csv, lambda tmp: table.to_csv(tmp, index=False, lineterminator="\n"))
    return pq, csv


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str]) -> Iterator[None]:
    """An exclusive advisory lock (``flock``) on ``folder`` itself: no lock file is left."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _existing_summary(out: Path) -> pd.DataFrame | None:
    for p in (out / SUMMARY_PARQUET, out / SUMMARY_CSV):
        if not p.is_file():
            continue
        try:
            df = pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
        except Exception:  # noqa: BLE001 - an unreadable old summary holds nothing to keep
            continue
        if {"file", "status"} <= set(df.columns):
            return df
    return None


def _key(path: Any) -> str | None:
    if path is None or _isna(path):
        return None
    return os.path.realpath(str(path))


def _plain_row(r: dict) -> dict:
    return {k: (None if _isna(v) else v) for k, v in r.items()}


def merge_summaries(old: pd.DataFrame | None, new: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``old`` whose log and params file are not in ``new``, then ``new``."""
    if old is None or old.empty:
        return new
    files = {_key(f) for f in new["file"]}
    params = {_key(f) for f in new["params_file"]} - {None} if "params_file" in new else set()
    keep = [r for r in old.to_dict("records")
            if _key(r.get("file")) not in files and _key(r.get("params_file")) not in params]
    if not keep:
        return new
    return summary_frame([_plain_row(r) for r in keep]
                         + [_plain_row(r) for r in new.to_dict("records")])


def read_summary(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a batch summary: a folder (its summary.parquet, else summary.csv) or a file.

    Raises
    ------
    InputError
        No summary there, or one that is not a batch summary.
    """
    p = Path(path)
    if p.is_dir():
        cand = [p / SUMMARY_PARQUET, p / SUMMARY_CSV]
        found = next((c for c in cand if c.is_file()), None)
        if found is None:
            raise InputError(f"{p}: no {SUMMARY_PARQUET} or {SUMMARY_CSV} in this folder; "
                             f"run `drvid fit-batch LOGS --out-dir {p}` first")
        p = found
    elif not p.is_file():
        raise InputError(f"{p}: no such folder or summary file")
    try:
        if p.suffix.lower() in (".parquet", ".pq"):
            df = pd.read_parquet(p)
        else:
            df = pd.read_csv(p)
    except Exception as exc:  # noqa: BLE001 - pandas/pyarrow raise many types
        raise InputError(f"{p}: cannot read the summary table ({exc})") from None
    missing = [c for c in ("file", "status", "gear", "vehicle") if c not in df.columns]
    if missing:
        raise InputError(f"{p}: not a drvid fit-batch summary (no column {missing[0]!r})")
    return df


def _isna(v: Any) -> bool:
    try:
        return bool(pd.isna(v))
    except (TypeError, ValueError):
        return False
