"""Tests of drvid validate: figures, residual tests, plots, HTML, errors.

The logs are simulated from the model library itself (model1 with the
transmission sensor filter, alpha = 0.1 s): the torque is linear between the
logging instants, so the logged samples describe it exactly, and the sensors
are ideal plus white noise. Fitted with the same structure, the validation
residual is then the noise alone; fitted with plain model1 the transmission
channel misses the sensor lag. Both fits are made once per module.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.innovations import Events, Readings
from driveline_id.models import build_model
from driveline_id.params import read_params
from driveline_id.simulate import simulate
from driveline_id.validate import (
    autocorrelation,
    classify_paths,
    cross_correlation,
    independence_test,
    prewhiten,
    residual_tests,
    settling,
    values_for_gear,
    whiteness_test,
)
from driveline_id.vehicle import load_vehicle

LAG_MODEL = "model1+transmission_sensor_lag"
NOISE = (0.3, 0.04, 0.005)  # rad/s: engine, transmission, wheel


def make_log(path: Path, *, duration: float = 50.0, seed: int = 0, gear: int = 1,
             model: str = LAG_MODEL, amp: float = 150.0, friction: float = 80.0) -> Path:
    """A log simulated from ``model`` with the vehicle's default parameters (alpha 0.1 s)."""
    rng = np.random.default_rng(seed)
    m = build_model(model, gear=gear, vehicle=load_vehicle())
    p = m.parameter_vector({})
    x0, u0 = m.stationary_point(p, 120.0 / (m.i_t * m.i_f))
    dt = rng.integers(50, 111, size=int(duration / 0.05) + 2) / 1000.0
    tl = np.concatenate(([0.0], np.cumsum(dt)))
    tl = tl[tl <= duration]
    # press/release around the stationary torque; each ramp runs from one logging
    # instant to a later one, so linear interpolation of the log reproduces u exactly
    ul = np.full(tl.size, u0)
    tk, sign, level = rng.uniform(1.0, 2.0), 1.0, u0
    while tk < duration:
        new = u0 + sign * amp * rng.uniform(0.6, 1.0)
        i0 = int(np.searchsorted(tl, tk))
        i1 = min(i0 + int(rng.integers(3, 5)), tl.size - 1)
        ul[i0:] = new
        ul[i0:i1 + 1] = level + (new - level) * (tl[i0:i1 + 1] - tl[i0]) / (tl[i1] - tl[i0])
        level, sign = new, -sign
        tk += rng.uniform(1.5, 3.5)
    t = np.arange(int(round(tl[-1] / 1e-3)) + 1) * 1e-3
    tr = simulate(m, p, t, np.interp(t, tl, ul), x0)
    y = np.column_stack([np.interp(tl, t, tr.y[:, j]) for j in range(3)])
    y = y + rng.normal(size=y.shape) * np.asarray(NOISE)
    pd.DataFrame({"time": tl, "engine_speed": y[:, 0], "transmission_speed": y[:, 1],
                  "wheel_speed": y[:, 2], "engine_torque": ul + friction,
                  "friction_torque": friction, "gear": gear}).to_csv(path, index=False)
    return path


def run(args: list[str]):
    return CliRunner().invoke(main, args, catch_exceptions=False)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("validate")
    log = make_log(d / "trial.csv", duration=50.0, seed=0)
    make_log(d / "trial2.csv", duration=40.0, seed=5)
    for model, out in ((LAG_MODEL, "lag.yaml"), ("model1", "m1.yaml")):
        r = run(["fit", str(log), "--model", model, "--no-cog-correction", "--quiet",
                 "--out", str(d / out)])
        assert r.exit_code == 0, r.output
    # the comparison run of both models on the fitted log's validation part
    r = run(["validate", str(d / "lag.yaml"), str(d / "m1.yaml"), "--no-cog-correction",
             "--out", str(d / "validation.yaml"), "--plot-dir", str(d / "plots"),
             "--html", str(d / "report.html"), "--horizon", "5"])
    return {"dir": d, "compare": r}


