"""Benchmark of `drvid fit` against the baselines a Python user would write.

Run by hand: ``python benchmarks/bench_fit.py [--quick]``. In one run, on the
same synthetic log (model1+transmission_sensor_lag, gear 1, realistic sensors)
and from the same start, it fits with

* drvid: CasADi multiple shooting, RK4, Gauss-Newton Hessian (NLP build + solve), its
  interval blocks in CasADi's virtual machine and compiled (once while compiling into an
  empty cache, then from the cache; the same parameters bit for bit; the fits after a
  process's or a cache's first are timed as the median of five);
* scipy.optimize.least_squares on single shooting with a numpy RK4 simulation and
  a finite-difference Jacobian;
* the same with the exact zero-order-hold discretisation of the linear model
  (scipy.linalg.expm), which exists only for linear models;

and prints wall time, iterations (Jacobian evaluations), parameter errors and the
ratios; then the 10x-samples case (600 s at 100 Hz, five fits alternating with five of
the 60 s log, so that both are timed in the same minutes), both lengths as
whole `drvid fit` processes with their peak memory, and model3 on a 60 s log.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from driveline_id.estimate import FitOptions, cost_weights, fit  # noqa: E402
from driveline_id.models import build_model  # noqa: E402
from driveline_id.pipeline import Settings, dataset, prepare_logs  # noqa: E402
from driveline_id.synthetic import DriveSpec, synthesize, write_log  # noqa: E402
from driveline_id.vehicle import load_vehicle  # noqa: E402

MODEL = "model1+transmission_sensor_lag"
FREE = ["J1", "J2", "k", "c", "b1", "b2", "alpha"]


def make_dataset(duration: float, seed: int, rate: float = 100.0):
    df, truth = synthesize(DriveSpec(model=MODEL, gear=1, duration=duration, seed=seed))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.csv"
        write_log(path, df)
        lg = prepare_logs([str(path)], Settings(model=MODEL, rate_hz=rate, split=1.0),
                          load_vehicle(), with_validation=False)[0]
    return dataset(lg.estimation), {k: v["value"] for k, v in truth["parameters"].items()}


def start_values(truth: dict) -> dict:
    rng = np.random.default_rng(0)
    return {n: truth[n] * rng.uniform(0.7, 1.3) for n in FREE}


def rel_errors(est: dict, truth: dict) -> dict:
    return {n: abs(est[n] - truth[n]) / truth[n] for n in ("J1", "J2", "k", "alpha")}


def baseline(ds, truth, start, method: str):
    """least_squares on single shooting: free parameters, initial state, load."""
    m = build_model(MODEL, gear=ds.gear)
    h = ds.dt
    sw = np.sqrt(cost_weights(m.i_t, m.i_f))
    p0 = m.parameter_vector(start)
    x0, _ = m.stationary_point(p0, float(ds.y[0, 2]), 3000.0)
    x0[:3] = [x0[0], ds.y[0, 0], ds.y[0, 2]]
    x0[3] = ds.y[0, 1]
    z0 = np.concatenate([np.log([start[n] for n in FREE]), x0, [0.0]])
    n_calls = [0]

    def simulate(z):
        vals = dict(zip(FREE, np.exp(z[:7]), strict=True))
        vals["l"] = 3000.0 * (1 + z[-1])
        p = m.parameter_vector(vals)
        A, B, H, C = m.linearise(p)
        N = len(ds.t)
        X = np.empty((N, 4))
        X[0] = z[7:11]
        if method == "zoh":
            # exact discretisation with the input held: augmented matrix exponential
            Maug = np.zeros((6, 6))
            Maug[:4, :4] = A
            Maug[:4, 4] = B[:, 0]
            Maug[:4, 5] = H[:, 0]
            E = expm(Maug * h)
            Ad, Bd, Hd = E[:4, :4], E[:4, 4], E[:4, 5]
            um = 0.5 * (ds.u[:-1] + ds.u[1:])
            for k in range(N - 1):
                X[k + 1] = Ad @ X[k] + Bd * um[k] + Hd * p[-1]
        else:
            def f(x, u):
                return A @ x + B[:, 0] * u + H[:, 0] * p[-1]
            for k in range(N - 1):
                ua, ub = ds.u[k], ds.u[k + 1]
                um = 0.5 * (ua + ub)
                k1 = f(X[k], ua)
                k2 = f(X[k] + 0.5 * h * k1, um)
                k3 = f(X[k] + 0.5 * h * k2, um)
                k4 = f(X[k] + h * k3, ub)
                X[k + 1] = X[k] + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return X @ C.T

    def resid(z):
        n_calls[0] += 1
        return ((ds.y - simulate(z)) * sw).ravel()

    t0 = time.perf_counter()
    sol = least_squares(resid, z0, method="trf", x_scale="jac", max_nfev=60)
    wall = time.perf_counter() - t0
    est = dict(zip(FREE, np.exp(sol.x[:7]), strict=True))
    return wall, sol.njev, rel_errors(est, truth), n_calls[0]


def drvid_fit(ds, truth, start, model=MODEL):
    t0 = time.perf_counter()
    r = fit(model, [ds], options=FitOptions(init=start))
    wall = time.perf_counter() - t0
    return wall, r


#: fits timed for a row "again" or "cached" (its median): one fit of 0.5-1 s varies by
#: a third on a shared machine
REPEATS = 5


def drvid_fit_median(ds, truth, start):
    """The median wall time [s] of :data:`REPEATS` fits, and the last fit's result (all
    the same bit for bit)."""
    walls, res = [], None
    for _ in range(REPEATS):
        w, res = drvid_fit(ds, truth, start)
        walls.append(w)
    return float(np.median(walls)), res


def alternate_fits(ds, truth, start, ds10, truth10):
    """:data:`REPEATS` pairs of fits, the 60 s log's then the 600 s log's, after one 600 s
    fit: the medians [s] (600 s, 60 s), each pair's ratio and the last 600 s result.

    Alternating puts both lengths in the same minutes: the machine's speed drifts by up to
    a third within minutes, so a 600 s median taken minutes after the 60 s one says as
    much about the drift as about the 10x samples."""
    start10 = start_values(truth10)
    drvid_fit(ds10, truth10, start10)
    w10, w60, res = [], [], None
    for _ in range(REPEATS):
        w60.append(drvid_fit(ds, truth, start)[0])
        w, res = drvid_fit(ds10, truth10, start10)
        w10.append(w)
    ratios = [a / b for a, b in zip(w10, w60, strict=True)]
    return float(np.median(w10)), float(np.median(w60)), ratios, res


def drvid_fits(ds, truth, start) -> list[tuple[str, float, object]]:
    """The 60 s fit four ways: (row name, wall s, result); the rows after a process's or
    a cache's first fit are medians of :data:`REPEATS`."""
    from driveline_id.estimate import native

    rows = []
    os.environ["DRVID_NATIVE"] = "0"
    w, r = drvid_fit(ds, truth, start)
    rows.append(("drvid, virtual machine, first fit of the process", w, r))
    w, r = drvid_fit_median(ds, truth, start)
    rows.append((f"drvid, virtual machine, median of {REPEATS}", w, r))
    os.environ.pop("DRVID_NATIVE")
    if native.native_enabled():
        prices = native.COMPILE_S_PER_INSTRUCTION, native.COMPILE_S_PER_INSTRUCTION_UNOPTIMISED
        # compile on first use
        native.COMPILE_S_PER_INSTRUCTION = native.COMPILE_S_PER_INSTRUCTION_UNOPTIMISED = 0.0
        w, r = drvid_fit(ds, truth, start)
        native.COMPILE_S_PER_INSTRUCTION, native.COMPILE_S_PER_INSTRUCTION_UNOPTIMISED = prices
        rows.append(("drvid, compiled, compiling", w, r))
        w, r = drvid_fit_median(ds, truth, start)
        rows.append((f"drvid, compiled, cached, median of {REPEATS}", w, r))
    return rows


