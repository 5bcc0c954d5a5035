"""Synthetic drives: cog-wheel sensor, filter, accelerator profile, logger, `drvid simulate`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.errors import InputError, ModelError
from driveline_id.models import build_model
from driveline_id.simulate import simulate
from driveline_id.synthetic import (
    LOG_COLUMNS,
    DriveSpec,
    SensorSpec,
    cog_passage_times,
    cog_speed,
    first_order_filter,
    fuel_torque,
    synthesize,
    write_log,
    write_truth,
)
from driveline_id.vehicle import load_vehicle

ROOT = Path(__file__).resolve().parents[1]


def _quiet(spec: DriveSpec) -> DriveSpec:
    """The same drive with noise-free, unquantised sensors."""
    spec.engine_sensor = SensorSpec(120)
    spec.transmission_sensor = SensorSpec(40)
    spec.wheel_sensor = SensorSpec(100)
    return spec


@pytest.fixture(scope="module")
def lag_drive():
    spec = DriveSpec(model="model1+transmission_sensor_lag", gear=1, duration=20.0, seed=7,
                     values={"alpha": 0.12})
    return spec, *synthesize(spec)


@pytest.fixture(scope="module")
def quiet_drive():
    spec = _quiet(DriveSpec(model="model1+transmission_sensor_lag", gear=1, duration=20.0,
                            seed=11))
    return spec, *synthesize(spec)


# --- cog-wheel sensor ------------------------------------------------------------------
def test_cog_measurement_of_a_constant_speed_is_exact():
    t = np.arange(0.0, 2.0 + 1e-12, 1e-3)
    rng = np.random.default_rng(0)
    for cogs, w in ((40, 7.3), (120, 119.0), (100, 2.0)):
        tq = np.sort(rng.uniform(0.5, 2.0, 200))
        meas = cog_speed(t, np.full(len(t), w), cogs, tq, phase=rng.uniform(0, 0.1))
        # exact up to the rounding of passage times (~1e-16 s) over a 0.4 ms interval
        np.testing.assert_allclose(meas, w, rtol=1e-10)


def test_cog_measurement_of_a_ramp_lags_half_a_cog_interval():
    """On a ramp the measurement is the true speed at the middle of the last complete
    cog interval: half an interval behind the last passage, and on average one
    interval behind the instant it is read."""
    w0, acc, cogs = 5.0, 2.0, 40
    pitch = 2 * math.pi / cogs
    t = np.arange(0.0, 3.0 + 1e-12, 1e-3)
    passages = cog_passage_times(t, w0 + acc * t, cogs)
    n = np.arange(len(passages))                             # theta = n pitch (phase 0)
    exact = (-w0 + np.sqrt(w0**2 + 2 * acc * n * pitch)) / acc
    np.testing.assert_allclose(passages, exact, rtol=0, atol=1e-12)

    tq = np.sort(np.random.default_rng(1).uniform(0.5, 3.0, 500))
    meas = cog_speed(t, w0 + acc * t, cogs, tq)
    k = np.searchsorted(exact, tq, side="right") - 1
    last, before = exact[k], exact[k - 1]
    interval = last - before
    t_true = (meas - w0) / acc                               # when the true speed was meas
    np.testing.assert_allclose(last - t_true, interval / 2, rtol=1e-8)
    lag = (tq - t_true) / interval
    assert 0.9 < lag.mean() < 1.1
    assert np.all((lag >= 0.5 - 1e-9) & (lag <= 1.5 + 1e-6))


def test_cog_passages_of_an_oscillating_speed():
    """The Hermite angle between 1 ms grid points locates passages to < 1 us."""
    t = np.arange(0.0, 2.0 + 1e-12, 1e-3)
    w = 10.0 + 3.0 * np.sin(4.0 * t)
    cogs, phase = 100, 0.01
    T = cog_passage_times(t, w, cogs, phase)
    theta = lambda s: 10.0 * s + 0.75 * (1.0 - np.cos(4.0 * s))   # noqa: E731
    levels = phase + 2 * math.pi / cogs * np.arange(len(T))
    assert abs(theta(T[0]) - phase) < 1e-6
    # the grid angle is a trapezoidal integral: compare increments, not absolute angles
    err_angle = np.abs(np.diff(theta(T)) - np.diff(levels))
    assert np.max(err_angle / w.min()) < 1e-6


def test_cog_sensor_rejects_standstill():
    t = np.arange(0.0, 1.0, 1e-3)
    with pytest.raises(InputError, match="positive"):
        cog_speed(t, 1.0 - t * 2, 40, np.array([0.5]))


def test_first_order_filter_step_response():
    h, alpha = 1e-3, 0.1
    y = first_order_filter(np.ones(1001), h, alpha, 0.0)
    tt = np.arange(1001) * h
    np.testing.assert_allclose(y, 1.0 - np.exp(-tt / alpha), rtol=1e-12, atol=1e-15)


# --- the log -----------------------------------------------------------------------------
def test_log_columns_and_logging_intervals(lag_drive):
    _, log, _ = lag_drive
    assert list(log.columns) == list(LOG_COLUMNS)
    assert log["time"].iloc[0] == 0.0 and log["time"].iloc[-1] <= 20.0
    dt = np.diff(log["time"].to_numpy())
    assert np.all(dt >= 0.05 - 1e-9) and np.all(dt <= 0.11 + 1e-9)
    assert 0.075 < dt.mean() < 0.085
    assert set(log["gear"]) == {1} and log["gear"].dtype.kind == "i"
    assert not log.isna().any().any()


def test_speeds_are_plausible_for_the_gear(lag_drive):
    _, log, truth = lag_drive
    i_t, i_f = truth["ratios"]["i_t"], truth["ratios"]["i_f"]
    w0 = truth["synthetic"]["initial_wheel_speed"]
    assert 0.5 * w0 < log["wheel_speed"].min() and log["wheel_speed"].max() < 1.6 * w0
    assert np.median(log["engine_speed"] / log["transmission_speed"]) == pytest.approx(i_t,
                                                                                      rel=0.01)
    assert np.median(log["transmission_speed"] / log["wheel_speed"]) == pytest.approx(i_f,
                                                                                     rel=0.01)


def test_accelerator_profile(lag_drive):
    spec, log, truth = lag_drive
    steps = truth["synthetic"]["accelerator"]["steps"]
    times, levels, ramps = (np.array(steps[k]) for k in ("time_s", "level_Nm", "ramp_s"))
    assert len(times) >= 5
    assert 1.0 <= times[0] <= 2.0                                  # initial hold
    assert np.all((np.diff(times) >= 1.5) & (np.diff(times) <= 4.0))
    assert np.all((ramps >= 0.2) & (ramps <= 0.4))
    M0 = truth["synthetic"]["initial_fuel_torque"]
    jumps = np.diff(np.concatenate(([M0], levels)))
    assert np.all(jumps[::2] > 0) and np.all(jumps[1::2] < 0)     # press, release, ...
    at_limit = (levels <= 1e-9) | (levels >= 2300 - 1e-9)
    assert np.all((np.abs(jumps) >= spec.min_step - 1e-3) | at_limit)
    assert np.all((levels >= 0) & (levels <= 2300))
    # steps fall between logging instants, and each row carries the torque at its instant
    assert not np.any(np.isin(np.round(times, 6), np.round(log["time"].to_numpy(), 6)))
    np.testing.assert_allclose(log["engine_torque"], fuel_torque(
        {"time": times, "level": levels, "ramp": ramps}, M0, log["time"].to_numpy()),
        atol=0.006)


def test_uphill_torque_holds_the_truck():
    """Trial-3 like: gear 5 on a 16 % slope; the released pedal still holds the truck."""
    spec = DriveSpec(gear=5, slope_percent=16.0, duration=20.0, seed=3)
    log, truth = synthesize(spec)
    veh = load_vehicle()
    assert truth["load"]["value"] == pytest.approx(veh.load_from_slope(16.0))
    hold = truth["synthetic"]["initial_fuel_torque"]
    assert hold > 900.0
    assert log["engine_torque"].min() > 0.4 * hold
    w0 = truth["synthetic"]["initial_wheel_speed"]
    assert 0.6 * w0 < log["wheel_speed"].min() and log["wheel_speed"].max() < 1.5 * w0


def test_friction_is_the_stated_function_of_engine_speed(quiet_drive):
    _, log, truth = quiet_drive
    f0, f1 = truth["synthetic"]["friction"]["coefficients"]
    assert (f0, f1) == (60.0, 0.25)
    np.testing.assert_allclose(log["friction_torque"], f0 + f1 * log["engine_speed"],
                               atol=0.02)


def test_friction_feedback_is_simulated(quiet_drive):
    """Model 1 with M_fr:m = f0 + f1 omega_m is Model 1 with b1 + f1 driven by M_m - f0:
    re-simulating that way reproduces the logged (noise-free) engine speed."""
    spec, log, truth = quiet_drive
    m = build_model("model1+transmission_sensor_lag", gear=1)
    p = {k: v["value"] for k, v in truth["parameters"].items()}
    p["b1"] += 0.25
    p["l"] = truth["load"]["value"]
    steps = truth["synthetic"]["accelerator"]["steps"]
    prof = {"time": steps["time_s"], "level": steps["level_Nm"], "ramp": steps["ramp_s"]}
    t = np.arange(0.0, log["time"].iloc[-1] + 1e-9, 1e-3)
    u = fuel_torque(prof, truth["synthetic"]["initial_fuel_torque"], t) - 60.0
    tr = simulate(m, p, t, u, np.array(truth["initial_state"]["values"]))
    w = np.interp(log["time"], t, tr.x[:, 1])
    assert np.max(np.abs(w - log["engine_speed"])) < 0.05
    # a friction frozen at its initial value would give clearly different speeds
    p["b1"] -= 0.25
    x0 = np.array(truth["initial_state"]["values"])
    frozen = simulate(m, p, t, u - 0.25 * x0[1], x0)
    w = np.interp(log["time"], t, frozen.x[:, 1])
    assert np.max(np.abs(w - log["engine_speed"])) > 1.0


def test_transmission_sensor_lag_is_alpha(quiet_drive):
    """The noise-free transmission speed is the engine speed / i_t through 1/(1 + alpha s)
    and the cog measurement: the best first-order fit has the true alpha = 0.10 s plus the
    sensor's mean lag of one cog interval (2 pi / 40 / 7.3 rad/s = 21 ms in gear 1)."""
    _, log, truth = quiet_drive
    i_t = truth["ratios"]["i_t"]
    assert truth["parameters"]["alpha"]["value"] == pytest.approx(0.10)
    h = 1e-3
    t = np.arange(0.0, log["time"].iloc[-1] + 1e-9, h)
    x = np.interp(t, log["time"], log["engine_speed"]) / i_t
    cost = {}
    for a in np.arange(0.06, 0.16, 0.005):
        y = first_order_filter(x, h, a, x[0])
        cost[a] = np.sum((np.interp(log["time"], t, y) - log["transmission_speed"]) ** 2)
    best = min(cost, key=cost.get)
    cog_interval = 2 * math.pi / 40 / log["transmission_speed"].mean()
    assert best == pytest.approx(0.10 + cog_interval, abs=0.006)
    # without the effect the transmission speed follows the engine speed much closer
    spec = _quiet(DriveSpec(model="model1", gear=1, duration=20.0, seed=11))
    plain, _ = synthesize(spec)
    gap_plain = np.sum((plain["transmission_speed"] - plain["engine_speed"] / i_t) ** 2)
    gap_lag = np.sum((log["transmission_speed"] - log["engine_speed"] / i_t) ** 2)
    assert gap_plain < 0.05 * gap_lag


