"""Running a batch: the workers, the progress counts, the result."""

from __future__ import annotations

import concurrent.futures
import importlib
import logging
import multiprocessing
import multiprocessing.context
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..errors import InputError
from ..pipeline import Settings
from ..workers import terminate_workers
from .inputs import GroupBy, expand_inputs
from .plan import Plan, plan_batch
from .summary import summary_frame, write_summary
from .tasks import fit_task, task_failed

#: how long a batch waits for the first worker of an external scheduler [s]
WAIT_FOR_WORKERS_S = 60.0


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
    """Fit every log (or group) of ``inputs`` in parallel; write params and summary.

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
        Worker processes on this machine (1: the fits run one after the other in
        this process, with no worker to start).
    scheduler
        Address of an existing dask scheduler (``tcp://host:8786``) instead.
    client
        An existing :class:`distributed.Client` (then no workers are started).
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
        # the longest tasks (most data) first, so that no long one starts last
        tasks = sorted(plan.tasks, key=lambda t: -sum(_size(f) for f in t.files))
        run = _TaskRun(plan, state, progress, t0, tick_s)
        if client is not None or scheduler:
            workers = _run_on_dask(run, tasks, client, jobs, scheduler)
        elif jobs > 1:
            workers = _run_on_processes(run, tasks, min(int(jobs), len(tasks)))
        else:
            workers = 1
            for task in tasks:
                run.started([task])
                run.finished(task, fit_task(task, plan.settings, plan.settings_hash))
        for r in run.results:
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


class _TaskRun:
    """The progress counts and results of the tasks of one batch, as they finish."""

    def __init__(self, plan: Plan, state: Progress, progress, t0: float, tick_s: float):
        self.plan, self.state, self.progress = plan, state, progress
        self.t0, self.tick_s, self.last_tick = t0, tick_s, 0.0
        self.results: list[dict] = []

    def started(self, running: Sequence) -> None:
        """``running``: the tasks now on a worker."""
        self.state.running = sum(len(t.files) for t in running)
        if self.progress:
            self.state.elapsed_s, self.state.last = time.perf_counter() - self.t0, None
            self.progress(self.state)

    def tick(self) -> None:
        now = time.perf_counter()
        if self.progress and now - self.last_tick >= self.tick_s:
            self.state.elapsed_s, self.state.last = now - self.t0, None
            self.progress(self.state)
            self.last_tick = now

    def lost(self, task, exc: BaseException) -> dict:
        """The result of a task whose worker failed (died, or lost its connection)."""
        return task_failed(task, f"the fit did not finish on its worker "
                                 f"({type(exc).__name__}: {exc})",
                           self.plan.settings, self.plan.settings_hash, error_type="worker")

    def finished(self, task, res: dict, running: Sequence = ()) -> None:
        """``task`` gave ``res``; ``running``: the tasks on a worker now."""
        self.results.append(res)
        n = len(task.files)
        self.state.done += n
        if res["status"] == "ok":
            self.state.ok += n
        else:
            self.state.failed += n
        self.state.running = sum(len(t.files) for t in running)
        self.state.elapsed_s, self.state.last = time.perf_counter() - self.t0, res
        if self.progress:
            self.progress(self.state)


def _pool_context() -> multiprocessing.context.BaseContext:
    # fork: the workers inherit the fit code this process has imported, so they
    # start in milliseconds (a fresh interpreter spends seconds importing CasADi,
    # pandas and scipy); where fork is unsafe or missing, spawn
    if sys.platform.startswith("linux"):
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _run_on_processes(run: _TaskRun, tasks: list, workers: int) -> int:
    from ..estimate import set_interval_threads, worker_threads

    # the workers share the cores: each evaluates its shooting intervals in its share
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers,
                                                mp_context=_pool_context(),
                                                initializer=set_interval_threads,
                                                initargs=(worker_threads(workers),)) as pool:
        try:
            futures = [pool.submit(fit_task, t, run.plan.settings, run.plan.settings_hash)
                       for t in tasks]
            _collect(run, futures, tasks, workers)
        except BaseException:
            # a Ctrl-C (or a failure here) ends the batch now, not once the workers
            # have run every queued fit; the logs fitted so far keep their params files
            terminate_workers(pool)
            raise
    return workers


def _run_on_dask(run: _TaskRun, tasks: list, client, jobs: int, scheduler: str | None
                 ) -> int:
    from ..estimate import set_interval_threads

    own = client is None
    if own:
        client = make_client(jobs, scheduler)
    try:
        workers = sum(client.nthreads().values()) or int(jobs)
        # the workers run a fit each at once: one thread per fit's shooting intervals
        client.run(set_interval_threads, 1)
        futures = [client.submit(fit_task, t, run.plan.settings, run.plan.settings_hash,
                                 pure=False, key=f"drvid-fit-{i}-{t.name}")
                   for i, t in enumerate(tasks)]
        _collect(run, futures, tasks, workers)
    finally:
        if own:
            cluster = getattr(client, "_drvid_cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
    return workers


def _collect(run: _TaskRun, futures: list, tasks: list, workers: int) -> None:
    """Wait for ``futures`` (of ``tasks``, in submission order) and record each result.

    Both executors start tasks in submission order, so the first unfinished ones,
    one per worker, are the running ones.
    """
    pending = list(range(len(futures)))
    run.started(tasks[:max(1, workers)])
    while pending:
        done = [i for i in pending if futures[i].done()]
        if not done:
            _wait_for_any([futures[i] for i in pending], 0.05)
            run.tick()
            continue
        for i in done:
            try:
                res = futures[i].result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker that died
                res = run.lost(tasks[i], exc)
            if hasattr(futures[i], "release"):
                futures[i].release()      # dask keeps results until released
            pending.remove(i)
            run.finished(tasks[i], res, [tasks[j] for j in pending[:max(1, workers)]])


def _wait_for_any(futures: list, timeout: float) -> None:
    """Until one of ``futures`` is done, at most ``timeout`` [s]: a worker process's
    future wakes the wait as it finishes, so the batch ends with its last fit (not up to
    a polling interval later); dask's futures are polled."""
    if all(isinstance(f, concurrent.futures.Future) for f in futures):
        concurrent.futures.wait(futures, timeout=timeout,
                                return_when=concurrent.futures.FIRST_COMPLETED)
    else:
        time.sleep(timeout)


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0