def whole_process_fit(duration: float, seed: int) -> tuple[float, float]:
    """``drvid fit`` of a simulated log in a fresh process: wall time [s], peak RSS [MB]
    (the log's simulation at 1 kHz, done here, is not counted)."""
    df, _ = synthesize(DriveSpec(model=MODEL, gear=1, duration=duration, seed=seed))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "long.csv"
        write_log(path, df)
        # VmHWM, the peak of this process's own memory: ru_maxrss would also count the
        # benchmark's memory, which the child inherits at fork
        # (the executable, cli.main:run, which ends the process by os._exit: the peak is
        # read just before)
        code = ("import os, sys\nfrom cli.main import run\n_exit = os._exit\n"
                "def _peak_then_exit(code):\n"
                "    hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')]\n"
                "    print(hwm[0].split()[1], file=sys.stderr)\n"
                "    sys.stderr.flush()\n"
                "    _exit(code)\n"
                "os._exit = _peak_then_exit\nrun()")
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code, "fit", str(path), "--model", MODEL,
                              "-q", "--out", str(Path(d) / "p.yaml")], cwd=d, check=True,
                             capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        wall = time.perf_counter() - t0
    return wall, int(out.stderr.strip().splitlines()[-1]) / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 10x and model3 cases")
    args = ap.parse_args()
    # compiled blocks into an empty cache of this run's own (the processes below too)
    cache = tempfile.TemporaryDirectory(prefix="drvid-bench-cache-")
    os.environ["DRVID_CACHE_DIR"] = cache.name
    ds, truth = make_dataset(60.0, seed=42)
    start = start_values(truth)
    fits = drvid_fits(ds, truth, start)
    name_d, w_d, r = fits[-1]
    w_vm = fits[1][1]
    w_rk, it_rk, e_rk, calls_rk = baseline(ds, truth, start, "rk4")
    w_zoh, it_zoh, e_zoh, calls_zoh = baseline(ds, truth, start, "zoh")
    print(f"60 s log at 100 Hz ({len(ds.t)} samples), {MODEL}, start 30 % off")
    print(f"{'method':<56} {'wall s':>8} {'iter':>6}  {'err J1':>7} {'err J2':>7} "
          f"{'err k':>7} {'err alpha':>9}")
    rows = [(f"{name} (build {res.build_s:.2f} s)", w, res.iterations,
             rel_errors(res.theta, truth)) for name, w, res in fits]
    rows += [("least_squares + numpy RK4", w_rk, it_rk, e_rk),
             ("least_squares + exact ZOH (expm)", w_zoh, it_zoh, e_zoh)]
    for name, w, it, e in rows:
        print(f"{name:<56} {w:8.2f} {it:6d}  {e['J1']:7.2%} {e['J2']:7.2%} {e['k']:7.2%} "
              f"{e['alpha']:9.2%}")
    same = all(res.theta == r.theta and res.theta_std == r.theta_std for _, _, res in fits)
    print(f"the drvid fits' parameters and standard deviations equal bit for bit: "
          f"{'yes' if same else 'NO'}")
    print(f"ratio numpy-RK4 baseline / {name_d}: {w_rk / w_d:.1f}x;  "
          f"/ {fits[1][0]}: {w_rk / w_vm:.1f}x;  "
          f"ZOH baseline / {name_d}: {w_zoh / w_d:.2f}x;  "
          f"compiled / virtual machine: {w_d / w_vm:.2f}")
    if args.quick:
        return
    ds10, truth10 = make_dataset(600.0, seed=43)
    w10, w60, ratios, r10 = alternate_fits(ds, truth, start, ds10, truth10)
    print(f"600 s at 100 Hz ({len(ds10.t)} samples), {REPEATS} fits alternating with the "
          f"60 s fit, medians: {w10:.2f} s against {w60:.2f} s, {w10 / w60:.1f}x "
          f"(the pairs {min(ratios):.1f}-{max(ratios):.1f}x), {r10.iterations} iterations; "
          f"numpy RK4 / that 60 s median: {w_rk / w60:.0f}x")
    for duration in (60.0, 600.0):
        wall, mb = whole_process_fit(duration, seed=43)
        print(f"  drvid fit as a process on {duration:g} s: {wall:.2f} s, peak RSS {mb:.0f} MB")
    w3, r3 = drvid_fit(ds, truth, {}, model="model3+transmission_sensor_lag")
    print(f"model3 (clutch nonlinearity fixed), 60 s: {w3:.2f} s, {r3.status}")


if __name__ == "__main__":
    main()
