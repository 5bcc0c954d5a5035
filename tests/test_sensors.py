"""Speed sensors the vehicle config does not describe: the cog-wheel reading model.

Logs from ``drvid simulate`` with cog-wheel sensors other than the default
config's (finer and coarser), fitted and checked with the default config: the
fit estimates the cogs (``cog_wheel_averaging``, the default model), recovers the
sensor lag and the stiffness as it does with the right counts, and inspect and
fit say that the counts disagree with the config.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.logs import read_log
from driveline_id.models import build_model
from driveline_id.models.components import cog_interval, cog_reading_delay
from driveline_id.pipeline import Settings, run_fit
from driveline_id.preprocess import preprocess
from driveline_id.synthetic import DriveSpec, SensorSpec, synthesize, write_log
from driveline_id.vehicle import load_vehicle

#: cog counts (engine, transmission, wheel) of sensor sets other than the config's
#: 120/40/100: half of it, finer, and mixed
SETS = {"half": (60, 20, 50), "fine": (1000, 1000, 2000), "mixed": (240, 24, 160)}


def _log(tmp_path, name, sensors, seed, duration=120.0, model="model1+transmission_sensor_lag",
         gear=1, **values):
    e, t, w = sensors
    spec = DriveSpec(model=model, gear=gear, duration=duration, seed=seed, values=values or None,
                     engine_sensor=SensorSpec(e, 0.3, 0.01),
                     transmission_sensor=SensorSpec(t, 0.04, 0.01),
                     wheel_sensor=SensorSpec(w, 0.005, 0.001))
    df, truth = synthesize(spec)
    path = tmp_path / f"{name}.csv"
    write_log(path, df)
    return str(path), truth


def test_reading_model_delays_each_speed_by_one_cog_interval():
    m = build_model("model1+transmission_sensor_lag+cog_wheel_averaging", gear=1)
    vals = m.default_values()
    vals.update({"cogs_engine": 60.0, "cogs_transmission": 20.0, "cogs_wheel": 50.0})
    p = m.parameter_vector(vals)
    x = np.array([0.012, 118.0, 1.9, 7.1])
    u = 900.0
    y = np.asarray(m.g(x, p)).ravel()
    dy = np.asarray(m.g(np.asarray(m.f(x, u, p)).ravel(), p)).ravel()
    h = np.asarray(m.h(x, u, p)).ravel()
    for c, n in enumerate((60.0, 20.0, 50.0)):
        assert h[c] == pytest.approx(y[c] - cog_interval(y[c], n) * dy[c], rel=1e-6, abs=1e-9)
    # the smooth delay is the cog interval at speed and bounded at standstill
    assert cog_reading_delay(2.0, 100.0) == pytest.approx(cog_interval(2.0, 100.0), rel=1e-3)
    assert cog_reading_delay(0.0, 100.0) == pytest.approx(0.25)
    # without the effect the readings are the outputs
    m0 = build_model("model1+transmission_sensor_lag", gear=1)
    p0 = m0.parameter_vector({})
    assert np.asarray(m0.h(x, u, p0)).ravel() == pytest.approx(np.asarray(m0.g(x, p0)).ravel())


def test_reshifting_prepares_the_part_as_preprocessing_with_those_cogs(tmp_path):
    path, _ = _log(tmp_path, "shift", SETS["half"], seed=3, duration=30.0)
    veh = load_vehicle()
    log = read_log(path, vehicle=veh)
    a = preprocess(log, cogs=veh.sensor_cogs)
    part = a.part(10.0, 20.0)
    cogs = {"engine_speed": 60.0, "transmission_speed": 20.0, "wheel_speed": 50.0}
    b = preprocess(log, cogs=cogs).part(10.0, 20.0)
    again = part.reshifted(cogs)
    assert again.cog_shift == cogs
    assert np.array_equal(again.t, b.t)
    assert np.max(np.abs(again.y - b.y)) < 1e-12 and np.max(np.abs(again.u - b.u)) < 1e-12
    # moving the transmission samples back by 20 cogs instead of 40 changes the data
    assert np.max(np.abs(again.y[:, 1] - part.y[:, 1])) > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("set_name,seed", [("half", 31), ("fine", 32), ("mixed", 33),
                                           ("half", 34), ("fine", 35), ("mixed", 36)])
def test_fit_with_the_default_config_recovers_alpha_and_k(tmp_path, set_name, seed):
    """Sensors the config does not state: alpha within 10 %, k within 5 %; the wheel
    sensor's cogs, which decide the wheel's delay, within 20 % when they are coarse
    enough to matter."""
    path, truth = _log(tmp_path, set_name, SETS[set_name], seed=seed)
    res, _, _, _ = run_fit([path], Settings())
    v, sd = res.values[0], res.std[0]
    t = {k: e["value"] for k, e in truth["parameters"].items()}
    assert v["alpha"] == pytest.approx(t["alpha"], rel=0.10), (v["alpha"], sd["alpha"])
    assert v["k"] == pytest.approx(t["k"], rel=0.05)
    n_wheel = SETS[set_name][2]
    if n_wheel <= 200:
        # measured on these seeds: within 3 % (half, 50 cogs) to 13 % (mixed, 160 cogs,
        # a 20 ms delay at 2 rad/s); the delay it implies within 3 ms
        assert v["cogs_wheel"] == pytest.approx(n_wheel, rel=0.2)
    else:
        # a fine wheel: no measurable delay, many cogs or an error bar that says so
        assert v["cogs_wheel"] > 300 or sd["cogs_wheel"] > 0.3 * v["cogs_wheel"]


def test_inspect_and_fit_warn_when_the_cogs_disagree_with_the_config(tmp_path, monkeypatch):
    path, _ = _log(tmp_path, "half", SETS["half"], seed=41, duration=60.0)
    runner = CliRunner()
    r = runner.invoke(main, ["inspect", path])
    assert r.exit_code == 0, r.output
    assert "cogs per revolution for the wheel speed sensor, the vehicle config says 100" \
        in r.output
    assert "wheel speed sensor: " in r.output and "DISAGREES" in r.output
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(main, ["fit", path])
    assert r.exit_code == 0, r.output
    assert "the vehicle config says 100" in r.output
    doc = yaml.safe_load(open("params.yaml"))
    assert doc["effects"] == ["transmission_sensor_lag", "cog_wheel_averaging"]
    wheel = doc["sensors"]["wheel_speed"]
    assert wheel["disagrees_with_config"] is True and wheel["config_cogs"] == 100
    assert wheel["estimated_cogs"] == pytest.approx(50, rel=0.15)
    # the data were prepared with the fitted counts (to within a third of their std,
    # where the alternation stops), and validate reuses them
    cw = doc["parameters"]["cogs_wheel"]
    assert abs(doc["data"]["cog_shift"]["wheel_speed"] - cw["value"]) < 0.35 * cw["std"]
    r = runner.invoke(main, ["validate", "--no-plots"])
    assert r.exit_code == 0, r.output
    val = yaml.safe_load(open("validation.yaml"))
    assert val["nrmse_fit_percent"]["wheel_speed"] > 90


@pytest.mark.slow
def test_config_with_the_logs_sensors_agrees(tmp_path):
    """A config that states the logs' sensors (120 s logs, as the sample logs): the wheel
    sensor agrees on every seed. The transmission sensor's count is uncertain beside the
    sensor lag, which takes up most of that channel's delay (measured: 44-110 cogs for 40,
    alpha 7-15 % high): it may be flagged on one seed of four, not more."""
    from driveline_id.sensors import sensor_timing

    flagged = 0
    for seed in (42, 43, 44, 45):
        path, _ = _log(tmp_path, f"cfg{seed}", (120, 40, 100), seed=seed, duration=120.0)
        res, _, _, veh = run_fit([path], Settings())
        rep = sensor_timing(res, veh)
        assert not rep["wheel_speed"]["disagrees_with_config"], rep
        assert not rep["engine_speed"]["disagrees_with_config"], rep
        assert math.isclose(rep["wheel_speed"]["estimated_cogs"], 100, rel_tol=0.1)
        flagged += bool(rep["transmission_speed"]["disagrees_with_config"])
    assert flagged <= 1


def _config_with_sensors(tmp_path, cogs) -> str:
    """The default vehicle config with the sensors' cogs changed."""
    from pathlib import Path

    import driveline_id.vehicle as vehicle_mod

    src = Path(vehicle_mod.__file__).parent / "configs" / "scania_144l530.yaml"
    doc = yaml.safe_load(src.read_text())
    doc["sensors"] = {name: {"cogs": int(n)} for name, n in
                      zip(("engine_speed", "transmission_speed", "wheel_speed"), cogs,
                          strict=True)}
    doc["name"] = "scania_other_sensors"
    out = tmp_path / "other_sensors.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(out)