def test_transmission_sensor_sits_on_the_output_shaft_in_model2():
    log, truth = synthesize(_quiet(DriveSpec(model="model2", gear=3, duration=8.0, seed=2)))
    assert truth["initial_state"]["names"][3] == "theta_t_dot"
    i_t = truth["ratios"]["i_t"]
    ratio = log["engine_speed"] / log["transmission_speed"]
    assert np.median(ratio) == pytest.approx(i_t, rel=2e-3)
    assert "theta_t" in truth["synthetic"]["sensors"]["transmission"]["measures"]


def test_same_spec_same_log_and_seeds_differ(lag_drive):
    spec, log, truth = lag_drive
    log2, truth2 = synthesize(spec)
    pd.testing.assert_frame_equal(log, log2, check_exact=True)
    assert truth == truth2


# --- truth --------------------------------------------------------------------------------
def test_truth_is_a_params_file(lag_drive, tmp_path):
    spec, _, truth = lag_drive
    path = tmp_path / "t.truth.yaml"
    write_truth(path, truth)
    doc = yaml.safe_load(path.read_text())
    for key in ("schema", "model", "effects", "vehicle", "gear", "ratios", "parameters",
                "load", "road_slope_percent", "initial_state", "synthetic"):
        assert key in doc
    assert doc["schema"] == "drvid.params/1"
    assert doc["model"] == "model1" and doc["effects"] == ["transmission_sensor_lag"]
    assert doc["parameters"]["alpha"] == {"value": 0.12, "unit": "s", "fixed": False}
    assert set(doc["parameters"]) == {"J1", "J2", "k", "c", "b1", "b2", "alpha"}
    assert doc["synthetic"]["seed"] == 7
    assert doc["synthetic"]["sensors"]["transmission"]["cogs"] == 40
    assert doc["synthetic"]["logger"]["interval_s"] == [0.05, 0.11]
    params = pytest.importorskip("driveline_id.params")
    pf = params.read_params(path)
    assert pf.model_name == "model1+transmission_sensor_lag"
    assert pf.values["alpha"] == 0.12 and pf.values["l"] == pytest.approx(549.12)


