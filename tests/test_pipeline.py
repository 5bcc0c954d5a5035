"""The pipeline: option parsing, rates, output-error evaluation and the params document."""

from __future__ import annotations

import pytest

from driveline_id.errors import UsageError
from driveline_id.params import entry_value, params_from_document, read_params
from driveline_id.pipeline import (
    Settings,
    command_line_rates,
    dataset,
    evaluate,
    params_document,
    parse_assignments,
    prepare_logs,
    run_fit,
)
from driveline_id.vehicle import load_vehicle


def test_assignments_parse_and_name_the_bad_item():
    assert parse_assignments(["k=70000", " c = 1e3"], "--fix") == {"k": 70000.0, "c": 1000.0}
    with pytest.raises(UsageError, match=r"--fix 'k': expected NAME=VALUE"):
        parse_assignments(["k"], "--fix")
    with pytest.raises(UsageError, match=r"--set 'k=stiff': 'stiff' is not a number"):
        parse_assignments(["k=stiff"], "--set")


def test_rates_a_truck_takes_the_thesis_grid_a_bench_its_data():
    truck, bench = load_vehicle(None), load_vehicle("bench_two_mass")
    assert command_line_rates(truck, None, None) == (100.0, 6.0, False)
    assert command_line_rates(truck, 50.0, 0.0) == (50.0, None, False)
    assert command_line_rates(bench, None, None) == (None, None, True)
    assert command_line_rates(bench, 500.0, 40.0) == (500.0, 40.0, False)


@pytest.fixture(scope="module")
def trial2(data_dir):
    truth = read_params(data_dir / "trial2.truth.yaml")
    veh = load_vehicle(None)
    lg = prepare_logs([str(data_dir / "trial2.csv")], Settings(model=truth.model_name), veh)[0]
    return truth, veh, lg


def test_evaluate_the_truth_explains_the_log_and_a_wrong_stiffness_does_not(trial2):
    truth, veh, lg = trial2
    ds = dataset(lg.validation)
    good = evaluate(truth.model_name, truth.values, ds, vehicle=veh)
    # the cog-timing shift drops the last samples, whose readings lie past the log's end
    assert len(ds.t) - 10 <= good.n <= len(ds.t) and good.y_hat.shape == good.y.shape
    assert min(good.fit_percent.values()) > 95.0
    soft = evaluate(truth.model_name, {**truth.values, "k": 0.5 * truth.values["k"]}, ds,
                    vehicle=veh)
    assert soft.cost_per_sample > 2.0 * good.cost_per_sample
    assert soft.fit_percent["wheel_speed"] < good.fit_percent["wheel_speed"]


def test_params_document_reads_back_as_the_fit(simulated_log):
    path, truth = simulated_log("pipe", model="model1", gear=3, duration=30.0, seed=8)
    settings = Settings(model="model1", gear=3)
    res, logs, vals, veh = run_fit([path], settings)
    doc = params_document(res, logs, vals, veh, settings)
    assert doc["schema"] == "drvid.params/1" and doc["model"] == "model1" and doc["gear"] == 3
    assert doc["data"]["sha256"] == [logs[0].sha256]
    pf = params_from_document(doc, "in-memory.yaml")
    for name, value in res.values[0].items():
        if name in doc["parameters"]:
            assert pf.values[name] == pytest.approx(value, rel=1e-12), name
            assert entry_value(doc["parameters"][name]) == pytest.approx(value, rel=1e-12)
    k_true = truth["parameters"]["k"]["value"]
    assert pf.values["k"] == pytest.approx(k_true, rel=0.05)
    assert doc["fit"]["validation"]["cost_per_sample"] == pytest.approx(
        vals[0].cost_per_sample)
    assert doc["fit"]["validation"]["nrmse_fit_percent"] == pytest.approx(vals[0].fit_percent)
