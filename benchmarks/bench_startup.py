"""Benchmark of what a user waits for before and around a fit: start-up and a whole fit.

Run by hand (not a test)::

    python benchmarks/bench_startup.py            # 5 repetitions of each
    python benchmarks/bench_startup.py --repeat 9

Every row is the median wall time of fresh processes, with its ratio to the
baseline measured in the same run, a bare ``python -c pass`` (the interpreter's
own start-up, which no command can avoid):

* ``import cli.main`` and ``drvid --help`` (targets: ``drvid --help`` at most
  0.3 s), ``drvid fit --help``;
* the imports a fit cannot avoid (numpy, pandas, scipy.signal, casadi), for
  scale;
* ``drvid fit`` as a whole process on a 60 s log at 100 Hz with
  ``model1+transmission_sensor_lag`` (target at most 1.2 s; its interval blocks
  compiled into a cache of the run's own first, and in the virtual machine), beside
  the same fit in this process after a first one (the solver's own share), the time the
  process spends around the fit, and the same process left through the
  interpreter's teardown (``cli.main:main`` instead of the executable's
  ``cli.main:run``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = "model1+transmission_sensor_lag"


def wall(cmd: list[str], repeat: int, cwd: str | None = None) -> float:
    """Median wall time [s] of ``repeat`` runs of ``cmd`` (each must exit 0)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def drvid(*args: str, normal_exit: bool = False) -> list[str]:
    """The ``drvid`` executable's command line (``cli.main:run``); ``normal_exit``: the
    click group itself, which leaves the process through the interpreter's teardown."""
    code = ("import sys; from cli.main import main; sys.exit(main())" if normal_exit
            else "from cli.main import run; run()")
    return [sys.executable, "-c", code, *args]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n = args.repeat
    py = [sys.executable, "-c"]
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; median of {n} runs")

    base = wall([*py, "pass"], n)
    rows = [("python -c pass (baseline)", base, None)]
    for mod in ("numpy", "pandas", "scipy.signal", "casadi"):
        rows.append((f"import {mod}", wall([*py, f"import {mod}"], n), None))
    rows.append(("import cli.main", wall([*py, "import cli.main"], n), None))
    rows.append(("drvid --help", wall(drvid("--help"), n), 0.3))
    rows.append(("drvid fit --help", wall(drvid("fit", "--help"), n), None))

    from driveline_id.api import fit
    from driveline_id.synthetic import DriveSpec, synthesize, write_log

    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        log, _ = synthesize(DriveSpec(model=MODEL, gear=1, duration=60.0, seed=5))
        path = Path(tmp) / "trial.csv"
        write_log(path, log)
        fit_args = ("fit", str(path), "--model", MODEL, "-q", "--out", str(Path(tmp) / "p.yaml"))
        # compiled interval blocks from a cache of this run's own, the processes too
        os.environ["DRVID_CACHE_DIR"] = str(Path(tmp) / "cache")
        os.environ["DRVID_NATIVE"] = "0"
        whole_vm = wall(drvid(*fit_args), n, cwd=tmp)
        os.environ.pop("DRVID_NATIVE")
        from driveline_id.estimate import native
        if native.native_enabled():
            prices = native.COMPILE_S_PER_INSTRUCTION, native.COMPILE_S_PER_INSTRUCTION_UNOPTIMISED
            # the blocks compiled into the cache (and the first fit's set-up)
            native.COMPILE_S_PER_INSTRUCTION = native.COMPILE_S_PER_INSTRUCTION_UNOPTIMISED = 0.0
            fit(str(path), model=MODEL)
            native.COMPILE_S_PER_INSTRUCTION, native.COMPILE_S_PER_INSTRUCTION_UNOPTIMISED = prices
        else:
            fit(str(path), model=MODEL)                 # first fit: imports, CasADi set-up
        whole = wall(drvid(*fit_args), n, cwd=tmp)
        whole_teardown = wall(drvid(*fit_args, normal_exit=True), n, cwd=tmp)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            res = fit(str(path), model=MODEL)
            times.append(time.perf_counter() - t0)
        inproc = statistics.median(times)
        solve = res.result.solve_s
    rows.append((f"drvid fit, whole process ({MODEL})", whole, 1.2))
    rows.append(("  the same, blocks in the virtual machine (DRVID_NATIVE=0)", whole_vm, None))
    rows.append(("  the same fit in a running process", inproc, None))
    rows.append(("  process start, imports, exit", whole - inproc, None))
    rows.append(("  the whole process with the interpreter's teardown", whole_teardown, None))

    print()
    print(f"{'what':<58} {'median s':>9} {'/ python':>9} {'target s':>9}")
    print("-" * 88)
    for what, t, target in rows:
        tgt = f"{target:9.2f}" if target is not None else f"{'':>9}"
        print(f"{what:<58} {t:9.3f} {t / base:9.1f} {tgt}")
    print(f"\nIPOPT's solve in the in-process fit: {solve:.3f} s")
    print(f"load average now {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
