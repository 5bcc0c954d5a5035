"""Benchmark of how long `drvid diagnose` takes, against one fit measured in the same run.

Run by hand (not a test)::

    python benchmarks/bench_diagnose_time.py            # the sample log and three 60 s logs
    python benchmarks/bench_diagnose_time.py --quick    # the sample log only

Each row is a fresh ``drvid`` process on a log at 100 Hz: the baseline is
``drvid fit --model model1`` of that log (one fit of the search's start model), the
row ``drvid diagnose --model model1 --max-steps 2`` with every candidate (target: at
most 20 s for a 60 s log), with its ratio to the baseline, its processor time (the
workers' and the compiler's included), how many candidates it refitted, their IPOPT
iterations, and whether any stopped at its iteration or time limit (target: none on
the sample data). Logs: ``data/trial1.csv`` (the sample: 120 s,
a hidden sensor lag, so two steps of candidates on two 60 s folds) and three 60 s logs
simulated here: a clean one in gear 8 (one step) and two with a hidden 0.1 s sensor lag,
in gears 1 and 4 (two steps). The compiled blocks are built once their time in the
virtual machine would have paid for them, so a log of a new structure takes longer
in its first few diagnoses: run the benchmark two or three times and read the last.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run(args: list[str], cwd: str) -> tuple[float, float]:
    """Wall and processor time [s] of one ``drvid`` process (which must exit 0), the
    processor time with its workers' and compilers': on a machine whose speed varies it
    tells a change from the noise better than the wall time."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-c", "from cli.main import run; run()"]   # the executable
    proc = subprocess.run([*cmd, *args], cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"drvid {' '.join(args)} failed ({proc.returncode}):\n"
                         f"{proc.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def simulated_log(folder: str, name: str, model: str, gear: int, seed: int) -> str:
    """A 60 s log of the synthetic truck (the config's sensors)."""
    from driveline_id.synthetic import DriveSpec, synthesize, write_log

    df, _ = synthesize(DriveSpec(model=model, gear=gear, duration=60.0, seed=seed))
    path = Path(folder) / f"{name}.csv"
    write_log(path, df)
    return str(path)


#: the 60 s logs of the full run: (label, file name, model simulated, gear, seed)
SIMULATED = [("clean gear 8, 60 s", "clean_gear8", "model1", 8, 8080),
             ("lag gear 1, 60 s", "lag_gear1", "model1+transmission_sensor_lag", 1, 4242),
             ("lag gear 4, 60 s", "lag_gear4", "model1+transmission_sensor_lag", 4, 4343)]


def measure(log: str, folder: str) -> dict:
    fit_s, _ = run(["fit", log, "--model", "model1", "--out", "fit.yaml", "--quiet"], folder)
    diag_s, diag_cpu_s = run(["diagnose", "--model", "model1", log, "--max-steps", "2",
                  "--out", "diag.yaml", "--out-params", "diag_params.yaml", "--no-plots",
                  "--quiet"], folder)
    with open(Path(folder) / "diag.yaml", encoding="utf-8") as fh:
        doc = yaml.safe_load(fh)
    cands = [c for s in doc["steps"] for c in s["candidates"]]
    limited = [c["effect"] for c in cands if "limit" in str(c.get("reason") or "")]
    return {"fit_s": fit_s, "diagnose_s": diag_s, "diagnose_cpu_s": diag_cpu_s,
            "candidates": len(cands),
            "iterations": sum(int(c.get("iterations") or 0) for c in cands),
            "at_limit": limited, "untested": not doc["complete"],
            "findings": [f["effect"] for f in doc["findings"]]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the sample log only")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        logs = [("data/trial1.csv, 120 s", str(ROOT / "data" / "trial1.csv"))]
        if not args.quick:
            logs += [(label, simulated_log(folder, *spec)) for label, *spec in SIMULATED]
        print(f"{'log':<28}{'fit s':>8}{'diagnose s':>12}{'ratio':>8}{'cpu s':>8}"
              f"{'refits':>8}{'iterations':>12}  at limit / findings")
        for label, path in logs:
            r = measure(path, folder)
            limit = ", ".join(r["at_limit"]) or "none"
            if r["untested"]:
                limit += " (search incomplete)"
            print(f"{label:<28}{r['fit_s']:8.2f}{r['diagnose_s']:12.1f}"
                  f"{r['diagnose_s'] / r['fit_s']:7.0f}x{r['diagnose_cpu_s']:8.1f}"
                  f"{r['candidates']:8d}"
                  f"{r['iterations']:12d}  {limit} / {', '.join(r['findings']) or 'none'}",
                  flush=True)
        print("target: diagnose at most 20 s for a 60 s log, no candidate at its limit on "
              "the sample data (120 s)")


if __name__ == "__main__":
    main()