@pytest.fixture(scope="module")
def compare_doc(work):
    r = work["compare"]
    assert r.exit_code == 0, r.output
    return yaml.safe_load((work["dir"] / "validation.yaml").read_text())


# --------------------------------------------------------------------------------------
# matched and mismatched structure
# --------------------------------------------------------------------------------------
def test_matched_structure_fits_and_passes_residual_tests(compare_doc):
    assert compare_doc["schema"] == "drvid.validation/1"
    assert compare_doc["data"]["part"] == "validation"
    lag = compare_doc["models"][0]
    assert lag["model"] == LAG_MODEL
    fp = lag["nrmse_fit_percent"]
    assert fp["engine_speed"] > 95.0 and fp["wheel_speed"] > 95.0
    assert fp["transmission_speed"] > 95.0
    # the residual is the sensor noise: RMS close to its standard deviation
    for ch, s in zip(("engine_speed", "transmission_speed", "wheel_speed"), NOISE, strict=True):
        assert lag["rms"][ch] < 1.5 * s
    # six tests at 5 % fail one by chance in a quarter of the logs: the matched model
    # must not be rejected at 0.1 % (all six pass that with probability 99.4 %), the
    # mismatched one is rejected at 1e-6 (next test)
    for ch, tests in lag["residual_tests"].items():
        assert tests["autocorrelation"]["p_value"] > 1e-3, (ch, tests)
        assert tests["cross_correlation"]["p_value"] > 1e-3, (ch, tests)
    assert lag["logs"][0]["load"]["source"] == "fitted"


def test_missing_sensor_lag_shows_in_transmission_channel(compare_doc):
    lag, m1 = compare_doc["models"]
    assert m1["model"] == "model1"
    ch = "transmission_speed"
    assert m1["nrmse_fit_percent"][ch] < lag["nrmse_fit_percent"][ch] - 3.0
    assert m1["rms"][ch] > 2.0 * lag["rms"][ch]
    assert m1["cost_per_sample"] > 3.0 * lag["cost_per_sample"]
    t = m1["residual_tests"][ch]
    assert t["whiteness"] == "fail"
    assert t["autocorrelation"]["p_value"] < 1e-6
    assert t["autocorrelation"]["outside_95_percent_bound"] > 5
    assert t["autocorrelation"]["max_over_bound"] > 2.0


def test_comparison_table_on_stdout(work):
    out = work["compare"].output
    assert "lag" in out and "m1" in out
    assert "fit % transmission" in out and "whiteness transmission" in out
    assert "one-step prediction errors at the logging instants" in out
    assert "Ljung-Box" in out


def test_k_step_prediction_of_the_model_missing_the_lag(work, compare_doc):
    lag, m1 = compare_doc["models"]
    ch = "transmission_speed"
    for m in (lag, m1):
        assert m["prediction"]["horizon_samples"] == 5
        assert m["prediction"]["horizon_s"] == pytest.approx(0.05)
    # told the measurements, the model without the lag predicts 50 ms ahead better than
    # it simulates (a lag is an output error no state correction removes: a little
    # better); the matched model's simulation is already at the noise floor
    assert m1["prediction"]["nrmse_fit_percent"][ch] > m1["nrmse_fit_percent"][ch] + 0.3
    assert abs(lag["prediction"]["nrmse_fit_percent"][ch] - lag["nrmse_fit_percent"][ch]) < 1.0
    out = work["compare"].output
    assert "5-step fit % transmission" in out and "0.05 s ahead" in out