def test_truth_initial_state_is_stationary(lag_drive):
    _, log, truth = lag_drive
    m = build_model("model1+transmission_sensor_lag", gear=1)
    p = {k: v["value"] for k, v in truth["parameters"].items()}
    p["l"] = truth["load"]["value"]
    x0 = np.array(truth["initial_state"]["values"])
    M0 = truth["synthetic"]["initial_fuel_torque"]
    u0 = M0 - (60.0 + 0.25 * x0[1])
    np.testing.assert_allclose(m.rhs(x0, u0, m.parameter_vector(p)), 0.0, atol=1e-8)
    assert x0[2] == pytest.approx(truth["synthetic"]["initial_wheel_speed"])


# --- errors ---------------------------------------------------------------------------------
def test_bad_specs():
    with pytest.raises(ModelError, match="known effects"):
        synthesize(DriveSpec(model="model1+lag", duration=2.0))
    with pytest.raises(ModelError, match="J1, J2, k, c, b1, b2, l"):
        synthesize(DriveSpec(values={"alpha": 0.1}, duration=2.0))
    with pytest.raises(InputError, match="duration"):
        synthesize(DriveSpec(duration=0.0))
    with pytest.raises(InputError, match="shorter than one logging interval"):
        synthesize(DriveSpec(duration=0.01))
    with pytest.raises(InputError, match="must be > 0"):
        synthesize(DriveSpec(values={"k": -1.0}, duration=2.0))
    with pytest.raises(InputError, match="fuel torque"):
        synthesize(DriveSpec(gear=13, slope_percent=30.0, duration=2.0))
    with pytest.raises(InputError, match="log_interval"):
        synthesize(DriveSpec(log_interval=(0.0501, 0.0509), duration=2.0))


