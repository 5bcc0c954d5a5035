"""Error rates of `drvid diagnose`: hidden effect -> named effect over many simulated logs.

Run by hand: ``python benchmarks/bench_diagnose.py [--jobs 2] [--quick] [--cases 3,17]
[--test-all-candidates] [--out FILE]``.
Each case simulates a 60 s log (``drvid simulate``'s logger and cog-wheel sensors)
from Model 1 with one hidden effect, or none, in gears 1, 5, 8 and 14, with effect
sizes from half to twice the README's, several seeds, and two sensor sets: the
default vehicle config's (120/40/100 cogs) and one with half the cogs (60/20/50)
that the config does not state. Every case runs the workflow exactly as
``drvid diagnose --model model1 LOG --max-steps 1`` does with the default vehicle
config (all candidates, sensors estimated, both folds) and records the first
effect named (``none`` if no finding). It prints the confusion matrix "hidden
effect -> named effect" (an alternative the finding lists counts as named too,
in brackets), the false-finding rate on clean logs and the rate at which each
hidden effect is named, and writes every case's result to ``--out``.

For a log with a hidden effect it also fits the true model structure, started from
the true values, as the search fits its start model, and records how much that
model shrinks the start model's validation gap: the most that naming the effect can
show on that log, and the p-value of the decision's own test of that model's
predictive gain. Where even the true structure stays under the practical floor
(10 % of the gap, or 25 % of one channel's part) or its gain is not significant at
the decision's level (1 %), the decision cannot name the effect there, whatever the
search; the rates are printed for all logs and for those where the true structure
meets both conditions ("findable").
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from driveline_id.models.library import EFFECTS  # noqa: E402

#: cog counts (engine, transmission, wheel) of the sensor sets
SENSORS = {"config": (120, 40, 100), "half": (60, 20, 50)}
#: the README's effect sizes; the cases use half and twice these
SIZES = {"transmission_sensor_lag": ("alpha", 0.10), "drive_shaft_backlash": ("alpha_b", 0.025),
         "quadratic_air_drag": ("c_w", 0.6), "propeller_shaft_flexibility": ("k_p", 30000.0)}
#: a top-gear highway drive of 60 s between about 65 and 100 km/h (34-54 rad/s)
HIGHWAY = {"initial_wheel_speed": 44.0, "speed_band": (0.78, 1.22),
           "step_interval": (12.0, 20.0), "min_step": 1500.0}
PHYSICAL = [e for e in EFFECTS if e != "cog_wheel_averaging"]


def cases(quick: bool = False) -> list[dict]:
    """The benchmark's cases: hidden effect, gear, seed, size factor, sensor set."""
    out = []
    seed = 1000

    def add(hidden, gear, size=1.0, sensors="config", **extra):
        nonlocal seed
        seed += 1
        out.append({"hidden": hidden, "gear": gear, "seed": seed, "size": size,
                    "sensors": sensors, **extra})

    for gear in (1, 5, 8, 14):
        for sensors in ("config", "half"):
            add("none", gear, sensors=sensors)
            if not quick:
                add("none", gear, sensors=sensors)
    for gear in (1, 5, 8, 14):
        add("transmission_sensor_lag", gear, 0.5, "half" if gear in (5, 14) else "config")
        add("transmission_sensor_lag", gear, 2.0, "config" if gear in (5, 14) else "half")
    for gear in (1, 5, 8):
        add("drive_shaft_backlash", gear, 0.5, "half" if gear == 5 else "config")
        add("drive_shaft_backlash", gear, 2.0, "config" if gear == 5 else "half")
    add("drive_shaft_backlash", 14, 1.0, "half")
    for gear, sensors in ((8, "config"), (12, "half"), (12, "config"), (14, "half")):
        add("clutch_nonlinearity", gear, 1.0, sensors)
    for size, sensors in ((1.0, "config"), (2.0, "half"), (1.0, "half")):
        add("quadratic_air_drag", 14, size, sensors, highway=True)
    for gear, size in ((1, 1.0), (5, 0.5)):
        add("propeller_shaft_flexibility", gear, size, "half" if gear == 5 else "config")
    return out[:12] if quick else out