def test_k_step_prediction_paths_agree_and_approach_the_simulation(work):
    from driveline_id.logs import read_log
    from driveline_id.pipeline import dataset, evaluate
    from driveline_id.prediction import _Dynamics, k_step_prediction
    from driveline_id.preprocess import preprocess

    veh = load_vehicle()
    pf = read_params(work["dir"] / "m1.yaml")
    prep = preprocess(read_log(str(work["dir"] / "trial2.csv")))
    vals = {k: v for k, v in pf.values.items()}
    ev = evaluate("model1", vals, dataset(prep), vehicle=veh, estimate_load=True)
    m = build_model("model1", gear=1, vehicle=veh)
    vals = {k: v for k, v in {**vals, "l": ev.load}.items() if k in m.param_names}
    sim_fp = ev.fit_percent
    far = k_step_prediction(m, vals, ev.t, ev.y, ev.u, ev.y_hat, ev.x0, 1500)
    near = k_step_prediction(m, vals, ev.t, ev.y, ev.u, ev.y_hat, ev.x0, 3)
    for ch in sim_fp:
        # 15 s ahead the filter's start is forgotten: the simulation (over the later part)
        assert far.fit_percent(ev.y)[ch] == pytest.approx(sim_fp[ch], abs=1.0)
        assert near.fit_percent(ev.y)[ch] > far.fit_percent(ev.y)[ch]
    assert np.all(np.isnan(near.y_hat[:3])) and np.all(np.isfinite(near.y_hat[3:]))
    # the linear shortcut (simulation + transition matrix) is the model's own step
    p = m.parameter_vector(vals)
    dyn = _Dynamics(m, p, 0.01, 1, ev.x0, ev.u)
    xf = dyn.x_sim + 1e-3
    exact = dyn.ahead(xf, 7)
    dyn.linear = False
    np.testing.assert_allclose(dyn.ahead(xf, 7), exact, rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------------------
# plots and HTML
# --------------------------------------------------------------------------------------
KINDS = ("speeds", "transmission_zoom", "torsion", "residuals", "correlation")


def test_plots_named_as_documented(work, compare_doc):
    plots = work["dir"] / "plots"
    names = {p.name for p in plots.iterdir()}
    expected = {f"{tag}_{k}.png" for tag in ("lag", "m1") for k in (*KINDS, "prediction")}
    expected |= {"comparison_transmission_zoom.png", "comparison_speeds.png",
                 "comparison_prediction.png"}
    assert names == expected
    for n in names:
        data = (plots / n).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert compare_doc["models"][0]["plots"]["speeds"].endswith("lag_speeds.png")
    from cli.validate_cmd import validate
    for n in ("TAG_speeds.png", "TAG_transmission_zoom.png", "TAG_torsion.png",
              "TAG_residuals.png", "TAG_correlation.png", "comparison_transmission_zoom.png",
              "TAG_prediction.png", "comparison_speeds.png", "comparison_prediction.png"):
        assert n in validate.help


def test_html_is_self_contained(work):
    text = (work["dir"] / "report.html").read_text()
    assert text.startswith("<!DOCTYPE html>")
    assert text.count("src='data:image/png;base64,") == 15
    assert "<table>" in text and "fit % transmission" in text
    assert "http://" not in text and "https://" not in text


# --------------------------------------------------------------------------------------
# default mode and another log
# --------------------------------------------------------------------------------------
def test_default_reads_params_yaml_and_its_validation_part(work, tmp_path, monkeypatch):
    shutil.copy(work["dir"] / "lag.yaml", tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)
    r = run(["validate", "--no-plots", "--no-cog-correction"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((tmp_path / "validation.yaml").read_text())
    assert doc["params_file"] == "params.yaml"
    assert doc["data"]["files"] == [str(work["dir"] / "trial.csv")]
    assert doc["data"]["part"] == "validation"
    assert doc["logs"][0]["time_s"][0] == pytest.approx(25.0, abs=0.2)
    assert not (tmp_path / "validation_plots").exists()


def test_another_log_estimates_the_load(work, tmp_path):
    out = tmp_path / "v.yaml"
    r = run(["validate", str(work["dir"] / "lag.yaml"), str(work["dir"] / "trial2.csv"),
             "--no-plots", "--no-cog-correction", "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(out.read_text())
    assert doc["data"]["part"] == "all"
    lg = doc["logs"][0]
    assert lg["load"]["source"] == "estimated on this data"
    assert lg["time_s"][0] == pytest.approx(0.0, abs=0.01) and lg["time_s"][1] > 39.0
    assert doc["nrmse_fit_percent"]["engine_speed"] > 95.0
    assert doc["nrmse_fit_percent"]["wheel_speed"] > 95.0


# --------------------------------------------------------------------------------------
# errors: one message, exit 1, no traceback, no output
# --------------------------------------------------------------------------------------
def _error(args: list[str], tmp_path: Path, *needles: str) -> None:
    out = tmp_path / "never.yaml"
    r = CliRunner().invoke(main, [*args, "--out", str(out), "--plot-dir",
                                  str(tmp_path / "never_plots")])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert r.output.startswith("Error: ") and r.output.count("\n") == 1, r.output
    for n in needles:
        assert n in r.output, r.output
    assert not out.exists() and not (tmp_path / "never_plots").exists()


def test_unknown_schema(work, tmp_path):
    bad = tmp_path / "other.yaml"
    bad.write_text("schema: drvid.validation/1\nmodel: model1\n")
    _error(["validate", str(bad), str(work["dir"] / "trial2.csv")], tmp_path,
           "unknown schema", "drvid.params/1")


def test_other_gear_without_physical_set(work, tmp_path):
    df = pd.read_csv(work["dir"] / "trial2.csv")
    df["gear"] = 3
    log3 = tmp_path / "gear3.csv"
    df.to_csv(log3, index=False)
    _error(["validate", str(work["dir"] / "lag.yaml"), str(log3)], tmp_path,
           "gear 3", "physical")


def test_log_shorter_than_settling_time(work, tmp_path):
    df = pd.read_csv(work["dir"] / "trial2.csv")
    short = tmp_path / "short.csv"
    df[df.time <= 4.5].to_csv(short, index=False)
    _error(["validate", str(work["dir"] / "lag.yaml"), str(short)], tmp_path,
           "shorter than the settling time", "5.00 s")


# --------------------------------------------------------------------------------------
# library pieces
# --------------------------------------------------------------------------------------
def test_residual_tests_on_known_signals():
    rng = np.random.default_rng(3)
    n = 400
    u = np.repeat(rng.normal(size=n // 10), 10)            # a held, smooth input
    white = rng.normal(size=n)
    assert whiteness_test(white, 25).passed
    assert independence_test(white, u, 25).passed
    ar = np.zeros(n)
    for k in range(1, n):
        ar[k] = 0.6 * ar[k - 1] + white[k]
    t = whiteness_test(ar, 25)
    assert not t.passed and t.values[0] == pytest.approx(0.6, abs=0.1)
    leak = white + 0.5 * np.roll(u, 3) / np.std(u)         # e contains u 3 samples late
    x = independence_test(leak, u, 25)
    # prewhitened, the held input's 10-sample blocks show at lags 3..12 after the leak
    assert not x.passed and 3 <= x.lags[np.argmax(x.values)] <= 12
    assert np.all(np.abs(x.values[x.lags < 0]) < 3 * x.bound)
    assert autocorrelation(white, 3)[0] == pytest.approx(1.0)
    assert cross_correlation(u, u, 0)[0] == pytest.approx(1.0)


def test_portmanteau_tests_hold_their_level_on_white_residuals():
    # 400 white residuals against a held input: each test must reject at about its
    # nominal 5 % (binomial 95 % range for 400 draws: 2.9-7.3 %)
    rng = np.random.default_rng(11)
    n = 300
    rej_w = rej_x = 0
    for _ in range(400):
        e = rng.normal(size=n)
        u = np.repeat(rng.normal(size=n // 6), 6) + 0.3 * rng.normal(size=n)
        rej_w += not whiteness_test(e, 20).passed
        rej_x += not independence_test(e, u, 20).passed
    assert 0.025 <= rej_w / 400 <= 0.08
    assert 0.025 <= rej_x / 400 <= 0.08


def test_independence_test_holds_its_level_when_the_residual_variance_follows_the_input():
    # a residual independent of u whose variance is larger where u steps (as a reading's
    # prediction error is where the torque steps between logging instants): the lag-wise
    # normalised statistic rejects at about 5 % (binomial 95 % range 2.9-7.3 %), N sum r^2
    # at 28 % on these draws
    rng = np.random.default_rng(12)
    n = 300
    rej = 0
    for _ in range(400):
        u = np.repeat(rng.normal(size=n // 6), 6)
        step = np.r_[0.0, np.abs(np.diff(u))]
        e = rng.normal(size=n) * (1.0 + 3.0 * step)
        rej += not independence_test(e, u, 20).passed
    assert 0.025 <= rej / 400 <= 0.08


def test_prewhitening_makes_an_autoregressive_input_white():
    rng = np.random.default_rng(5)
    w = rng.normal(size=3000)
    u = np.zeros_like(w)
    for k in range(2, w.size):
        u[k] = 1.2 * u[k - 1] - 0.5 * u[k - 2] + w[k]
    a = prewhiten(u)
    assert abs(autocorrelation(u, 1)[1]) > 0.7
    assert np.max(np.abs(autocorrelation(a, 5)[1:])) < 0.05


def test_residual_tests_use_the_readings_at_the_logging_instants():
    rng = np.random.default_rng(4)
    n = 600
    t = np.sort(rng.uniform(0, 60, n))
    ev = Events(time=np.repeat(t, 3), logged=np.repeat(t, 3), channel=np.tile([0, 1, 2], n),
                value=rng.normal(size=3 * n), u=np.repeat(rng.normal(size=n), 3),
                index=np.repeat(np.arange(n), 3))
    rd = Readings(ev, np.zeros(3 * n), np.ones(3 * n), "one_step_prediction", t0=0.0)
    tests, lags = residual_tests(rd, lags=25)
    assert lags == 25
    used = int(np.sum(t >= 1.0))          # the burn-in leaves out the first second
    assert {x.whiteness.n for x in tests.values()} == {used}
    # a residual that follows the input one reading later fails independence
    ev.value[ev.channel == 1] = np.roll(ev.u[ev.channel == 1], 1) * 2 + rng.normal(size=n)
    tests, _ = residual_tests(rd, lags=25)
    assert tests["transmission_speed"].independence.p_value < 1e-6
    assert tests["engine_speed"].independence.passed


def test_physical_set_rebuilds_lumped_parameters(tmp_path):
    veh = load_vehicle()
    p = tmp_path / "g.yaml"
    p.write_text(yaml.safe_dump({
        "schema": "drvid.params/1", "model": "model1", "effects": [], "gear": 1,
        "ratios": {"i_t": 16.41, "i_f": 3.63},
        "parameters": {"J1": 4.1, "J2": 7260.0, "k": 70000.0, "c": 7300.0, "b1": 0.4,
                       "b2": 200.0},
        "physical": {"J_in": {"value": 3.9}, "J_out": {"value": 46.0},
                     "b_in": {"value": 0.3}, "b_out": {"value": 30.0}},
    }))
    pf = read_params(p)
    vals, ratios = values_for_gear(pf, 5, veh, "x.csv")
    i_t = veh.transmission_ratio(5)
    assert ratios == {"i_t": i_t, "i_f": veh.i_f}
    assert vals["J1"] == pytest.approx(3.9 + 46.0 / i_t**2)
    assert vals["b1"] == pytest.approx(0.3 + 30.0 / i_t**2)
    assert vals["k"] == 70000.0 and vals["J2"] == 7260.0
    same, r1 = values_for_gear(pf, 1, veh, "x.csv")
    assert same["J1"] == 4.1 and r1 == {"i_t": 16.41, "i_f": 3.63}


def test_settling_leaves_out_the_rigid_body_pole():
    veh = load_vehicle()
    m = build_model("model1", gear=1, vehicle=veh)
    vals = m.default_values()
    st = settling("model1", vals, m.ratios, veh)
    assert st.required_s == 5.0                       # shaft mode decays in about 1.3 s
    assert 0.5 < st.slowest_time_constant_s < 3.0
    weak = dict(vals, c=300.0, b2=0.0)                # a barely damped shaft
    assert settling("model1", weak, m.ratios, veh).required_s > 20.0


def test_classify_paths(tmp_path):
    a = tmp_path / "a.yaml"
    a.write_text("schema: drvid.params/1\n")
    b = tmp_path / "b.csv"
    b.write_text("time,x\n0,1\n")
    c = tmp_path / "c.params"
    c.write_text("schema: drvid.params/1\nmodel: model1\n")
    d = tmp_path / "d.log"
    d.write_text("time,engine_speed\n0,1\n")
    assert classify_paths([str(a), str(b), str(c), str(d)]) == ([str(a), str(c)],
                                                                 [str(b), str(d)])
    with pytest.raises(Exception, match="not found"):
        classify_paths([str(tmp_path / "missing.csv")])


def test_the_plot_folder_keeps_only_this_runs_plots(tmp_path):
    from driveline_id.report import write_plots

    folder = tmp_path / "plots"
    folder.mkdir()
    (folder / "model1_trial2_speeds.png").write_bytes(b"old")      # an earlier run's
    (folder / "comparison_transmission_zoom.png").write_bytes(b"old")
    (folder / "notes.png").write_bytes(b"mine")                    # not a validation plot
    (folder / "readme.txt").write_text("mine")
    written = write_plots(folder, {"params_speeds.png": b"new", "params_torsion.png": b"new"})
    assert sorted(p.name for p in folder.iterdir()) == [
        "notes.png", "params_speeds.png", "params_torsion.png", "readme.txt"]
    assert len(written) == 2


def test_kalman_reading_update_equals_the_joseph_form():
    """Readings in one grid step update state and covariance as the Joseph form
    (I - K H) P (I - K H)^T + r K K^T does, each predicted from the previous one's
    update; a masked slot changes nothing."""
    from driveline_id.innovations import kalman_step

    m = build_model("model1", gear=1, vehicle=load_vehicle())
    p = m.parameter_vector({**m.default_values(), "l": 300.0})
    step = kalman_step(m, 0.02, 2, 3, p)
    n = m.n_states
    rng = np.random.default_rng(3)
    Ax = rng.normal(size=(n, n))
    P = Ax @ Ax.T + np.eye(n)
    x = rng.normal(size=n)
    rows = rng.normal(size=(n, 3))
    offsets = rng.normal(size=3)
    y = rng.normal(size=3)
    C = np.zeros((3, 3))
    C[[0, 1, 2], [0, 1, 2]] = 1.0
    lq = np.log([1e-3, 1e-3, 0.5, 0.2, 0.1])
    mask = np.array([1.0, 0.0, 1.0])
    _, _, pred, S = step(x, P, 0.0, 0.0, y, np.zeros(3), C, rows, offsets, np.zeros(3), mask,
                         lq, p)
    pred, S = np.asarray(pred).ravel(), np.asarray(S).ravel()
    r = np.exp(lq[2:])
    for k in range(3):
        H = rows[:, k]
        assert pred[k] == pytest.approx(H @ x + offsets[k], rel=1e-12, abs=1e-12)
        assert S[k] == pytest.approx(H @ P @ H + r[k], rel=1e-12)
        K = mask[k] * P @ H / S[k]
        x = x + K * (y[k] - pred[k])
        IKH = np.eye(n) - np.outer(K, H)
        P = IKH @ P @ IKH.T + r[k] * np.outer(K, K)


def test_chi_square_and_t_tails_are_scipy_stats_own():
    """The residual tests' chi-square tail and the diagnosis's t-test p-value, computed
    without importing scipy.stats, equal scipy.stats' values exactly."""
    from scipy import stats

    from driveline_id.diagnose.statistics import gain_t_test
    from driveline_id.resid import _chi2_sf

    rng = np.random.default_rng(11)
    for dof in (1, 2, 7, 25, 41, 101):
        for q in (0.0, *rng.uniform(0.0, 3.0 * dof, 20)):
            assert _chi2_sf(q, dof) == float(stats.chi2.sf(q, dof)), (q, dof)
    for n in (12, 30, 58):
        w = rng.normal(0.3, 1.0, n)
        t, p = gain_t_test(w)
        assert p == float(stats.t.sf(t, n - 1)) and 0.0 < p < 1.0