def _diagnose_effects(path, vehicle) -> list[str]:
    from driveline_id import diagnose as dg
    from driveline_id.pipeline import dataset, prepare_logs

    lg = prepare_logs([path], Settings(model="model1"), vehicle)
    d = dg.diagnose([dataset(x.estimation) for x in lg], [dataset(x.validation) for x in lg],
                    "model1", vehicle, options=dg.DiagnoseOptions(
                        max_steps=1, candidates=("transmission_sensor_lag",
                                                 "drive_shaft_backlash", "clutch_flexibility")))
    return [f.effect for f in d.findings]


@pytest.mark.slow
@pytest.mark.parametrize(("log", "config", "named"), [
    ("lag", "default", ["transmission_sensor_lag"]),
    ("lag", "right", ["transmission_sensor_lag"]),
    ("clean", "default", []),
], ids=["lag-default-config", "lag-right-config", "clean-default-config"])
def test_diagnose_with_the_default_config_names_what_the_right_config_names(
        tmp_path, log, config, named):
    """Logs recorded with half the config's cogs: a hidden sensor lag is named with the
    default config as with a config that states the sensors, and a clean log gives no
    finding (a timing error taken for a lag was the failure this guards against). One
    diagnosis per case, so that the three run on separate test workers."""
    half = SETS["half"]
    vehicle = load_vehicle(_config_with_sensors(tmp_path, half)) if config == "right" \
        else load_vehicle()
    if log == "lag":
        path, _ = _log(tmp_path, "lag_half", half, seed=51, duration=60.0)
    else:
        path, _ = _log(tmp_path, "clean_half", half, seed=52, duration=60.0, model="model1")
    assert _diagnose_effects(path, vehicle) == named


