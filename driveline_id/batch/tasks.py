"""The task a worker runs: one fit, its params file and its summary rows."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import DrvidError
from ..models import OUTPUT_NAMES
from ..params import entry_value, value_entry, write_yaml_atomic
from ..pipeline import Settings, params_document, run_fit
from .inputs import file_sha256


@dataclass
class Task:
    """One fit: a log, or a group of logs fitted jointly."""

    name: str                     # params file stem
    group: str | None             # group key (None: one log per task)
    files: list[str]
    params_file: str
    sha256: list[str | None] = field(default_factory=list)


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
    from ..vehicle import DEFAULT_VEHICLE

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