def test_write_log_rejects_other_formats(lag_drive, tmp_path):
    with pytest.raises(InputError, match=".csv or .parquet"):
        write_log(tmp_path / "x.txt", lag_drive[1])
    assert list(tmp_path.iterdir()) == []


# --- drvid simulate -------------------------------------------------------------------------
def _run(args, cwd=None):
    return CliRunner().invoke(main, args, catch_exceptions=False)


@pytest.fixture(scope="module")
def cli_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    common = ["simulate", "--model", "model1+transmission_sensor_lag", "--gear", "1",
              "--duration", "10"]
    out = {}
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        r = _run([*common, "--seed", str(seed), "--set", "alpha=0.12",
                  "--out", str(d / f"{name}.csv")])
        assert r.exit_code == 0, r.output
        out[name] = d / f"{name}.csv"
    r = _run([*common, "--seed", "5", "--set", "alpha=0.12", "--out", str(d / "a.parquet"),
              "--truth", str(d / "pq_truth.yaml")])
    assert r.exit_code == 0, r.output
    out["parquet"] = d / "a.parquet"
    out["dir"] = d
    return out


def test_cli_writes_log_and_truth(cli_logs):
    a = cli_logs["a"]
    truth = a.with_name("a.truth.yaml")
    assert truth.exists()
    doc = yaml.safe_load(truth.read_text())
    assert doc["parameters"]["alpha"]["value"] == 0.12 and doc["synthetic"]["seed"] == 5
    log = pd.read_csv(a)
    assert list(log.columns) == list(LOG_COLUMNS)
    dt = np.diff(log["time"].to_numpy())
    assert np.all(dt >= 0.05 - 1e-9) and np.all(dt <= 0.11 + 1e-9)
    # no temporary files left behind
    assert not [p for p in cli_logs["dir"].iterdir() if p.name.startswith(".")]


