"""What a batch will do: tasks, their params files, and which are up to date."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import pandas as pd
import yaml

from ..errors import DrvidError
from ..pipeline import Settings
from ..yamlio import load_yaml
from .inputs import GroupBy, _unique_names, file_sha256
from .summary import SUMMARY_PARQUET, _isna
from .tasks import Task, failed_row, rows_from_doc

#: failures that a re-run with the same log and settings would repeat: not retried
#: (without --force); an unexpected error or a lost worker is retried
RETRY_FREE_ERRORS = ("InputError", "ConfigError", "ModelError", "SolverError")


def settings_hash(settings: Settings) -> str:
    """A short hash of everything besides the logs that decides a fit's result.

    The fit options of :class:`~driveline_id.pipeline.Settings`, and the
    contents of a vehicle config file and a column map file (not only their
    names), so that editing one refits.
    """
    from ..vehicle import DEFAULT_VEHICLE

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
            doc = load_yaml(fh.read())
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


