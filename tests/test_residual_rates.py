"""The residual tests' error rates: the true model passes at the nominal rate, a model
that misses the sensor lag fails.

Each log is simulated by ``drvid simulate``'s generator (cog-wheel sensors, the
0.05-0.11 s logger, torque ramps between logging instants) with its own seed, in
gears 1, 5, 8 and 14, with the default config's sensors or with half their cogs.
The true parameters, with the true sensors' cogs, are validated on the whole log
(``drvid validate TRUTH LOG``): every speed's whiteness and independence test at
the 5 % level.
"""

from __future__ import annotations

import pytest

from driveline_id.params import read_params
from driveline_id.synthetic import DriveSpec, SensorSpec, synthesize, write_log, write_truth
from driveline_id.validate import run_validation

SENSOR_SETS = ((120, 40, 100), (60, 20, 50))
GEARS = (1, 5, 8, 14)


def _truth_with_sensors(truth: dict, cogs: tuple[int, int, int], drop: tuple = ()) -> dict:
    """The truth as a params file whose model reads the speeds through the log's sensors."""
    doc = dict(truth)
    doc["effects"] = [e for e in truth["effects"] if e not in drop] + ["cog_wheel_averaging"]
    params = {k: v for k, v in truth["parameters"].items()
              if not (k == "alpha" and "transmission_sensor_lag" in drop)}
    for name, n in zip(("cogs_engine", "cogs_transmission", "cogs_wheel"), cogs, strict=True):
        params[name] = {"value": float(n), "unit": "1/rev", "fixed": True}
    doc["parameters"] = params
    return doc


def _validate(tmp_path, k: int, model: str, drop: tuple = ()):
    gear = GEARS[k % len(GEARS)]
    cogs = SENSOR_SETS[(k // len(GEARS)) % len(SENSOR_SETS)]
    spec = DriveSpec(model=model, gear=gear, duration=60.0, seed=7000 + k,
                     engine_sensor=SensorSpec(cogs[0], 0.3, 0.01),
                     transmission_sensor=SensorSpec(cogs[1], 0.04, 0.01),
                     wheel_sensor=SensorSpec(cogs[2], 0.005, 0.001))
    df, truth = synthesize(spec)
    log, params = tmp_path / f"log{k}.csv", tmp_path / f"truth{k}.yaml"
    write_log(log, df)
    write_truth(params, _truth_with_sensors(truth, cogs, drop))
    res = run_validation([read_params(params)], [str(log)])
    return res.models[0].logs[0].tests


@pytest.mark.slow
def test_true_model_passes_at_the_nominal_rate(tmp_path):
    """20 logs, 120 tests at 5 %: at least 91 % pass (the binomial 2.5 % quantile of a
    pass rate of 95 % over 120 tests; measured over 20 other seeds: see README)."""
    results = []
    for k in range(20):
        tests = _validate(tmp_path, k, "model1")
        for t in tests.values():
            results += [t.whiteness.passed, t.independence.passed]
    rate = sum(results) / len(results)
    assert len(results) == 120
    assert rate >= 0.91, rate


@pytest.mark.slow
def test_model1_on_sensor_lag_logs_fails(tmp_path):
    """The true parameters without the transmission sensor filter: the transmission
    speed's whiteness test fails on every log."""
    fails = []
    for k in range(6):
        tests = _validate(tmp_path, 100 + k, "model1+transmission_sensor_lag",
                          drop=("transmission_sensor_lag",))
        fails.append(not tests["transmission_speed"].whiteness.passed)
        assert tests["transmission_speed"].whiteness.p_value < 1e-3
    assert all(fails)
