"""Error rates of `drvid validate`'s residual tests over many simulated logs.

Run by hand: ``python benchmarks/bench_residuals.py [--logs 60] [--jobs 2]``.
The logs are those of ``tests/test_residual_rates.py`` (``drvid simulate``'s
generator with cog-wheel sensors, gears 1, 5, 8 and 14, the config's sensors and
half their cogs) with other seeds. It prints the pass rate of the true parameters'
whiteness and independence tests at the 5 % level, per test and sensor set, with
a 95 % binomial (Wilson) interval, and the rate at which Model 1 fails the
transmission whiteness test on logs with a 0.1 s sensor lag.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

#: seeds of this benchmark (the tests use 7000-7119)
SEED_OFFSET = 3000


def _true_model(k: int) -> list[tuple[str, int, str, bool]]:
    from test_residual_rates import SENSOR_SETS, GEARS, _validate  # noqa: I001

    with tempfile.TemporaryDirectory() as d:
        tests = _validate(Path(d), SEED_OFFSET + k, "model1")
    cogs = SENSOR_SETS[((SEED_OFFSET + k) // len(GEARS)) % len(SENSOR_SETS)]
    sensors = "config" if cogs == SENSOR_SETS[0] else "half"
    return [(sensors, k, kind, getattr(t, kind).passed)
            for t in tests.values() for kind in ("whiteness", "independence")]


def _lag_model1(k: int) -> bool:
    from test_residual_rates import _validate

    with tempfile.TemporaryDirectory() as d:
        tests = _validate(Path(d), SEED_OFFSET + 500 + k, "model1+transmission_sensor_lag",
                          drop=("transmission_sensor_lag",))
    return not tests["transmission_speed"].whiteness.passed


def wilson(passed: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = passed / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=60, help="clean logs (default 60)")
    ap.add_argument("--lag-logs", type=int, default=20, help="sensor-lag logs (default 20)")
    ap.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = [r for rs in pool.map(_true_model, range(args.logs)) for r in rs]
        lag = list(pool.map(_lag_model1, range(args.lag_logs)))
    print(f"true parameters on {args.logs} clean logs, tests at the 5 % level:")
    for sensors in ("config", "half", None):
        for kind in ("whiteness", "independence", None):
            sel = [r for r in rows if (sensors is None or r[0] == sensors)
                   and (kind is None or r[2] == kind)]
            ok = sum(r[3] for r in sel)
            lo, hi = wilson(ok, len(sel))
            print(f"  {sensors or 'all sensors':<12} {kind or 'both tests':<13} "
                  f"{ok:>4}/{len(sel):<4} pass = {100 * ok / len(sel):5.1f} %  "
                  f"(95 % interval {100 * lo:.1f}-{100 * hi:.1f} %)")
    print(f"Model 1 on {len(lag)} logs with a 0.1 s sensor lag: the transmission whiteness "
          f"test fails on {sum(lag)} ({100 * sum(lag) / len(lag):.0f} %)")
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