def _spec(case: dict):
    from driveline_id.synthetic import DriveSpec, SensorSpec

    e, t, w = SENSORS[case["sensors"]]
    hidden = case["hidden"]
    model = {"none": "model1", "clutch_nonlinearity": "model3"}.get(hidden,
                                                                    "model1+" + hidden)
    values, extra = {}, {}
    if hidden in SIZES:
        name, v = SIZES[hidden]
        # the propeller shaft: a softer shaft is the larger effect
        values[name] = v / case["size"] if hidden == "propeller_shaft_flexibility" \
            else v * case["size"]
    if hidden == "clutch_nonlinearity":
        extra["friction"] = (20.0, 0.1)         # a released pedal leaves the soft stage
    if case.get("highway"):
        extra.update(HIGHWAY)
        values["b2"] = 65.0                     # a highway wheel friction
    return DriveSpec(model=model, gear=case["gear"], duration=60.0, seed=case["seed"],
                     values=values, engine_sensor=SensorSpec(e, 0.3, 0.01),
                     transmission_sensor=SensorSpec(t, 0.04, 0.01),
                     wheel_sensor=SensorSpec(w, 0.005, 0.001), **extra)


def run_case(case: dict, test_all: bool = False) -> dict:
    """Simulate the case's log and diagnose it from Model 1 with the default config
    (``test_all``: the predictive test run for every candidate, as
    ``--test-all-candidates``; the decisions are the same)."""
    from driveline_id.diagnose import DiagnoseOptions, diagnose
    from driveline_id.pipeline import Settings, dataset, prepare_logs
    from driveline_id.synthetic import synthesize, write_log
    from driveline_id.vehicle import load_vehicle

    t0 = time.perf_counter()
    df, _ = synthesize(_spec(case))
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "case.csv")
        write_log(path, df)
        veh = load_vehicle()
        lg = prepare_logs([path], Settings(model="model1"), veh)
        est = [dataset(x.estimation) for x in lg]
        val = [dataset(x.validation) for x in lg]
        try:
            # one process per case: the cases themselves run in parallel
            diag = diagnose(est, val, "model1", veh,
                            options=DiagnoseOptions(max_steps=1, jobs=1,
                                                    test_below_floor=test_all))
        except Exception as exc:  # noqa: BLE001 - a failed case is a result of the benchmark
            return {**case, "named": "error", "error": str(exc)[:200],
                    "wall_s": time.perf_counter() - t0}
        truth = _true_model_reduction(case, est, val, veh, diag) \
            if case["hidden"] != "none" else {}
    f = diag.findings[0] if diag.findings else None
    cands = diag.steps[0].candidates if diag.steps else []
    return {**case, "named": f.effect if f else "none",
            "alternatives": list(f.alternatives) if f else [],
            "reduction_percent": round(f.reduction_percent, 1) if f else None,
            "p_value": f.candidate.p_value if f else None,
            "untested": diag.untested,
            "candidates": {c.effect: ({"reduction_percent": round(c.reduction_percent, 1),
                                       "p_value": c.p_value, "significant": c.significant,
                                       "iterations": c.iterations}
                                      if c.stage is not None else
                                      {"reason": c.reason, "iterations": c.iterations})
                           for c in cands},
            "sensors_disagree": [k for k, v in diag.sensors.items()
                                 if isinstance(v, dict) and v.get("disagrees_with_config")],
            **truth,
            "wall_s": round(time.perf_counter() - t0, 1)}


def _true_model_reduction(case: dict, est, val, veh, diag) -> dict:
    """The validation-gap reduction [%] (total, and the largest of one channel) of the
    true model structure, fitted from the true values as a start model, against the
    search's start model, whether it clears the practical floor, and the p-value of
    the decision's test of its predictive gain."""
    from driveline_id.diagnose import DiagnoseOptions, diagnose
    from driveline_id.models import OUTPUT_NAMES

    spec = _spec(case)
    e, t, w = SENSORS[case["sensors"]]
    init = {**(spec.values or {}), "cogs_engine": e, "cogs_transmission": t, "cogs_wheel": w}
    opts = DiagnoseOptions(max_steps=0, jobs=1)
    try:
        true = diagnose(est, val, spec.model, veh, init=init, options=opts).start
    except Exception as exc:  # noqa: BLE001 - recorded with the case
        return {"true_model_error": str(exc)[:200]}
    from driveline_id.diagnose.statistics import gain_t_test, window_gains

    # the decision's own test of the true structure against the start model: where even
    # that is not significant, the data do not show the effect to the test
    sums, _, _ = window_gains(diag.start, true, opts.window_s)
    p_true = gain_t_test(sums)[1]
    before, after = diag.start.channel_cost, true.channel_cost
    total = 100.0 * (1.0 - true.gap / diag.start.gap)
    channel = max(100.0 * (1.0 - after[ch] / before[ch]) if before[ch] > 0 else 0.0
                  for ch in OUTPUT_NAMES)
    return {"true_model_reduction_percent": round(total, 1),
            "true_model_channel_reduction_percent": round(channel, 1),
            "true_model_p_value": float(p_true),
            # both conditions of the decision, met by the true structure itself
            "findable": bool((total >= opts.min_reduction_percent
                              or channel >= opts.min_channel_reduction_percent)
                             and p_true < opts.alpha_level)}


