"""Fleet scale: many fits on a dask cluster, a summary table, fleet statistics.

``drvid fit-batch`` and ``drvid summarize`` are thin layers over this module.

Batch
-----
* :func:`expand_inputs` turns paths, directories and glob patterns into a list
  of log files.
* :func:`plan_batch` groups the logs into fit tasks (one per log, or one per
  group of ``--group-by``: a column of the logs that is constant per log, or a
  file-name regex with one group), names a params file for each in the output
  folder and decides which tasks can be skipped: a task is skipped when its
  params file records the same log hashes (``data.sha256``) and the same
  settings hash (``batch.settings_hash``).
* :func:`fit_task` is what a worker runs: :func:`~driveline_id.pipeline.run_fit`
  and :func:`~driveline_id.pipeline.params_document`, the params file written
  atomically, and a small summary dict returned. It never raises: the message
  of a failed fit is recorded in the summary.
* :func:`run_batch` runs the tasks on ``dask.distributed`` (a
  :class:`~distributed.LocalCluster` of single-threaded worker processes by
  default, or an existing scheduler) and writes ``summary.parquet`` and
  ``summary.csv`` with one row per log.
* The summary of a folder is merged (:func:`write_summary`): a run replaces the
  rows of the logs and params files it fitted and keeps the others, under an
  exclusive lock on the folder, so two batches into one ``--out-dir`` (one
  after the other or at the same time) leave one row per log of both.

Workers read the logs and write the params files themselves, so with an
external scheduler every worker must see the same file system paths.

Fleet statistics
----------------
:func:`fleet_statistics` gives, per vehicle and gear, the median, quartiles,
IQR, minimum and maximum of each parameter over the fits (a group fitted jointly
counts once), and flags outliers with a robust rule, the modified z-score of
Iglewicz and Hoaglin with the estimate's own uncertainty added to the scale:
``|x - median| > 3.5 * sqrt((1.4826 MAD)^2 + std^2)``, in groups of at least
five fits (with precise estimates this is ``|x - median| > 3.5 * 1.4826 *
MAD``). :func:`plot_fleet` draws the distributions.
"""

from __future__ import annotations

import contextlib
import fcntl
import glob
import hashlib
import importlib
import json
import logging
import math
import os
import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from .atomic import atomic_write
from .errors import DrvidError, InputError
from .logs import TABLE_SUFFIXES
from .models import OUTPUT_NAMES
from .params import entry_value, value_entry, write_yaml_atomic
from .pipeline import Settings, params_document, run_fit

#: file names of the summary table in the output folder
SUMMARY_PARQUET = "summary.parquet"
SUMMARY_CSV = "summary.csv"
#: how long a batch waits for the first worker of an external scheduler [s]
WAIT_FOR_WORKERS_S = 60.0
#: log files picked up from a folder: the tables (an MDF4 recording may need a decoder,
#: --j1939 or --dbc, that a batch does not take)
FOLDER_SUFFIXES = TABLE_SUFFIXES
#: robust outlier rule: |x - median| > OUTLIER_Z * MAD_SCALE * MAD
OUTLIER_Z = 3.5
MAD_SCALE = 1.4826
#: fleet statistics need at least this many fits for outlier flags (with fewer the
#: MAD is the distance to a neighbour and flags half of any spread)
MIN_FOR_OUTLIERS = 5
#: the rule in words, for tables and plots
RULE = (f"|x - median| > {OUTLIER_Z} * sqrt(({MAD_SCALE} MAD)^2 + std^2), "
        f"groups of at least {MIN_FOR_OUTLIERS} fits")

#: failures that a re-run with the same log and settings would repeat: not retried
#: (without --force); an unexpected error or a lost worker is retried
RETRY_FREE_ERRORS = ("InputError", "ConfigError", "ModelError", "SolverError")

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# inputs, grouping, naming
# --------------------------------------------------------------------------------------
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
    from .logs import _open_table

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


