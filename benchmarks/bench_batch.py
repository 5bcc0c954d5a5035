"""Benchmark of `drvid fit-batch`: serial fits against worker processes and dask.

Run by hand (not a test)::

    python benchmarks/bench_batch.py                 # 16 logs of 60 s, 2 workers
    python benchmarks/bench_batch.py --logs 32 --jobs 4 --duration 30

Synthetic Model 1 logs (gear 1, one seed each) are written to a temporary
folder; each is fitted with ``--model model1`` (the data's own model) three ways:

* serial: :func:`driveline_id.batch.fit_task` for one log after the other in
  this process (the same work a worker does: ingest, fit, validate, params file),
  each fit on one core (the baseline), and again with its shooting intervals in
  threads on every core (what ``drvid fit-batch --jobs 1`` does);
* processes: :func:`driveline_id.batch.run_batch` with ``--force`` (what ``drvid
  fit-batch --jobs N`` costs: the worker processes started and stopped inside the
  timing), alternating with the serial batch in ``--rounds`` rounds so that both are
  timed in the same minutes (their medians);
* dask, cold: the same on a dask LocalCluster started and stopped inside the
  timing (what ``--scheduler`` costs with a scheduler started for the batch);
* dask, warm: the same on a cluster that is already running.

The table gives the wall time, the time per log, the time as a fraction of the
serial time (target for ``drvid fit-batch``: at most 0.6 on 2 workers) and the
speed-up.
The parameters of the parallel fits are checked against the serial ones.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

# as `import driveline_id` does for the commands (numpy is imported later, in main)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def make_logs(folder: Path, n: int, duration: float) -> list[str]:
    from driveline_id.synthetic import DriveSpec, synthesize, write_log

    paths = []
    for i in range(n):
        log, _ = synthesize(DriveSpec(model="model1", gear=1, duration=duration, seed=i))
        p = folder / f"trial_{i:02d}.csv"
        write_log(p, log)
        paths.append(str(p))
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=16)
    ap.add_argument("--duration", type=float, default=60.0, help="s per log")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--model", default="model1")
    ap.add_argument("--rounds", type=int, default=3,
                    help="alternating rounds of the serial and the processes' batch")
    args = ap.parse_args()

    import numpy as np

    from driveline_id.batch import fit_task, make_client, plan_batch, run_batch
    from driveline_id.estimate import interval_threads, set_interval_threads
    from driveline_id.pipeline import Settings

    settings = Settings(model=args.model, gear=1)
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        paths = make_logs(tmp, args.logs, args.duration)
        t_make = time.perf_counter() - t0
        print(f"{args.logs} synthetic logs of {args.duration:g} s written in {t_make:.1f} s; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")

        # serial, in this process on one core (the baseline), alternating with worker
        # processes started and stopped inside the timing (drvid fit-batch): the
        # machine's speed drifts by up to a third within minutes, and a batch of a few
        # seconds timed once, minutes after the other, measures that drift as well
        threads = interval_threads()
        t_serials, t_pools = [], []
        for rnd in range(args.rounds):
            plan = plan_batch(paths, settings, tmp / f"serial{rnd}", force=True)
            set_interval_threads(1)
            t0 = time.perf_counter()
            serial = [fit_task(t, settings, plan.settings_hash) for t in plan.tasks]
            t_serials.append(time.perf_counter() - t0)
            set_interval_threads(threads)
            assert all(r["status"] == "ok" for r in serial), [r["error"] for r in serial]
            t0 = time.perf_counter()
            pool = run_batch(paths, settings, tmp / f"pool{rnd}", force=True, jobs=args.jobs)
            t_pools.append(time.perf_counter() - t0)
        t_serial, t_pool = float(np.median(t_serials)), float(np.median(t_pools))

        # as `--jobs 1` runs: each fit's shooting intervals in threads on every core
        plan = plan_batch(paths, settings, tmp / "threaded", force=True)
        t0 = time.perf_counter()
        threaded = [fit_task(t, settings, plan.settings_hash) for t in plan.tasks]
        t_threaded = time.perf_counter() - t0
        assert all(r["status"] == "ok" for r in threaded), [r["error"] for r in threaded]

        # dask, the cluster started and stopped inside the timing
        t0 = time.perf_counter()
        client = make_client(args.jobs)
        try:
            cold = run_batch(paths, settings, tmp / "cold", force=True, client=client)
        finally:
            client.close()
            client._drvid_cluster.close()
        t_cold = time.perf_counter() - t0

        # dask, on a running cluster
        t0 = time.perf_counter()
        client = make_client(args.jobs)
        t_start = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            warm = run_batch(paths, settings, tmp / "warm", force=True, client=client)
            t_warm = time.perf_counter() - t0
        finally:
            client.close()
            client._drvid_cluster.close()

    ref = {r["files"][0]: r["rows"][0] for r in serial}
    names = [c for c in ("J1", "J2", "k", "c", "b1", "b2") if c in cold.summary.columns]
    worst = 0.0
    for r in threaded:
        for n in names:
            a, b = r["rows"][0][n], ref[r["files"][0]][n]
            worst = max(worst, abs(a - b) / max(abs(b), 1e-300))
    for res in (pool, cold, warm):
        assert res.n_ok == args.logs, res.summary[["file", "error"]]
        for _, row in res.summary.iterrows():
            for n in names:
                a, b = row[n], ref[row["file"]][n]
                worst = max(worst, abs(a - b) / max(abs(b), 1e-300))
    fit_s = np.array([r["wall_s"] for r in serial])
    cpu_s = np.array([r["rows"][0]["cpu_s"] for r in serial])

    print()
    print(f"{'run':<34} {'workers':>7} {'wall s':>8} {'s / log':>8} {'/ serial':>9} "
          f"{'speed-up':>9}")
    print("-" * 80)
    for label, w, t in (("serial (one process, one thread)", 1, t_serial),
                        (f"serial, {threads} threads (--jobs 1)", 1, t_threaded),
                        ("processes, incl. start (default)", args.jobs, t_pool),
                        ("dask LocalCluster, incl. start", args.jobs, t_cold),
                        ("dask LocalCluster, running", args.jobs, t_warm)):
        print(f"{label:<34} {w:>7} {t:>8.1f} {t / args.logs:>8.2f} {t / t_serial:>9.2f} "
              f"{t_serial / t:>8.2f}x")
    print()
    print(f"per-log fit, serial: median {np.median(fit_s):.2f} s (min {fit_s.min():.2f}, max "
          f"{fit_s.max():.2f}); on a worker: median {pool.summary['wall_s'].median():.2f} s "
          f"(processes), {cold.summary['wall_s'].median():.2f} s (dask cold), "
          f"{warm.summary['wall_s'].median():.2f} s (dask running)")
    print(f"CPU time per fit, serial: median {np.median(cpu_s):.2f} s; on a worker: "
          f"{pool.summary['cpu_s'].median():.2f} s (processes), "
          f"{warm.summary['cpu_s'].median():.2f} s (dask running); dask cluster start "
          f"{t_start:.1f} s; load average now "
          f"{os.getloadavg()[0]:.1f}")
    print(f"serial and processes alternating in {args.rounds} rounds (medians above): "
          f"serial {', '.join(f'{t:.1f}' for t in t_serials)} s, processes "
          f"{', '.join(f'{t:.1f}' for t in t_pools)} s, each round's ratio "
          f"{', '.join(f'{p / s:.2f}' for p, s in zip(t_pools, t_serials, strict=True))}")
    print(f"largest relative parameter difference, parallel vs serial: {worst:.1e}")


if __name__ == "__main__":
    main()