def confusion(results: list[dict]) -> str:
    """The confusion matrix hidden -> named as text."""
    cols = ["none", *PHYSICAL, "error"]
    short = {"none": "none", "transmission_sensor_lag": "lag", "propeller_shaft_flexibility":
             "propeller", "clutch_flexibility": "clutch", "clutch_nonlinearity": "clutch_nl",
             "drive_shaft_backlash": "backlash", "quadratic_air_drag": "drag",
             "coulomb_friction": "coulomb", "error": "error"}
    rows = ["none", "transmission_sensor_lag", "drive_shaft_backlash", "clutch_nonlinearity",
            "quadratic_air_drag", "propeller_shaft_flexibility"]
    corner = "hidden \\ named"
    head = f"{corner:<16}" + "".join(f"{short[c]:>10}" for c in cols) + f"{'logs':>6}"
    lines = [head]
    for r in rows:
        sel = [x for x in results if x["hidden"] == r]
        if not sel:
            continue
        cnt = Counter(x["named"] for x in sel)
        alt = Counter(a for x in sel for a in x.get("alternatives", []))
        cells = []
        for c in cols:
            s = str(cnt.get(c, 0)) if cnt.get(c, 0) else "."
            if alt.get(c):
                s += f"({alt[c]})"
            cells.append(f"{s:>10}")
        lines.append(f"{short[r]:<16}" + "".join(cells) + f"{len(sel):>6}")
    return "\n".join(lines)


def rates(results: list[dict]) -> str:
    clean = [x for x in results if x["hidden"] == "none"]
    out = []
    if clean:
        false = sum(x["named"] != "none" for x in clean)
        out.append(f"false findings on clean logs: {false}/{len(clean)} = "
                   f"{100 * false / len(clean):.1f} %")
    for h in ("transmission_sensor_lag", "drive_shaft_backlash", "clutch_nonlinearity",
              "quadratic_air_drag", "propeller_shaft_flexibility"):
        sel = [x for x in results if x["hidden"] == h]
        if sel:
            hit = sum(_named(x, h) for x in sel)
            line = f"{h}: named in {hit}/{len(sel)} = {100 * hit / len(sel):.0f} %"
            clear = [x for x in sel if x.get("findable")]
            if clear:
                ok = sum(_named(x, h) for x in clear)
                line += (f"; where the true structure meets the decision {ok}/{len(clear)} = "
                         f"{100 * ok / len(clear):.0f} %")
            out.append(line)
    return "\n".join(out)


def _named(x: dict, h: str) -> bool:
    return x["named"] == h or h in x.get("alternatives", [])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--quick", action="store_true", help="the first 12 cases only")
    ap.add_argument("--cases", default="",
                    help="comma-separated case numbers (0-based) to run only those")
    ap.add_argument("--test-all-candidates", action="store_true",
                    help="run every candidate's predictive test (its p-value recorded also "
                         "below the practical floor)")
    ap.add_argument("--out", default="bench_diagnose_results.yaml",
                    help="YAML file of every case's result")
    args = ap.parse_args()
    import yaml

    todo = cases(args.quick)
    if args.cases:
        todo = [todo[int(i)] for i in args.cases.split(",")]
    print(f"{len(todo)} cases on {args.jobs} processes", flush=True)
    t0 = time.perf_counter()
    results = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futs = {pool.submit(run_case, c, args.test_all_candidates): c for c in todo}
        for fut in as_completed(futs):
            r = fut.result()
            results.append(r)
            true = (f"  true structure {r['true_model_reduction_percent']:5.1f} %"
                    if "true_model_reduction_percent" in r else "")
            print(f"  {r['hidden']:<28} gear {r['gear']:>2} x{r['size']:<4g} {r['sensors']:<6} "
                  f"-> {r['named']:<28} {r['wall_s']:6.1f} s{true}", flush=True)
            # after every case: they take minutes each, and a stopped run keeps them
            with open(args.out, "w", encoding="utf-8") as fh:
                yaml.safe_dump({"cases": sorted(results, key=lambda x: x["seed"])}, fh,
                               sort_keys=False)
    results.sort(key=lambda r: r["seed"])
    print()
    print(confusion(results))
    print()
    print(rates(results))
    print(f"\n{len(results)} logs in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