def test_cli_same_seed_same_file_other_seed_other_file(cli_logs):
    a, b, c = (cli_logs[k].read_bytes() for k in "abc")
    assert a == b
    assert a != c
    assert (cli_logs["a"].with_name("a.truth.yaml").read_bytes()
            == cli_logs["b"].with_name("b.truth.yaml").read_bytes())


def test_cli_parquet_equals_csv(cli_logs):
    pq = pd.read_parquet(cli_logs["parquet"])
    csv = pd.read_csv(cli_logs["a"])
    pd.testing.assert_frame_equal(pq, csv, check_exact=False, rtol=1e-12)
    assert (cli_logs["dir"] / "pq_truth.yaml").exists()


def test_cli_output_passes_inspect(cli_logs):
    pytest.importorskip("cli.inspect_cmd")
    for key in ("a", "parquet"):
        r = CliRunner().invoke(main, ["inspect", str(cli_logs[key])])
        assert r.exit_code == 0, r.output
        assert "0.0 % outside 0.05-0.11 s" in r.output


@pytest.mark.parametrize("args, code, message", [
    (["--set", "alpha"], 2, "NAME=VALUE"),
    (["--set", "alpha=fast"], 2, "not a number"),
    (["--set", "k_c=1"], 2, "J1, J2, k, c, b1, b2, l"),
    (["--model", "model4"], 2, "known models: model1, model2, model3"),
    (["--gear", "13", "--slope", "30"], 1, "fuel torque"),
    (["--gear", "15"], 1, "gears 1-14"),
])
def test_cli_errors(tmp_path, args, code, message):
    out = tmp_path / "x.csv"
    r = CliRunner().invoke(main, ["simulate", "--duration", "2", *args, "--out", str(out)])
    assert r.exit_code == code, r.output
    assert message in r.output
    assert "Traceback" not in r.output
    assert not out.exists() and not out.with_name("x.truth.yaml").exists()


def test_cli_rejects_bad_out(tmp_path):
    r = CliRunner().invoke(main, ["simulate", "--out", str(tmp_path / "x.txt")])
    assert r.exit_code == 2 and ".csv, .parquet or .mf4" in r.output
    r = CliRunner().invoke(main, ["simulate", "--duration", "2",
                                  "--out", str(tmp_path / "no" / "x.csv")])
    assert r.exit_code == 1 and "does not exist" in r.output