# --------------------------------------------------------------------------------------
# hashes
# --------------------------------------------------------------------------------------
def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (as ingestion records it in ``data.sha256``)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def settings_hash(settings: Settings) -> str:
    """A short hash of everything besides the logs that decides a fit's result.

    The fit options of :class:`~driveline_id.pipeline.Settings`, and the
    contents of a vehicle config file and a column map file (not only their
    names), so that editing one refits.
    """
    from .vehicle import DEFAULT_VEHICLE

    d = asdict(settings)
    d["vehicle"] = d["vehicle"] or DEFAULT_VEHICLE
    d["free"] = sorted(d["free"])
    # a time limit does not change a fit that finishes; an unset cut is no setting
    d.pop("max_time", None)
    if not d.get("auto_filter"):
        d.pop("auto_filter", None)
    if d.get("max_duration") is None:
        d.pop("max_duration", None)
    for key in ("vehicle", "columns"):
        v = d.get(key)
        if v and os.path.isfile(v):
            d[f"{key}_sha256"] = file_sha256(v)
    text = json.dumps(d, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------
# plan
# --------------------------------------------------------------------------------------
@dataclass
class Task:
    """One fit: a log, or a group of logs fitted jointly."""

    name: str                     # params file stem
    group: str | None             # group key (None: one log per task)
    files: list[str]
    params_file: str
    sha256: list[str | None] = field(default_factory=list)


@dataclass
class Plan:
    """What a batch will do."""

    settings: Settings
    settings_hash: str
    out_dir: str
    tasks: list[Task]             # to fit
    cached: list[dict]            # summary rows of skipped tasks (unchanged)
    failed: list[dict]            # summary rows of logs that could not be grouped
    notes: list[str]
    tasks_cached: int = 0         # tasks skipped (unchanged since the last run)

    @property
    def n_logs(self) -> int:
        return (sum(len(t.files) for t in self.tasks) + len(self.cached) + len(self.failed))


def plan_batch(paths: Sequence[str], settings: Settings, out_dir: str | os.PathLike[str],
               group_by: str | GroupBy | None = None, force: bool = False) -> Plan:
    """Group ``paths`` into tasks, name their params files, find the unchanged ones.

    Parameters
    ----------
    paths
        Log files (see :func:`expand_inputs`).
    settings
        Fit settings shared by every task.
    out_dir
        Folder of the params files and the summary.
    group_by
        None (one fit per log), a column name or a file-name regex with one group.
    force
        Refit even where the params file is up to date.
    """
    sh = settings_hash(settings)
    out = Path(out_dir)
    gb = GroupBy.parse(group_by) if isinstance(group_by, str) else group_by
    failed: list[dict] = []
    if gb is None:
        keys = [(Path(p).stem, None, [p]) for p in paths]
    else:
        groups: dict[str, list[str]] = {}
        for p in paths:
            try:
                k = gb.key(p)
            except DrvidError as exc:
                failed.append(failed_row(p, None, str(exc), settings, sh))
                continue
            groups.setdefault(k, []).append(p)
        keys = [(k, k, sorted(v)) for k, v in sorted(groups.items())]
    names = _unique_names([k for k, _, _ in keys], ["\n".join(f) for _, _, f in keys])
    previous = {} if force else _previous_failures(out, sh)
    tasks: list[Task] = []
    cached: list[dict] = []
    for name, (_, group, files) in zip(names, keys, strict=True):
        pf = str(out / f"{name}.yaml")
        hashes = []
        for f in files:
            try:
                hashes.append(file_sha256(f))
            except OSError:
                hashes.append(None)
        task = Task(name, group, list(files), pf, hashes)
        rows = None if force else (_up_to_date(task, sh)
                                   or _failed_before(task, previous))
        if rows is not None:
            cached.extend(rows)
        else:
            tasks.append(task)
    return Plan(settings, sh, str(out), tasks, cached, failed, [],
                tasks_cached=len(keys) - len(tasks))


def _previous_failures(out: Path, sh: str) -> dict[str, dict]:
    """Rows of the last summary in ``out`` that failed with a data, model or solver
    error under the same settings (they would fail again), by file."""
    p = out / SUMMARY_PARQUET
    if not p.is_file():
        return {}
    try:
        df = pd.read_parquet(p)
    except Exception:  # noqa: BLE001 - an unreadable old summary is just ignored
        return {}
    need = {"file", "status", "sha256", "settings_hash", "error_type"}
    if not need <= set(df.columns):
        return {}
    sel = df[(df["status"] == "failed") & (df["settings_hash"] == sh)
             & df["error_type"].isin(RETRY_FREE_ERRORS) & df["sha256"].notna()]
    rows = {}
    for r in sel.to_dict("records"):
        rows[str(r["file"])] = {k: (None if _isna(v) else v) for k, v in r.items()}
    return rows


def _isna(v: Any) -> bool:
    try:
        return bool(pd.isna(v))
    except (TypeError, ValueError):
        return False


def _failed_before(task: Task, previous: dict[str, dict]) -> list[dict] | None:
    """The previous failed rows of every log of ``task`` if none of them changed."""
    rows = []
    for f, h in zip(task.files, task.sha256, strict=True):
        r = previous.get(str(f))
        if r is None or h is None or r.get("sha256") != h or r.get("group") != task.group:
            return None
        rows.append({**r, "cached": True, "params_file": task.params_file})
    return rows


def _up_to_date(task: Task, sh: str) -> list[dict] | None:
    """Summary rows from the task's params file if it is up to date, else None."""
    if None in task.sha256 or not os.path.isfile(task.params_file):
        return None
    try:
        with open(task.params_file, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError):
        return None
    if not isinstance(doc, dict):
        return None
    batch = doc.get("batch") or {}
    data = doc.get("data") or {}
    if batch.get("settings_hash") != sh or list(data.get("sha256") or []) != task.sha256:
        return None
    try:
        rows = rows_from_doc(doc, task.params_file, group=task.group,
                             wall_s=batch.get("wall_s"), cpu_s=batch.get("cpu_s"), cached=True)
    except (KeyError, TypeError, IndexError, ValueError):
        return None
    # report the paths as given now (the logs may have been named differently before)
    if len(rows) != len(task.files):
        return None
    for r, f in zip(rows, task.files, strict=True):
        r["file"] = f
    return rows


# --------------------------------------------------------------------------------------
# the task a worker runs
# --------------------------------------------------------------------------------------
def fit_task(task: Task, settings: Settings, settings_hash_: str) -> dict:
    """Fit one task and write its params file; never raises.

    Returns
    -------
    dict
        ``{"name", "files", "status": "ok"|"failed", "error", "wall_s", "rows"}``
        with one summary row per log.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        res, logs, vals, veh = run_fit(task.files, settings)
        doc = params_document(res, logs, vals, veh, settings)
        if len(logs) > 1 and len({lg.gear for lg in logs}) > 1:
            # logs of several gears: each trial has its own lumped parameters
            names = list(doc["parameters"])
            for d, tr in enumerate(doc["trials"]):
                tr["parameters"] = {n: value_entry(res.values[d][n], res.std[d].get(n, 0.0))
                                    for n in names}
        wall = round(time.perf_counter() - t0, 3)
        cpu = round(time.process_time() - c0, 3)
        doc["batch"] = {"settings_hash": settings_hash_, "group": task.group, "wall_s": wall,
                        "cpu_s": cpu, "warnings": [list(lg.warnings) for lg in logs]}
        what = f"group {task.group!r}: " if task.group is not None else ""
        write_yaml_atomic(task.params_file, doc,
                          header=f"drvid fit-batch: {res.model_name} on {what}"
                                 f"{', '.join(str(f) for f in task.files)}")
        rows = rows_from_doc(doc, task.params_file, group=task.group, wall_s=wall,
                             cpu_s=cpu, cached=False)
        return {"name": task.name, "files": task.files, "status": "ok", "error": "",
                "wall_s": wall, "rows": rows}
    except Exception as exc:  # noqa: BLE001 - a failed log must not stop the batch
        if isinstance(exc, DrvidError):
            msg, kind = str(exc), type(exc).__name__
        else:
            msg, kind = f"unexpected error {type(exc).__name__}: {exc}", "unexpected"
        return task_failed(task, msg, settings, settings_hash_, time.perf_counter() - t0,
                           error_type=kind)


def task_failed(task: Task, message: str, settings: Settings, sh: str,
                wall_s: float | None = None, error_type: str = "unexpected") -> dict:
    """The result of a task that failed with ``message`` (every log of it failed)."""
    rows = [failed_row(f, task.group, message, settings, sh, wall_s=wall_s,
                       sha256=h, params_file=task.params_file, error_type=error_type)
            for f, h in zip(task.files, task.sha256 or [None] * len(task.files), strict=True)]
    return {"name": task.name, "files": task.files, "status": "failed", "error": message,
            "wall_s": wall_s, "rows": rows}


def failed_row(file: str, group: str | None, message: str, settings: Settings, sh: str,
               wall_s: float | None = None, sha256: str | None = None,
               params_file: str | None = None, error_type: str = "InputError") -> dict:
    """A summary row of a log that failed."""
    if sha256 is None:
        try:
            sha256 = file_sha256(file)
        except OSError:
            sha256 = None
    return {"file": str(file), "group": group, "params_file": params_file,
            "vehicle": _vehicle_name(settings.vehicle), "gear": settings.gear,
            "model": settings.model, "status": "failed", "error": message,
            "error_type": error_type, "cached": False,
            "wall_s": wall_s, "sha256": sha256, "settings_hash": sh}


def _vehicle_name(v: str | None) -> str:
    from .vehicle import DEFAULT_VEHICLE

    if not v:
        return DEFAULT_VEHICLE
    return Path(v).stem if Path(v).suffix in (".yaml", ".yml") else str(v)


def rows_from_doc(doc: dict, params_file: str, group: str | None = None,
                  wall_s: float | None = None, cpu_s: float | None = None,
                  cached: bool = False) -> list[dict]:
    """One summary row per log of a params document (a joint fit's times on each)."""
    files = list(doc["data"]["files"])
    hashes = list(doc["data"].get("sha256") or [None] * len(files))
    trials = doc.get("trials") or [{
        "file": files[0], "gear": doc["gear"], "load": doc["load"],
        "road_slope_percent": doc.get("road_slope_percent"), "fit": doc["fit"]}]
    model = "+".join([doc["model"], *(doc.get("effects") or [])])
    solver = doc.get("solver") or {}
    sh = (doc.get("batch") or {}).get("settings_hash")
    warnings = (doc.get("batch") or {}).get("warnings") or []
    rows = []
    for d, tr in enumerate(trials):
        params = tr.get("parameters") or doc["parameters"]
        r: dict[str, Any] = {
            "file": str(tr.get("file", files[d])), "group": group,
            "params_file": str(params_file), "vehicle": _vehicle_name(doc.get("vehicle")),
            "gear": int(tr["gear"]), "model": model, "status": "ok", "error": "",
            "error_type": "", "cached": bool(cached),
        }
        for n, e in params.items():
            r[n] = float(entry_value(e))
            r[f"{n}_std"] = float(e.get("std") or 0.0)
        ld = tr["load"]
        r["load"] = float(entry_value(ld))
        r["load_std"] = float(ld.get("std") or 0.0)
        # a plant that is no truck has no road (NaN in the table)
        slope = tr.get("road_slope_percent")
        r["road_slope_percent"] = float("nan") if slope is None else float(slope)
        for part, tag in (("estimation", "est"), ("validation", "val")):
            f = (tr.get("fit") or {}).get(part)
            for ch in OUTPUT_NAMES:
                r[f"fit_{tag}_{ch}"] = float(f["nrmse_fit_percent"][ch]) if f else math.nan
            r[f"cost_per_sample_{tag}"] = float(f["cost_per_sample"]) if f else math.nan
        r["solver_status"] = solver.get("status")
        r["iterations"] = solver.get("iterations")
        r["solver_wall_s"] = solver.get("wall_s")
        r["wall_s"] = float(wall_s) if wall_s is not None else math.nan
        r["cpu_s"] = float(cpu_s) if cpu_s is not None else math.nan
        r["sha256"] = hashes[d] if d < len(hashes) else None
        r["settings_hash"] = sh
        r["warnings"] = "; ".join(map(str, warnings[d])) if d < len(warnings) else ""
        rows.append(r)
    return rows


# --------------------------------------------------------------------------------------
# the cluster and the batch
# --------------------------------------------------------------------------------------
def make_client(jobs: int = 2, scheduler: str | None = None):
    """A dask client: of an existing scheduler, or of a new local cluster.

    The local cluster has ``jobs`` worker processes with one thread each (the
    fits hold the GIL in CasADi and IPOPT) and no dashboard; each has imported
    this module. Close the cluster (``client._drvid_cluster``) after the client.
    """
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc}); start one "
                             f"with `dask scheduler` and `dask worker ADDRESS`, or leave "
                             f"--scheduler out for a local cluster") from None
        try:
            client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
        except (OSError, TimeoutError):
            client.close()
            raise InputError(f"--scheduler {scheduler}: no worker joined within "
                             f"{WAIT_FOR_WORKERS_S:g} s; start some with `dask worker "
                             f"{scheduler}`") from None
        return client
    cluster = LocalCluster(n_workers=int(jobs), threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    client._drvid_cluster = cluster  # closed with the client in run_batch
    # import the fit code (CasADi, pandas) on every worker at once, not task by task
    client.run(importlib.import_module, __name__)
    return client


@dataclass
class Progress:
    """Counts of logs during a batch, for a progress display."""

    total: int
    done: int = 0
    ok: int = 0
    failed: int = 0
    cached: int = 0               # of done: taken over unchanged from the last run
    running: int = 0
    elapsed_s: float = 0.0
    last: dict | None = None      # the task result that just finished, if any

    @property
    def queued(self) -> int:
        return self.total - self.done - self.running


@dataclass
class BatchResult:
    """What a batch did."""

    summary: pd.DataFrame
    out_dir: str
    fits_run: int                 # tasks fitted in this run
    tasks_cached: int             # tasks skipped as up to date
    wall_s: float
    workers: int
    notes: list[str]

    @property
    def n_ok(self) -> int:
        return int((self.summary["status"] == "ok").sum())

    @property
    def n_failed(self) -> int:
        return int((self.summary["status"] == "failed").sum())

    @property
    def n_cached(self) -> int:
        """Logs taken over unchanged from the last run (ok or failed)."""
        return int(self.summary["cached"].fillna(False).astype(bool).sum())


def run_batch(inputs: Sequence[str], settings: Settings, out_dir: str | os.PathLike[str]
              = "batch_out", *, group_by: str | GroupBy | None = None, force: bool = False,
              jobs: int = 2, scheduler: str | None = None, client=None,
              progress: Callable[[Progress], None] | None = None,
              tick_s: float = 0.5) -> BatchResult:
    """Fit every log (or group) of ``inputs`` on a dask cluster; write params and summary.

    Parameters
    ----------
    inputs
        Paths, folders or glob patterns of logs.
    settings
        Fit settings (model, gear, vehicle, discretisation, split, ...).
    out_dir
        Folder of the params files and of ``summary.parquet`` / ``summary.csv``.
    group_by
        None, a column name or a file-name regex with one group (joint fits).
    force
        Refit tasks whose params file is up to date.
    jobs
        Worker processes of the local cluster.
    scheduler
        Address of an existing scheduler (``tcp://host:8786``) instead.
    client
        An existing :class:`distributed.Client` (then neither is created).
    progress
        Called with a :class:`Progress` when a task finishes and every ``tick_s``.

    Raises
    ------
    InputError
        No logs, a bad ``group_by``, an unreachable scheduler. A failed log
        is not an error: it is a row with status ``failed``.
    """
    t0 = time.perf_counter()
    gb = GroupBy.parse(group_by) if isinstance(group_by, str) else group_by
    paths, notes = expand_inputs(inputs, exclude=out_dir)
    plan = plan_batch(paths, settings, out_dir, group_by=gb, force=force)
    plan.notes.extend(notes)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    state = Progress(total=plan.n_logs)
    rows: list[dict] = list(plan.failed) + list(plan.cached)
    state.done = len(rows)
    state.failed = sum(r["status"] != "ok" for r in rows)
    state.ok = state.done - state.failed
    state.cached = len(plan.cached)
    workers = 0
    if progress:
        progress(state)
    if plan.tasks:
        own = client is None
        if own:
            client = make_client(jobs, scheduler)
        try:
            workers = sum(client.nthreads().values()) or int(jobs)
            results = _run_tasks(client, plan, state, progress, t0, tick_s, workers)
        finally:
            if own:
                cluster = getattr(client, "_drvid_cluster", None)
                client.close()
                if cluster is not None:
                    cluster.close()
        for r in results:
            rows.extend(r["rows"])
    order = {p: i for i, p in enumerate(paths)}
    rows.sort(key=lambda r: order.get(r["file"], len(order)))
    summary = summary_frame(rows)
    write_summary(summary, out_dir)
    state.elapsed_s = time.perf_counter() - t0
    state.running = 0
    state.last = None
    if progress:
        progress(state)
    return BatchResult(summary, str(out_dir), fits_run=len(plan.tasks),
                       tasks_cached=plan.tasks_cached,
                       wall_s=time.perf_counter() - t0, workers=workers, notes=plan.notes)


def _run_tasks(client, plan: Plan, state: Progress, progress, t0: float, tick_s: float,
               workers: int) -> list[dict]:
    from distributed import as_completed

    # the longest tasks (most data) first, so that no long one starts last
    tasks = sorted(plan.tasks, key=lambda t: -sum(_size(f) for f in t.files))
    futures = [client.submit(fit_task, t, plan.settings, plan.settings_hash, pure=False,
                             key=f"drvid-fit-{i}-{t.name}") for i, t in enumerate(tasks)]
    by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
    keys = [f.key for f in futures]
    pending = set(keys)
    first = [0]                   # index of the first unfinished task
    results = []
    ac = as_completed(futures)

    def running() -> int:
        # the scheduler starts tasks in submission order: the first unfinished
        # ones, one per worker thread, are the running ones
        while first[0] < len(keys) and keys[first[0]] not in pending:
            first[0] += 1
        n, out = 0, 0
        for k in keys[first[0]:]:
            if n >= max(1, workers):
                break
            if k in pending:
                n += 1
                out += len(by_key[k].files)
        return out

    state.running = running()
    last_tick = 0.0
    while not ac.is_empty():
        batch = ac.next_batch(block=False)
        if not batch:
            time.sleep(0.05)
            now = time.perf_counter()
            if progress and now - last_tick >= tick_s:
                state.elapsed_s, state.last = now - t0, None
                progress(state)
                last_tick = now
            continue
        for fut in batch:
            task = by_key[fut.key]
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker that died
                res = task_failed(task, f"the fit did not finish on its worker "
                                        f"({type(exc).__name__}: {exc})",
                                  plan.settings, plan.settings_hash, error_type="worker")
            fut.release()
            pending.discard(fut.key)
            results.append(res)
            n = len(task.files)
            state.done += n
            if res["status"] == "ok":
                state.ok += n
            else:
                state.failed += n
            state.running = running()
            state.elapsed_s, state.last = time.perf_counter() - t0, res
            if progress:
                progress(state)
    return results


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0


# --------------------------------------------------------------------------------------
# summary table
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# fleet statistics
# --------------------------------------------------------------------------------------
@dataclass
class FleetStats:
    """Parameter spread per vehicle and gear, and the outliers."""

    table: pd.DataFrame           # one row per (vehicle, gear, parameter)
    outliers: pd.DataFrame        # one row per (fit, parameter) flagged
    counts: pd.DataFrame          # logs ok / failed per (vehicle, gear)
    fits: pd.DataFrame            # the fits that enter the statistics, with a "label"
    failed: pd.DataFrame          # file, error of the logs that failed
    by: list[str]
    params: list[str]


def robust_outliers(x: np.ndarray, z: float = OUTLIER_Z, std: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Flags and robust z-scores of the values ``x``.

    The score is ``(x - median) / (1.4826 MAD)`` (the modified z-score), and a
    value is flagged when ``|score| > z``. With the standard deviations ``std``
    of the estimates, the scale is ``sqrt((1.4826 MAD)^2 + std^2)``: a log whose
    own estimate is uncertain is not flagged for a deviation its uncertainty
    explains (with precise estimates this is the plain MAD rule). Nothing is
    flagged with fewer than :data:`MIN_FOR_OUTLIERS` values or a MAD of
    (numerically) zero, e.g. a fixed parameter.
    """
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    score = np.full(x.shape, np.nan)
    flag = np.zeros(x.shape, dtype=bool)
    if ok.sum() < MIN_FOR_OUTLIERS:
        return flag, score
    med = np.median(x[ok])
    mad = np.median(np.abs(x[ok] - med))
    if not mad > 1e-12 * max(abs(med), 1e-300):
        return flag, score
    scale = np.full(x.shape, MAD_SCALE * mad)
    if std is not None:
        s = np.nan_to_num(np.asarray(std, dtype=float), nan=0.0, posinf=np.inf)
        scale = np.hypot(scale, s)
    score[ok] = (x[ok] - med) / scale[ok]
    flag[ok] = np.abs(score[ok]) > z
    return flag, score


def _fits(good: pd.DataFrame, kcols: list[str]) -> pd.DataFrame:
    """One row per fit: a joint fit of a group is one estimate, not one per log.

    The label names the log, or the group and its logs.
    """
    if "params_file" not in good.columns or good.empty:
        return good.assign(label=good["file"].astype(str).map(lambda f: Path(f).name))
    pf = good["params_file"].astype("string").fillna(good["file"].astype("string"))
    keys = [pf] + [good[c] for c in kcols]
    parts = []
    for _, g in good.groupby(keys, sort=False):
        r = g.iloc[[0]].copy()
        names = [Path(str(f)).name for f in g["file"]]
        grp = g["group"].iloc[0] if "group" in g.columns else None
        if len(g) > 1 or not (grp is None or pd.isna(grp)):
            r["label"] = f"group {grp}: {', '.join(names)}" if not (
                grp is None or pd.isna(grp)) else ", ".join(names)
        else:
            r["label"] = names[0]
        parts.append(r)
    return pd.concat(parts, ignore_index=True)


def fleet_statistics(df: pd.DataFrame, by: Sequence[str] = ("vehicle", "gear"),
                     z: float = OUTLIER_Z) -> FleetStats:
    """Median, quartiles, IQR, min, max and robust outliers of each parameter.

    Only logs with status ``ok`` enter the statistics, one value per fit (a
    group fitted jointly counts once); ``counts`` has the failed logs too.
    ``by`` names the summary columns that form the groups.
    """
    by = list(by)
    for c in by:
        if c not in df.columns:
            raise InputError(f"summary has no column {c!r} to group by (columns: "
                             f"{', '.join(map(str, df.columns))})")
    params = parameter_names(df)
    key = df[by].astype("string").fillna("-")
    df = df.assign(**{f"_k_{c}": key[c] for c in by})
    kcols = [f"_k_{c}" for c in by]
    ok = df["status"] == "ok"
    counts = (df.assign(ok=ok, failed=~ok)[ok]
              .groupby(kcols, sort=True)[["ok", "failed"]].sum().astype(int).reset_index()
              .rename(columns=dict(zip(kcols, by, strict=True))))
    failed = df.loc[~ok, ["file", "error"]].reset_index(drop=True)
    fits = _fits(df[ok], kcols)
    stats, outl = [], []
    for keys, g in fits.groupby(kcols, sort=True):
        keys = keys if isinstance(keys, tuple) else (keys,)
        kd = dict(zip(by, keys, strict=True))
        labels = g["label"].astype(str).to_numpy()
        for n in params:
            x = g[n].to_numpy(dtype=float)
            fin = np.isfinite(x)
            if not fin.any():
                continue
            xs = x[fin]
            q25, med, q75 = np.percentile(xs, [25, 50, 75])
            sd = g[f"{n}_std"].to_numpy(dtype=float) if f"{n}_std" in g.columns else None
            flag, score = robust_outliers(x, z, sd)
            mad = float(np.median(np.abs(xs - med)))
            stats.append({**kd, "parameter": n, "n": int(fin.sum()), "median": float(med),
                          "q25": float(q25), "q75": float(q75), "iqr": float(q75 - q25),
                          "min": float(xs.min()), "max": float(xs.max()), "mad": mad,
                          "n_outliers": int(flag.sum()),
                          "outliers": "; ".join(labels[flag])})
            for i in np.flatnonzero(flag):
                outl.append({**kd, "parameter": n, "file": labels[i], "value": float(x[i]),
                             "median": float(med), "robust_z": float(score[i])})
    tcols = by + ["parameter", "n", "median", "q25", "q75", "iqr", "min", "max", "mad",
                  "n_outliers", "outliers"]
    ocols = by + ["parameter", "file", "value", "median", "robust_z"]
    fits = fits.drop(columns=[c for c in kcols if c in fits.columns])
    return FleetStats(pd.DataFrame(stats, columns=tcols), pd.DataFrame(outl, columns=ocols),
                      counts, fits, failed, by, params)


def format_fleet(st: FleetStats) -> str:
    """The fleet table as text: one block per vehicle and gear, then outliers and failures."""
    lines: list[str] = []
    for _, c in st.counts.iterrows():
        kd = {k: c[k] for k in st.by}
        head = ", ".join(f"{k} {v}" for k, v in kd.items())
        sel = st.table
        for k, v in kd.items():
            sel = sel[sel[k] == v]
        nfit = int(sel["n"].max()) if len(sel) else 0
        lines.append(f"{head}: {c['ok']} log(s) fitted" + (
            f" in {nfit} fit(s)" if nfit != c["ok"] else ""))
        lines.append(f"  {'parameter':<10} {'n':>4} {'median':>12} {'IQR':>11} {'IQR %':>6} "
                     f"{'min':>12} {'max':>12}  outliers")
        for _, r in sel.iterrows():
            rel = (f"{100 * r['iqr'] / abs(r['median']):6.1f}" if r["median"] else "     -")
            note = f"{r['n_outliers']}: {r['outliers']}" if r["n_outliers"] else ""
            lines.append(f"  {r['parameter']:<10} {r['n']:>4} {r['median']:>12.5g} "
                         f"{r['iqr']:>11.4g} {rel} {r['min']:>12.5g} {r['max']:>12.5g}  {note}")
        lines.append("")
    if st.counts.empty:
        lines.append("no fitted logs")
    elif st.outliers.empty:
        lines.append(f"no outliers (rule: {RULE})")
    else:
        lines.append(f"outliers ({RULE}):")
        for _, o in st.outliers.iterrows():
            where = ", ".join(f"{k} {o[k]}" for k in st.by)
            lines.append(f"  {o['file']}: {o['parameter']} = {o['value']:.5g} (median "
                         f"{o['median']:.5g}, robust z {o['robust_z']:+.1f}; {where})")
    if len(st.failed):
        lines.append("")
        lines.append(f"{len(st.failed)} log(s) failed (not in the statistics):")
        for _, r in st.failed.iterrows():
            msg = str(r["error"])
            msg = msg if len(msg) <= 160 else msg[:157] + "..."
            lines.append(f"  {msg}" if msg.startswith(str(r["file"])) else
                         f"  {r['file']}: {msg}")
    return "\n".join(lines).rstrip()


def fleet_document(st: FleetStats, source: str) -> dict:
    """The fleet statistics as a YAML-ready document."""
    groups = []
    for _, c in st.counts.iterrows():
        kd = {k: c[k] for k in st.by}
        sel, osel = st.table, st.outliers
        for k, v in kd.items():
            sel, osel = sel[sel[k] == v], osel[osel[k] == v]
        params = {r["parameter"]: {k: r[k] for k in ("n", "median", "q25", "q75", "iqr",
                                                       "min", "max", "mad")}
                  for _, r in sel.iterrows()}
        groups.append({**{k: _plain(v) for k, v in kd.items()}, "logs": int(c["ok"]),
                       "parameters": params,
                       "outliers": [{k: o[k] for k in ("file", "parameter", "value", "median",
                                                       "robust_z")}
                                    for _, o in osel.iterrows()]})
    return {"schema": "drvid.fleet/1", "summary": source,
            "rule": {"text": RULE, "robust_z": OUTLIER_Z, "mad_scale": MAD_SCALE,
                     "min_fits": MIN_FOR_OUTLIERS},
            "group_by": list(st.by), "groups": groups,
            "failed": [{"file": str(r["file"]), "error": str(r["error"])}
                       for _, r in st.failed.iterrows()]}


def _plain(v: Any) -> Any:
    s = str(v)
    try:
        return int(s)
    except ValueError:
        return s


def write_fleet(st: FleetStats, path: str | os.PathLike[str], source: str) -> None:
    """Write the fleet table as CSV (by the suffix .csv) or YAML, atomically."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        atomic_write(p, lambda tmp: st.table.to_csv(tmp, index=False, lineterminator="\n"),
                     make_dirs=True)
    elif p.suffix.lower() in (".yaml", ".yml"):
        write_yaml_atomic(p, fleet_document(st, source),
                          header=f"drvid summarize: fleet statistics of {source}")
    else:
        raise InputError(f"--out {p}: use a .csv or .yaml file name")


def _unit(name: str) -> str:
    from .models import PARAMETER_INFO
    from .models.gears import SPLIT_INFO

    info = PARAMETER_INFO.get(name) or SPLIT_INFO.get(name)
    return info[0] if info else "-"


def _fleet_panel(ax, good: pd.DataFrame, keys: pd.Series, cats: list[str], n: str,
                 flagged: set) -> None:
    """One parameter: per group the fits with their std as error bars, a box where the
    group is large enough for quartiles to mean something, else its median as a bar."""
    std_col = f"{n}_std"
    for i, c in enumerate(cats):
        g = good[keys == c]
        y = g[n].to_numpy(dtype=float)
        e = (g[std_col].to_numpy(dtype=float) if std_col in g else np.zeros(len(g)))
        ok = np.isfinite(y)
        if ok.sum() >= MIN_FOR_OUTLIERS:
            ax.boxplot([y[ok]], positions=[i + 1.0], showfliers=False, widths=0.5)
        elif ok.any():
            ax.plot([i + 0.75, i + 1.25], [np.median(y[ok])] * 2, "-", color="tab:orange", lw=2)
        x = i + 1.0 + np.linspace(-0.12, 0.12, len(g)) if len(g) > 1 else np.full(len(g), i + 1.0)
        red = np.array([(str(lb), n) in flagged for lb in g["label"]], dtype=bool)
        err = np.where(np.isfinite(e), e, 0.0)
        ax.errorbar(x[~red], y[~red], yerr=err[~red], fmt="o", color="tab:blue", ms=4,
                    alpha=0.7, elinewidth=0.8, capsize=2)
        ax.errorbar(x[red], y[red], yerr=err[red], fmt="o", color="tab:red", ms=6,
                    elinewidth=0.8, capsize=2)
        for xi, yi, lb in zip(x[red], y[red], g["label"][red], strict=True):
            lb = str(lb) if len(str(lb)) <= 30 else str(lb)[:27] + "..."
            ax.annotate(lb, (xi, yi), fontsize=7, color="tab:red", xytext=(4, 2),
                        textcoords="offset points")
    ax.set_xticks(range(1, len(cats) + 1))
    ax.set_xticklabels(cats)


def plot_fleet(st: FleetStats, path: str | os.PathLike[str]) -> Path:
    """Parameter distributions: one panel per parameter, a box and the fits per group.

    Outliers are drawn in red and labelled with their log (or group).
    """
    from .plotting import pyplot

    plt = pyplot()
    good = st.fits
    params = [n for n in st.params if good[n].notna().any()] if len(good) else []
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not params:
        fig, ax = plt.subplots(figsize=(5, 2))
        ax.text(0.5, 0.5, "no fitted logs", ha="center", va="center")
        ax.axis("off")
    else:
        ncol = min(3, len(params))
        nrow = math.ceil(len(params) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
        keys = good[st.by].astype("string").fillna("-").agg(" / ".join, axis=1)
        cats = sorted(keys.unique())
        flagged = {(str(o["file"]), o["parameter"]) for _, o in st.outliers.iterrows()}
        for ax, n in zip(axes.flat, params, strict=False):
            _fleet_panel(ax, good, keys, cats, n, flagged)
            ax.set_title(n)
            ax.set_ylabel(f"{n} [{_unit(n)}]")
            ax.tick_params(axis="x", labelsize=7)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(params):]:
            ax.axis("off")
        fig.suptitle(f"parameter distributions per {' / '.join(st.by)}: each fit +- its std; "
                     f"boxes (quartiles) for groups of {MIN_FOR_OUTLIERS} fits or more, else "
                     f"the median as a bar\n(red: {RULE})", fontsize=9)
        fig.tight_layout()
    try:
        atomic_write(p, lambda tmp: fig.savefig(tmp, format="png", dpi=110), make_dirs=True)
    finally:
        plt.close(fig)
    return p


__all__ = [
    "expand_inputs", "GroupBy", "plan_batch", "Plan", "Task", "fit_task", "run_batch",
    "BatchResult", "Progress", "make_client", "settings_hash", "file_sha256",
    "rows_from_doc", "summary_frame", "write_summary", "read_summary", "parameter_names",
    "fleet_statistics", "FleetStats", "robust_outliers", "format_fleet", "fleet_document",
    "write_fleet", "plot_fleet",
]
