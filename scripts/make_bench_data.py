"""Regenerate the sample bench log data/bench1.csv: a two-inertia motor bench.

The bench of ``configs/bench_two_mass.yaml`` with true values 20-25 % off the
config's starting values, Coulomb friction on both sides, a multisine motor
current (0.3-60 Hz, 1.5 A peak per line sum), encoder speeds with 0.01 rad/s
noise, and a motor-speed signal filtered by the bench (7.8 ms) as an extra
column; 8 s at 1 kHz, seed 1 (driveline_id.bench).

    python scripts/make_bench_data.py            # writes data/bench1.csv and its truth
    python scripts/make_bench_data.py --out DIR  # somewhere else
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from driveline_id.bench import simulate_bench
from driveline_id.params import write_yaml_atomic

ROOT = Path(__file__).resolve().parents[1]
#: the true plant (the config starts from J1 0.012, J2 0.020, k 150, c 0.05)
TRUE = {"J1": 0.015, "J2": 0.016, "k": 120.0, "c": 0.04}
FC1, FC2 = 0.05, 0.03      # N m, Coulomb friction on the motor and the load side
ALPHA = 0.0078             # s, the bench's filter on the extra motor-speed column
DURATION, RATE, SEED = 8.0, 1000.0, 1


def truth_document(b) -> dict:
    """The true values as a drvid.params/1 document (validate and synth read it)."""
    units = {"J1": "kg m^2", "J2": "kg m^2", "k": "Nm/rad", "c": "Nm s/rad",
             "b1": "Nm s/rad", "b2": "Nm s/rad", "Fc1": "Nm", "Fc2": "Nm", "alpha": "s"}
    return {
        "schema": "drvid.params/1", "model": "model1",
        "effects": ["transmission_sensor_lag", "coulomb_friction"],
        "vehicle": "bench_two_mass", "gear": 1, "ratios": {"i_t": 1.0, "i_f": 1.0},
        "parameters": {n: {"value": v, "unit": units[n], "fixed": False}
                       for n, v in b.truth.items() if n != "l"},
        "load": {"value": 0.0, "unit": "Nm"},
        "synthetic": {**b.settings, "filtered_column": "motor_speed_filtered",
                      "speed_noise": 0.01, "current_noise": 0.002},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "data", help="output folder")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    b = simulate_bench(vehicle="bench_two_mass", duration=DURATION, rate_hz=RATE,
                       values=TRUE, Fc1=FC1, Fc2=FC2, filtered_alpha=ALPHA, seed=SEED)
    path = args.out / "bench1.csv"
    b.frame.to_csv(path, index=False, float_format="%.6g")
    write_yaml_atomic(args.out / "bench1.truth.yaml", truth_document(b),
                      header="True parameters of the synthetic bench log bench1.csv "
                             "(scripts/make_bench_data.py)")
    print(f"wrote {path} ({len(b.frame)} rows) and bench1.truth.yaml")
    return 0


if __name__ == "__main__":
    sys.exit(main())