def test_cli_help_has_an_example():
    r = CliRunner().invoke(main, ["simulate", "--help"])
    assert r.exit_code == 0
    assert "Example" in r.output and "drvid simulate" in r.output


# --- sample data ------------------------------------------------------------------------------
TRIALS = {"trial1": (1, 0.0), "trial2": (5, 0.0), "trial3": (5, 16.0), "trial4": (8, 0.0)}


@pytest.mark.parametrize("name", sorted(TRIALS))
def test_sample_data(name):
    csv = ROOT / "data" / f"{name}.csv"
    if not csv.exists():
        pytest.skip("sample data not generated")
    gear, slope = TRIALS[name]
    log = pd.read_csv(csv)
    truth = yaml.safe_load((ROOT / "data" / f"{name}.truth.yaml").read_text())
    assert list(log.columns) == list(LOG_COLUMNS)
    assert set(log["gear"]) == {gear} and truth["gear"] == gear
    assert truth["road_slope_percent"] == slope
    assert truth["effects"] == ["transmission_sensor_lag"]
    assert 119.0 < log["time"].iloc[-1] <= 120.0
    if name == "trial1":
        pd.testing.assert_frame_equal(pd.read_parquet(ROOT / "data" / "trial1.parquet"), log,
                                      check_exact=False, rtol=1e-12)


def _script():
    import importlib.util
    if not (ROOT / "data" / "trial1.csv").exists():
        pytest.skip("sample data not generated")
    spec = importlib.util.spec_from_file_location("make_sample_data",
                                                  ROOT / "scripts" / "make_sample_data.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_sample_data_start_regenerates():
    """The first 10 s of trial1 come out of the script's settings again (independent
    random streams: a shorter drive is the start of a longer one)."""
    mod = _script()
    gear, slope, seed, _ = mod.TRIALS["trial1"]
    log, _ = synthesize(DriveSpec(model=mod.MODEL, gear=gear, slope_percent=slope,
                                  duration=10.0, seed=seed, values={"alpha": mod.ALPHA}))
    ref = pd.read_csv(ROOT / "data" / "trial1.csv").iloc[:len(log)]
    pd.testing.assert_frame_equal(log, ref, check_exact=False, rtol=0, atol=0.0101)
    assert (log.to_numpy() != ref.to_numpy()).sum() <= 3     # rounding ties at most


@pytest.mark.slow
def test_sample_data_regenerates_exactly(tmp_path):
    mod = _script()
    mod.make(tmp_path, only=["trial1"])
    assert (tmp_path / "trial1.csv").read_bytes() == (ROOT / "data" / "trial1.csv").read_bytes()
    # the Parquet file: the same columns, types and values bit for bit (its bytes also
    # carry the writing library's version)
    import pyarrow.parquet as pq

    got, want = (pq.read_table(d / "trial1.parquet") for d in (tmp_path, ROOT / "data"))
    assert got.schema.names == want.schema.names and got.schema.types == want.schema.types
    assert got.equals(want)
    # the truth's full-precision numbers (the initial state solves for the drive's
    # equilibrium) may move in their last bit with the linear-algebra library
    _assert_same_document(yaml.safe_load((tmp_path / "trial1.truth.yaml").read_text()),
                          yaml.safe_load((ROOT / "data" / "trial1.truth.yaml").read_text()))


def _assert_same_document(got, want, where: str = "") -> None:
    """Equal structure and text; floats within 4 units in the last place."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), where
        for k in want:
            _assert_same_document(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (a, b) in enumerate(zip(got, want, strict=True)):
            _assert_same_document(a, b, f"{where}[{i}]")
    elif isinstance(want, float):
        assert isinstance(got, float) and abs(got - want) <= 4 * np.spacing(abs(want)), where
    else:
        assert got == want, where