def test_the_validation_simulation_prepares_the_data_with_the_fixed_cogs_in_one_pass(
        tmp_path, monkeypatch):
    """The cogs fixed, the validation part is prepared with them before the fit: one
    pass, the simulation the fit's own alternation (data as prepared, a second pass with
    the timing settled) gives."""
    from driveline_id.diagnose.options import VALIDATION_MAX_ITER, DiagnoseOptions
    from driveline_id.diagnose.stages import simulate_validation
    from driveline_id.estimate import FitOptions, driver, fit
    from driveline_id.pipeline import dataset, prepare_logs

    model = "model1+transmission_sensor_lag+cog_wheel_averaging"
    path, _ = _log(tmp_path, "val", SETS["half"], seed=5, duration=60.0)
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model=model), veh)[0]
    est, val = dataset(lg.estimation), dataset(lg.validation)
    values = fit(model, [est], vehicle=veh).values[0]
    # the data were prepared with the config's cogs, the fit found others (half of them)
    assert values["cogs_transmission"] < 0.8 * veh.sensor_cogs["transmission_speed"]
    passes = []
    fit_pass = driver._fit_pass

    def counted(*args, **kwargs):
        passes.append(1)
        return fit_pass(*args, **kwargs)

    monkeypatch.setattr(driver, "_fit_pass", counted)
    ev = simulate_validation(model, values, val, veh)
    assert len(passes) == 1
    monkeypatch.setattr(driver, "_fit_pass", fit_pass)
    fix = {k: v for k, v in values.items() if k != "l"}
    two = fit(model, [val], vehicle=veh, options=FitOptions(
        fix=fix, estimate_load=False, cog_passes=2, fixed_loads=[values["l"]],
        state_curvature=DiagnoseOptions().state_curvature_tries[0],
        max_iter=VALIDATION_MAX_ITER, covariance=False))
    assert two.cog_passes == 2
    assert ev.cost == pytest.approx(two.cost_per_log[0], rel=1e-6)
    assert np.allclose(ev.x0, two.states[0][0], rtol=1e-4, atol=1e-6)
    assert np.array_equal(ev.t, two.datasets[0].t)


def test_the_sensor_timing_alternation_goes_on_from_a_pass_as_in_one_fit(tmp_path):
    """A fit's first pass, its alternation continued afterwards, is the fit with all its
    passes (diagnose compares several starts after one pass and moves only the best
    one's timing on)."""
    from driveline_id.estimate import FitOptions, continue_cog_passes, fit
    from driveline_id.pipeline import dataset, prepare_logs

    model = "model1+transmission_sensor_lag+cog_wheel_averaging"
    path, _ = _log(tmp_path, "alt", SETS["half"], seed=5, duration=60.0)
    veh = load_vehicle()
    est = dataset(prepare_logs([path], Settings(model=model), veh)[0].estimation)
    whole = fit(model, [est], vehicle=veh, options=FitOptions(cog_passes=3))
    assert whole.cog_passes >= 2              # the config's cogs are twice the log's
    first = fit(model, [est], vehicle=veh, options=FitOptions(cog_passes=1))
    assert first.cog_passes == 1
    went_on = continue_cog_passes(model, first, vehicle=veh,
                                  options=FitOptions(cog_passes=3))
    assert went_on.cog_passes == whole.cog_passes
    assert went_on.iterations == whole.iterations
    assert went_on.values[0] == whole.values[0] and went_on.cost == whole.cost
