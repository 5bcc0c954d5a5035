"""Any two-inertia driveline: bench configs, signed speeds, optional channels, torque
scale, rates from the data, Coulomb friction, diagnose on a bench; trucks unchanged."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id import rates
from driveline_id.bench import simulate_bench
from driveline_id.diagnose import DiagnoseOptions
from driveline_id.diagnose import diagnose as run_diagnose
from driveline_id.diagnose.candidates import default_candidates
from driveline_id.errors import ConfigError, InputError, ModelError
from driveline_id.logs import read_log
from driveline_id.models import EFFECTS, build_model
from driveline_id.pipeline import Settings, dataset, prepare_logs
from driveline_id.vehicle import load_vehicle

#: the bench the logs come from: 20-25 % off the config's starting values
TRUE = {"J1": 0.015, "J2": 0.016, "k": 120.0, "c": 0.04}


def _write(path, **kw):
    b = simulate_bench(duration=6.0, rate_hz=1000.0, values=TRUE, **kw)
    b.frame.to_csv(path, index=False)
    return path, b.truth


def _fit(*args):
    r = CliRunner().invoke(main, ["fit", *map(str, args), "-q"])
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def bench_log(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("bench") / "bench.csv", seed=4)


def test_bench_config_is_a_model1_with_its_values():
    veh = load_vehicle("bench_two_mass")
    assert veh.kind == "bench" and not veh.is_truck and veh.i_t == (1.0,)
    m = build_model("model1", gear=1, vehicle=veh)
    d = m.default_values()
    assert (d["J1"], d["J2"], d["k"], d["l"]) == (0.012, 0.02, 150.0, 0.0)
    assert veh.columns["engine_torque"].factor == 0.8          # N m per A
    assert load_vehicle().kind == "truck"                      # the default stays a truck


def test_bench_config_errors_name_the_key(tmp_path):
    text = tmp_path / "b.yaml"
    base = yaml.safe_load(resources.files("driveline_id.configs")
                          .joinpath("bench_two_mass.yaml").read_text())
    base["torque"] = {"unit": "A"}
    text.write_text(yaml.safe_dump(base))
    with pytest.raises(ConfigError, match="torque.scale"):
        load_vehicle(text)
    base["torque"] = {"unit": "A", "scale": 0.8}
    base["plant"]["J2"] = 0.0
    text.write_text(yaml.safe_dump(base))
    with pytest.raises(ConfigError, match="plant.J2 must be > 0"):
        load_vehicle(text)


def test_models_needing_missing_quantities_say_which():
    veh = load_vehicle("bench_two_mass")
    with pytest.raises(ModelError, match=r"J_f.*a bench has no final drive"):
        build_model("model1+propeller_shaft_flexibility", gear=1, vehicle=veh)
    with pytest.raises(ModelError, match=r"J2.*J_t1, J_t2"):
        build_model("model2", gear=1, vehicle=veh)
    with pytest.raises(ModelError, match="A_a"):
        build_model("model1+quadratic_air_drag", gear=1, vehicle=veh)


def test_signed_speeds_and_optional_channels(bench_log, tmp_path):
    path, _ = bench_log
    veh = load_vehicle("bench_two_mass")
    log = read_log(path, vehicle=veh)
    assert log.engine_speed.min() < -2 and log.engine_speed.max() > 2   # reverses
    assert np.isnan(log.transmission_speed).all()                        # not logged
    assert not log.friction_torque.any()
    # a truck config keeps rejecting reversing shafts
    frame = pd.read_csv(path)
    frame = frame.rename(columns={"motor_speed": "engine_speed", "load_speed": "wheel_speed",
                                  "motor_current": "engine_torque"})
    frame["transmission_speed"] = frame["engine_speed"]
    frame["friction_torque"] = 0.0
    frame["gear"] = 1
    frame.to_csv(tmp_path / "as_truck.csv", index=False)
    with pytest.raises(InputError, match="a driving truck's shafts turn forwards"):
        read_log(tmp_path / "as_truck.csv")


def test_a_load_speed_mapped_as_shaft_input_is_named(bench_log, tmp_path):
    path, _ = bench_log
    frame = pd.read_csv(path)
    frame["load_copy"] = frame["load_speed"]
    frame["motor_copy"] = frame["motor_speed"]
    frame.to_csv(tmp_path / "mapped.csv", index=False)
    cols = tmp_path / "c.yaml"
    cols.write_text("motor_speed: motor_speed\nshaft_input_speed: load_copy\n"
                    "load_speed: load_speed\ntorque: {column: motor_current, unit: A}\n")
    veh = load_vehicle("bench_two_mass")
    st = Settings(model="model1", vehicle="bench_two_mass", rate_hz=None, filter_hz=None,
                  auto_filter=True, columns=str(cols))
    (lg,) = prepare_logs([str(tmp_path / "mapped.csv")], st, veh, with_validation=False)
    assert any("map a load-side speed as load_speed" in w for w in lg.warnings)
    cols.write_text(cols.read_text().replace("load_copy", "motor_copy"))
    (lg,) = prepare_logs([str(tmp_path / "mapped.csv")], st, veh, with_validation=False)
    assert not any("load-side" in w for w in lg.warnings)


def test_rates_from_the_data():
    veh, truck = load_vehicle("bench_two_mass"), load_vehicle()
    t = np.arange(0, 5, 1 / 2500.0)
    assert rates.grid_rate(veh, t) == 2500.0
    # 5 x the shaft resonance (22.5 Hz from the config), under 0.8 x Nyquist
    assert rates.filter_cutoff(veh, 2500.0) == pytest.approx(113.0, abs=0.5)
    assert rates.filter_cutoff(veh, 200.0) == 80.0
    assert (rates.grid_rate(truck, t), rates.filter_cutoff(truck, 2500.0)) == (100.0, 6.0)
    assert "2500 Hz" in rates.downsampling_warning(t, 100.0)
    assert rates.downsampling_warning(np.arange(0, 5, 0.08), 100.0) is None
    assert rates.residual_lags(truck, 1000.0) == 25
    assert rates.residual_lags(veh, 1000.0) == pytest.approx(10 * 1000 / 22.5, abs=1)


def test_bench_fit_with_the_config_alone(bench_log, tmp_path):
    path, truth = bench_log
    out = tmp_path / "p.yaml"
    _fit(path, "--vehicle", "bench_two_mass", "--out", out)
    doc = yaml.safe_load(out.read_text())
    assert doc["model"] == "model1" and doc["data"]["resample_hz"] == 1000.0
    assert doc["data"]["filter_hz"] == pytest.approx(113.0, abs=0.5)
    assert doc["data"]["speeds_used"] == [["engine_speed", "wheel_speed"]]
    assert "road_slope_percent" not in doc and doc["plant"]["torque_scale"] == 0.8
    for name in ("J1", "J2", "k"):
        got = doc["parameters"][name]["value_full"] if "value_full" in \
            doc["parameters"][name] else doc["parameters"][name]["value"]
        assert got == pytest.approx(truth[name], rel=0.02), name


def test_coulomb_friction_recovered(tmp_path):
    path, truth = _write(tmp_path / "fc.csv", seed=5, Fc1=0.05, Fc2=0.03)
    out = tmp_path / "p.yaml"
    _fit(path, "--vehicle", "bench_two_mass", "--model", "model1+coulomb_friction",
         "--out", out)
    doc = yaml.safe_load(out.read_text())
    for name in ("Fc1", "Fc2", "J1", "J2", "k"):
        e = doc["parameters"][name]
        assert e.get("value_full", e["value"]) == pytest.approx(truth[name], rel=0.1), name


def test_inspect_prints_short_intervals_and_warns_of_down_sampling(bench_log):
    path, _ = bench_log
    r = CliRunner().invoke(main, ["inspect", str(path), "--vehicle", "bench_two_mass"])
    assert r.exit_code == 0, r.output
    assert "median 1 ms" in r.output and "1000 Hz grid" in r.output
    assert "motor speed (J1)" in r.output and "transmission speed" not in r.output
    r = CliRunner().invoke(main, ["inspect", str(path), "--vehicle", "bench_two_mass",
                                  "--rate", "100"])
    assert "resampled to a 100 Hz grid" in r.output and "--rate 1000" in r.output


def test_a_truck_grid_on_a_bench_log_fails_naming_rate_and_filter(bench_log, tmp_path):
    path, _ = bench_log
    r = CliRunner().invoke(main, ["fit", str(path), "--vehicle", "bench_two_mass", "--rate",
                                  "100", "--filter-hz", "6", "--out", str(tmp_path / "p.yaml")])
    assert r.exit_code == 1 and not (tmp_path / "p.yaml").exists()
    assert "Omit --rate and --filter-hz" in r.output, r.output


def test_candidate_rule_keeps_the_truck_set(bench_log):
    truck, veh = load_vehicle(), load_vehicle("bench_two_mass")

    class Forward:
        y = np.array([[100.0, 50.0, 2.0], [120.0, 60.0, 2.5]])

    cands, left = default_candidates(truck, [Forward()], "model1", 1)
    assert cands == tuple(e for e in EFFECTS if e != "coulomb_friction") and not left
    class Reversing:
        y = np.array([[10.0, 5.0, 2.0], [-12.0, -6.0, -2.5]])

    assert "coulomb_friction" in default_candidates(truck, [Reversing()], "model1", 1)[0]
    cands, left = default_candidates(veh, [Forward()], "model1", 1)
    assert "coulomb_friction" in cands and "transmission_sensor_lag" in cands
    assert {"propeller_shaft_flexibility", "clutch_flexibility", "quadratic_air_drag",
            "cog_wheel_averaging"} <= set(left)


def test_diagnose_finds_hidden_coulomb_friction(tmp_path):
    path, truth = _write(tmp_path / "fc.csv", seed=6, Fc1=0.05, Fc2=0.03)
    veh = load_vehicle("bench_two_mass")
    st = Settings(model="model1", vehicle="bench_two_mass", rate_hz=None, filter_hz=None,
                  auto_filter=True)
    logs = prepare_logs([str(path)], st, veh)
    opts = DiagnoseOptions(max_steps=1, sensors="config", jobs=1,
                           candidates=("transmission_sensor_lag", "coulomb_friction"))
    d = run_diagnose([dataset(lg.estimation) for lg in logs],
                     [dataset(lg.validation) for lg in logs], "model1", veh, options=opts)
    assert [f.effect for f in d.findings] == ["coulomb_friction"]
    assert d.final.fit.values[0]["Fc1"] == pytest.approx(truth["Fc1"], rel=0.1)


def test_init_config_writes_a_loadable_template(tmp_path):
    for kind in ("bench", "truck"):
        out = tmp_path / f"{kind}.yaml"
        r = CliRunner().invoke(main, ["init-config", "--kind", kind, "--out", str(out)])
        assert r.exit_code == 0, r.output
        assert out.read_text().startswith("# drvid plant config")
        assert load_vehicle(out).kind == kind
    r = CliRunner().invoke(main, ["init-config", "--kind", "boat", "--out", str(out)])
    assert r.exit_code == 2
