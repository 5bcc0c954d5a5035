"""The missing-effect workflow (`drvid diagnose`).

The fast part checks the pieces (warm starts, the test, the locating) and runs
the workflow on short logs with few candidates; the slow part hides one effect
(or two) in 60 s synthetic logs, starts from Model 1 with every candidate of
the model library, and checks that the workflow names it, that the validation
gap shrinks and that the effect's parameter is recovered, and that a log with
nothing missing gives no finding.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from scipy.signal import lfilter

from cli.main import main
from driveline_id import diagnose as dg
from driveline_id.models import EFFECTS, build_model
from driveline_id.pipeline import Evaluation, Settings, dataset, prepare_logs
from driveline_id.vehicle import load_vehicle


def _parts(path):
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model="model1"), veh)
    return [dataset(x.estimation) for x in lg], [dataset(x.validation) for x in lg], veh


def _run(path, **opts):
    est, val, veh = _parts(path)
    return dg.diagnose(est, val, "model1", veh, options=dg.DiagnoseOptions(**opts))


# --------------------------------------------------------------------------------------
# pieces
# --------------------------------------------------------------------------------------
def test_extended_names_follow_design_vocabulary():
    assert dg.extended_name("model1", "clutch_flexibility") == "model2"
    assert dg.extended_name("model1", "clutch_nonlinearity") == "model3"
    assert dg.extended_name("model2", "clutch_nonlinearity") == "model3"
    assert dg.extended_name("model3", "clutch_flexibility") is None
    assert dg.extended_name("model1+transmission_sensor_lag", "transmission_sensor_lag") is None
    assert dg.extended_name("model1+drive_shaft_backlash", "transmission_sensor_lag") == \
        "model1+transmission_sensor_lag+drive_shaft_backlash"


def test_delta_bic_prices_each_added_parameter():
    n = 400.0
    assert dg.delta_bic(100.0, 100.0, 1, n) == pytest.approx(np.log(n))
    assert dg.delta_bic(100.0, 50.0, 2, n) == pytest.approx(n * np.log(0.5) + 2 * np.log(n))
    # a reduction the extra parameter pays for, and one it does not
    assert dg.delta_bic(100.0, 97.0, 1, n) < 0 < dg.delta_bic(100.0, 99.0, 1, n)


def test_warm_start_splits_model1_at_the_clutch():
    veh = load_vehicle()
    m1 = build_model("model1", gear=5, vehicle=veh)
    m2 = build_model("model2", gear=5, vehicle=veh)
    v = {"J1": 4.8, "J2": 7100.0, "k": 65000.0, "c": 7000.0, "b1": 0.6, "b2": 210.0}
    init = dg.warm_start(m1, v, m2, veh)
    it = m2.i_t
    jm = veh.physical["J_m"]
    assert init["J1"] == pytest.approx(jm)
    assert init["J2"] == pytest.approx((4.8 - jm) * it**2)
    assert init["J3"] == 7100.0 and init["k_d"] == 65000.0 and init["c_d"] == 7000.0
    assert init["b2"] == pytest.approx(0.6 * it**2) and init["b3"] == 210.0
    assert "k" not in init and "b1" not in init


def test_warm_start_propeller_keeps_the_series_stiffness():
    """(3.4): the drive shaft starts where it and the propeller shaft in series act
    as the current drive shaft."""
    veh = load_vehicle()
    m1 = build_model("model1", gear=1, vehicle=veh)
    mp = build_model("model1+propeller_shaft_flexibility", gear=1, vehicle=veh)
    v = {"J1": 4.1, "J2": 7260.0, "k": 70000.0, "c": 7300.0, "b1": 0.43, "b2": 200.0}
    init = dg.warm_start(m1, v, mp, veh)
    kp = mp.default_values()["k_p"] * mp.i_f**2
    series = kp * init["k"] / (kp + init["k"])
    assert series == pytest.approx(70000.0, rel=1e-9)


def test_warm_states_carry_the_torque_through_new_shafts():
    veh = load_vehicle()
    m1 = build_model("model1", gear=1, vehicle=veh)
    mb = build_model("model1+drive_shaft_backlash", gear=1, vehicle=veh)
    v = m1.default_values()
    X = np.column_stack([np.full(5, 0.01), np.full(5, 120.0), np.full(5, 2.0)])
    Xb = dg.warm_states(m1, v, X, np.zeros((5, 3)), np.zeros(5), 0.01, mb, {"alpha_b": 0.02})
    assert Xb[:, 0] == pytest.approx(0.03)         # torsion widened by the half width
    assert Xb[:, 1:] == pytest.approx(X[:, 1:])


def test_gain_t_test_holds_its_level_and_finds_a_gain():
    """Window sums of a null gain (mean zero) reject at about the level; a consistent
    gain is found; too few windows cannot be tested."""
    rng = np.random.default_rng(8)
    p = np.array([dg.gain_t_test(rng.normal(0.0, 3.0, 30))[1] for _ in range(2000)])
    assert 0.007 <= np.mean(p < 0.01) <= 0.014
    assert 0.04 <= np.mean(p < 0.05) <= 0.06
    t, pv = dg.gain_t_test(rng.normal(1.0, 3.0, 30) + 2.0)
    assert t > 4 and pv < 1e-4
    assert np.isnan(dg.gain_t_test(np.ones(3))[1])
    # a candidate identical to the current model gains nothing: p = 1
    assert dg.gain_t_test(np.zeros(20)) == (0.0, 1.0)


def _fake_eval(t, y, y_hat, u=None):
    n = len(t)
    st = np.column_stack([np.full(n, 0.01), y_hat[:, 0], y_hat[:, 2]])
    return Evaluation(t, y, y_hat, st, ["drive_shaft_torsion", "theta_m_dot", "theta_w_dot"],
                      np.full(n, 300.0) if u is None else u, 0.0, st[0], 500.0, 16.41, 3.63)


def test_locate_reads_a_sensor_lag_and_flags_its_windows():
    rng = np.random.default_rng(5)
    dt = 0.01
    t = np.arange(0, 30, dt)
    wt = 7.0 + 0.8 * np.sin(2 * np.pi * 0.4 * t) + 0.3 * np.sin(2 * np.pi * 1.1 * t)
    y_hat = np.column_stack([16.41 * wt, wt, wt / 3.63])
    a = np.exp(-dt / 0.1)
    lagged = lfilter([1 - a], [1, -a], wt - wt[0]) + wt[0]
    y = y_hat.copy()
    y[:, 1] = lagged + rng.normal(0, 0.002, len(t))
    y[:, 0] += rng.normal(0, 0.01, len(t))
    y[:, 2] += rng.normal(0, 0.001, len(t))
    burst = (t > 20) & (t < 22)
    y[burst, 0] += 0.5 * np.sin(2 * np.pi * 3 * t[burst])
    veh = load_vehicle()
    m = build_model("model1", gear=1, vehicle=veh)
    loc = dg.locate(_fake_eval(t, y, y_hat), m, m.default_values(), veh, name="fake")
    pl = loc.conditions["phase_lag"]
    assert pl["lag_s"] == pytest.approx(0.1, rel=0.1)
    assert pl["correlation"] > 0.85
    assert loc.channels["engine_speed"].flagged_windows == [[20.0, 22.0]]
    assert loc.main_channel() == "transmission_speed"


def test_locate_relates_a_wheel_residual_to_speed_squared():
    dt = 0.01
    t = np.arange(0, 30, dt)
    w = 40.0 + 4.0 * np.sin(2 * np.pi * t / 15.0)
    y_hat = np.column_stack([3.63 * w, w, w])
    y = y_hat.copy()
    q = w**2
    X = np.column_stack([np.ones_like(w), w])
    y[:, 2] += 1e-3 * (q - X @ np.linalg.lstsq(X, q, rcond=None)[0])
    veh = load_vehicle()
    m = build_model("model1", gear=14, vehicle=veh)
    loc = dg.locate(_fake_eval(t, y, y_hat), m, m.default_values(), veh)
    assert loc.conditions["high_speed"]["correlation"] > 0.99


# --------------------------------------------------------------------------------------
# the workflow on short logs, few candidates
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_lag(simulated_log):
    return simulated_log("short_lag", model="model1+transmission_sensor_lag", gear=1,
                         duration=30.0, seed=31, values={"alpha": 0.11})


def _fold_parts(log) -> tuple:
    """(vehicle, estimation parts, validation parts) of a simulated log, prepared for
    Model 1."""
    path, _ = log
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model="model1"), veh)[0]
    return veh, [dataset(lg.estimation)], [dataset(lg.validation)]


def test_workflow_names_a_sensor_lag_on_a_short_log(short_lag):
    path, _ = short_lag
    d = _run(path, candidates=("transmission_sensor_lag", "quadratic_air_drag"), max_steps=2)
    assert [f.effect for f in d.findings] == ["transmission_sensor_lag"]
    f = d.findings[0]
    assert f.evidence["channel"] == "transmission_speed"
    # the sensors' cogs are free in every model and take up part of the delay: the lag
    # adds what a cog delay cannot explain
    assert f.reduction_percent > 10
    assert f.candidate.channel_reduction_percent["transmission_speed"] > 25
    # 15 s of estimation data with the cogs free: alpha within its error bars
    a = f.parameters["alpha"]
    assert abs(a["value"] - 0.11) < 3 * a["std"] and a["value"] == pytest.approx(0.11, rel=0.25)
    doc = dg.diagnosis_document(d)
    assert doc["schema"] == "drvid.diagnosis/1"
    assert doc["final_model"] == "model1+transmission_sensor_lag"
    e = doc["findings"][0]
    for key in ("effect", "alternatives", "evidence", "test", "gap_before", "gap_after",
                "reduction_percent", "parameters"):
        assert key in e
    assert set(e["test"]) >= {"name", "statistic", "p_value", "delta_bic"}
    assert e["test"]["delta_bic"] < 0                  # the information criterion agrees
    assert set(e["evidence"]) >= {"channel", "windows_s", "condition"}
    assert [r["effect"] for r in doc["rejected"]] == ["quadratic_air_drag"]
    yaml.safe_dump(doc)                               # plain types only
    text = dg.account(d)
    assert "transmission_sensor_lag explains it" in text and "what is left" in text


def test_a_spent_time_budget_leaves_candidates_untested_and_says_so(short_lag):
    path, _ = short_lag
    d = _run(path, candidates=("transmission_sensor_lag", "quadratic_air_drag"),
             time_budget_s=1e-9)
    assert d.findings == [] and d.untested == ["quadratic_air_drag", "transmission_sensor_lag"]
    assert all(c.stage is None and "time budget" in c.reason for c in d.rejected)
    doc = dg.diagnosis_document(d)
    assert doc["complete"] is False
    assert "incomplete: quadratic_air_drag, transmission_sensor_lag not tested" in dg.account(d)
    # with time to spare the same search is complete
    d = _run(path, candidates=("quadratic_air_drag",), time_budget_s=600.0)
    assert d.untested == [] and dg.diagnosis_document(d)["complete"] is True


def test_ctrl_c_stops_a_diagnosis_with_130_and_writes_nothing(tmp_path, short_lag):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) while candidates
    are refitted in worker processes: "Interrupted.", exit code 130, no output file."""
    import signal
    import subprocess
    import sys
    import time

    path, _ = short_lag
    cmd = [sys.executable, "-c", "from cli.main import main; main()", "diagnose",
           "--model", "model1", path]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True,
                         env={**os.environ, "PYTHONPATH": root},
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = []
    for line in p.stdout:
        seen.append(line)
        if line.startswith("step 1:"):
            time.sleep(1.0)                 # the workers are inside IPOPT by now
            os.killpg(p.pid, signal.SIGINT)
            break
    t0 = time.perf_counter()
    rest, _ = p.communicate(timeout=60)
    assert p.returncode == 130, "".join(seen) + rest
    assert "Interrupted." in rest and "Traceback" not in rest
    assert time.perf_counter() - t0 < 30            # not after the 60 s candidate limit
    assert os.listdir(tmp_path) == []


def test_cli_help_has_examples():
    r = CliRunner().invoke(main, ["diagnose", "--help"])
    assert r.exit_code == 0
    assert "drvid diagnose --model model1" in r.output


def test_cli_usage_errors(tmp_path, short_lag, monkeypatch):
    path, _ = short_lag
    r = CliRunner().invoke(main, ["diagnose", "--model", "model1", path, "--effects", "gravity"])
    assert r.exit_code == 2 and "unknown effect 'gravity'" in r.output
    r = CliRunner().invoke(main, ["diagnose", "--model", "model1"])
    assert r.exit_code == 2
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["diagnose"])
    assert r.exit_code == 1 and "params.yaml not found" in r.output
    assert "Traceback" not in r.output


def test_cli_from_params_file_writes_all_outputs(tmp_path, short_lag, monkeypatch):
    """`drvid fit` then `drvid diagnose` with the defaults: params.yaml and the log and
    split recorded in it."""
    path, _ = short_lag
    runner = CliRunner()
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(main, ["fit", path, "--model", "model1", "--quiet"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(main, ["diagnose", "--effects", "transmission_sensor_lag",
                             "--max-steps", "1"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(open("diagnosis.yaml"))
    assert doc["schema"] == "drvid.diagnosis/1" and doc["start_model"] == "model1"
    assert doc["findings"][0]["effect"] == "transmission_sensor_lag"
    pdoc = yaml.safe_load(open("diagnosis_params.yaml"))
    # the final params file is the model as fitted: with the sensors' reading model
    assert pdoc["effects"] == ["transmission_sensor_lag", "cog_wheel_averaging"]
    assert "alpha" in pdoc["parameters"] and "cogs_wheel" in pdoc["parameters"]
    assert doc["final_model"] == "model1+transmission_sensor_lag"
    assert os.path.exists("diagnosis_report/index.html")
    assert os.path.exists("diagnosis_report/gap.png")
    # the page is self-contained: every plot embedded, none linked
    page = open("diagnosis_report/index.html").read()
    assert page.count("src='data:image/png;base64,") == 1 + len(doc["findings"])
    assert "src='gap.png'" not in page and "src=\"gap.png\"" not in page
    assert "explains it" in r.output and "gap" in r.output


# --------------------------------------------------------------------------------------
# hidden effects, every candidate (slow)
# --------------------------------------------------------------------------------------
def _effects(d):
    return [f.effect for f in d.findings]


@pytest.mark.slow
def test_clean_model1_log_gives_no_finding(simulated_log):
    path, _ = simulated_log("clean", model="model1", gear=1, seed=22)
    d = _run(path)
    assert d.findings == [], dg.account(d)
    assert "no significant missing effect was found" in dg.account(d)
    # the sensors' timing is estimated before the search, so cog_wheel_averaging is not
    # among the candidates; a truck driving forwards does not test coulomb_friction
    assert {c.effect for c in d.rejected} == set(EFFECTS) - {"cog_wheel_averaging",
                                                             "coulomb_friction"}
    assert set(d.sensors) == {"engine_speed", "transmission_speed", "wheel_speed"}


@pytest.mark.slow
def test_hidden_sensor_lag_is_named_and_alpha_recovered(simulated_log):
    path, _ = simulated_log("lag", model="model1+transmission_sensor_lag", gear=1,
                            seed=21, values={"alpha": 0.085})
    # the look-alikes of a lag: a softer shaft or clutch shifts the phase too (all six
    # candidates: the clean-log test and benchmarks/bench_diagnose.py)
    d = _run(path, max_steps=1, candidates=("transmission_sensor_lag", "clutch_flexibility",
                                            "drive_shaft_backlash"))
    assert _effects(d) == ["transmission_sensor_lag"], dg.account(d)
    f = d.findings[0]
    # the sensors' cogs are free in every model and take up part of the delay (measured:
    # 11 % of the gap, 22 % of the transmission channel's part)
    assert f.reduction_percent > 10
    assert f.candidate.channel_reduction_percent["transmission_speed"] > 15
    a = f.parameters["alpha"]
    assert abs(a["value"] - 0.085) < 3 * a["std"] and a["value"] == pytest.approx(0.085, rel=0.25)
    assert f.evidence["channel"] == "transmission_speed"
    # significant well below the decision level (measured p = 0.002)
    assert f.candidate.p_value < dg.DiagnoseOptions().alpha_level / 2


@pytest.mark.slow
def test_hidden_backlash_is_named_and_width_recovered(simulated_log):
    path, _ = simulated_log("bl", model="model1+drive_shaft_backlash", gear=1,
                            seed=23, values={"alpha_b": 0.025})
    d = _run(path, max_steps=1, candidates=("drive_shaft_backlash", "clutch_nonlinearity",
                                            "transmission_sensor_lag"))
    assert _effects(d) == ["drive_shaft_backlash"], dg.account(d)
    f = d.findings[0]
    assert f.reduction_percent > 50
    assert f.parameters["alpha_b"]["value"] == pytest.approx(0.025, rel=0.15)
    assert "drive-shaft torque near zero" in f.evidence["condition"]


@pytest.mark.slow
def test_hidden_nonlinear_clutch_is_named(simulated_log):
    """Model 3 truth in gear 12 (the soft clutch stage's mode lies inside the 6 Hz
    band there), engine friction small enough that a released pedal leaves the
    clutch in its soft stage. The linear clutch explains a similar share, so it
    may be reported as the alternative."""
    path, _ = simulated_log("clutch", model="model3", gear=12, seed=24,
                            friction=(20.0, 0.1))
    d = _run(path, max_steps=1, candidates=("clutch_nonlinearity", "clutch_flexibility",
                                            "drive_shaft_backlash", "transmission_sensor_lag"))
    assert len(d.findings) == 1, dg.account(d)
    f = d.findings[0]
    named = {f.effect, *f.alternatives}
    assert "clutch_nonlinearity" in named and named <= {"clutch_nonlinearity",
                                                         "clutch_flexibility"}
    assert f.reduction_percent > 15
    assert f.evidence["channel"] == "engine_speed"


@pytest.mark.slow
def test_quadratic_air_drag_on_a_60_s_highway_log_is_found_or_explained(simulated_log):
    """Top gear, 60 s between about 65 and 100 km/h (34-54 rad/s): the drag is named, or
    the account says why it cannot be, with the numbers (its fitted c_w and how far a
    quadratic drag departs from a linear drag and a constant load over each part's speed
    range); no other effect is named instead. The default b2 of the thesis gear-1 set
    (203 Nm s/rad) would not let the engine hold highway speed in gear 14, so b2 is a
    highway value."""
    path, truth = simulated_log("drag", model="model1+quadratic_air_drag", gear=14,
                                seed=48, duration=60.0, initial_wheel_speed=44.0,
                                speed_band=(0.78, 1.22), step_interval=(12.0, 20.0),
                                min_step=1500.0,
                                values={"b2": 65.0})
    # (a backlash refit in gear 14 wanders to its time limit: the drag and the lag, which
    # also shifts the high-speed residual, are the candidates that matter here)
    d = _run(path, max_steps=1, candidates=("quadratic_air_drag", "transmission_sensor_lag"))
    text = dg.account(d)
    assert set(_effects(d)) <= {"quadratic_air_drag"}, text
    if not d.findings:
        assert "c_w = " in text and "departs from a linear drag and a constant load" in text
        assert "wheel speeds 3" in text or "wheel speeds 4" in text


@pytest.mark.slow
def test_hidden_propeller_shaft_is_never_another_effect(simulated_log):
    """At plausible sizes the propeller shaft hides in the drive shaft's k, c (3.4)-(3.5):
    no finding, or the propeller shaft itself, never another effect."""
    path, _ = simulated_log("prop", model="model1+propeller_shaft_flexibility",
                            gear=1, seed=26, values={"k_p": 30000.0})
    d = _run(path, max_steps=1, candidates=("propeller_shaft_flexibility", "clutch_flexibility",
                                            "drive_shaft_backlash", "transmission_sensor_lag"))
    assert set(_effects(d)) <= {"propeller_shaft_flexibility"}, dg.account(d)
    if not d.findings:
        prop = [c for c in d.rejected if c.effect == "propeller_shaft_flexibility"]
        assert prop and "(3.4)-(3.5)" in prop[0].reason


@pytest.mark.slow
@pytest.mark.extended
def test_two_hidden_effects_are_found_in_two_steps(simulated_log):
    """A sensor lag and a backlash in one log: both named, one per step, the gap
    shrinking each time, their sizes recovered. (It failed while the lag's refit from
    the backlash model cycled at its cost floor until its iteration limit; a refit now
    ends at its best iterate there.)"""
    path, _ = simulated_log("two",
                            model="model1+transmission_sensor_lag+drive_shaft_backlash", gear=1,
                            seed=27, values={"alpha": 0.11, "alpha_b": 0.035})
    d = _run(path, max_steps=3, candidates=("transmission_sensor_lag", "drive_shaft_backlash",
                                            "clutch_flexibility", "quadratic_air_drag"))
    assert sorted(_effects(d)) == ["drive_shaft_backlash", "transmission_sensor_lag"], \
        dg.account(d)
    assert d.final_model == "model1+transmission_sensor_lag+drive_shaft_backlash"
    gaps = [s.stage.gap for s in d.steps]
    assert gaps[0] > gaps[1] > gaps[2]
    assert d.final.gap < 0.2 * d.start.gap
    by = {f.effect: f for f in d.findings}
    a = by["transmission_sensor_lag"].parameters["alpha"]
    assert abs(a["value"] - 0.11) < 3 * a["std"] and a["value"] == pytest.approx(0.11, rel=0.25)
    assert by["drive_shaft_backlash"].parameters["alpha_b"]["value"] == \
        pytest.approx(0.035, rel=0.15)


def test_a_validation_whose_single_shooting_diverges_is_a_solver_error(short_lag):
    """The single-shooting fallback from a state whose simulation is not finite fails
    as a SolverError (the candidate is rejected with the reason), not as scipy's
    ValueError, which stopped a whole diagnosis (a backlash log in gear 1, step 2)."""
    from driveline_id.diagnose.stages import simulate_single_shooting
    from driveline_id.errors import SolverError

    path, _ = short_lag
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model="model1"), veh)[0]
    val = dataset(lg.validation)
    m = build_model("model1", gear=val.gear, vehicle=veh)
    values = m.default_values()
    with pytest.raises(SolverError, match="diverged from its starting state"):
        simulate_single_shooting(m, values, val, np.full(m.n_states, np.nan))


def test_a_start_fit_that_wanders_is_retried_with_j1_held():
    """In the top gears J1 i^2 is a percent of J2: a start model that does not converge
    with J1 free is fitted with J1 held at its start value, and the account says so."""
    from driveline_id.diagnose.options import DiagnoseOptions
    from driveline_id.diagnose.search import _flat_parameter_held_if_needed
    from driveline_id.errors import SolverError

    veh = load_vehicle()
    m14 = build_model("model1", gear=14, vehicle=veh)
    calls = []

    def run(fix):
        calls.append(dict(fix))
        if "J1" not in fix:
            raise SolverError("estimation failed: IPOPT status Maximum_Iterations_Exceeded")
        return "fitted"

    out, held = _flat_parameter_held_if_needed(run, m14, {"cogs_wheel": 100.0}, {},
                                               DiagnoseOptions())
    assert out == "fitted" and calls[-1] == {"cogs_wheel": 100.0,
                                             "J1": m14.default_values()["J1"]}
    share = m14.default_values()["J1"] * 3.63 ** 2 / m14.default_values()["J2"]
    assert f"{100 * share:.2g} %" in held["J1"]["reason"]
    assert "Maximum_Iterations_Exceeded" in held["J1"]["cause"]
    # a fit that converges is left alone; a clutch model, whose J1 is the engine alone,
    # and a fit stopped by the time limit are not retried
    assert _flat_parameter_held_if_needed(lambda fx: 1, m14, {}, {}, DiagnoseOptions()) \
        == (1, {})
    m2 = build_model("model2", gear=14, vehicle=veh)
    with pytest.raises(SolverError):
        _flat_parameter_held_if_needed(run, m2, {}, {}, DiagnoseOptions())

    def late(fix):
        raise SolverError("estimation stopped: time limit of 120 s reached (...)")
    with pytest.raises(SolverError):
        _flat_parameter_held_if_needed(late, m14, {}, {}, DiagnoseOptions())


def test_data_settings_come_from_the_params_file_unless_given(tmp_path):
    from driveline_id.diagnose.setup import data_settings, logs_of
    from driveline_id.errors import InputError
    from driveline_id.params import params_from_document

    doc = yaml.safe_load(open(os.path.join(os.path.dirname(__file__), "..", "data",
                                           "trial1.truth.yaml")))
    doc["data"] = {"files": ["trial1.csv"], "split": 1.0, "split_time": None,
                   "resample_hz": 200.0, "filter_hz": 4.0, "cog_correction": False,
                   "j1939": True}
    pf = params_from_document(doc, str(tmp_path / "p.yaml"))
    s, veh = data_settings(pf.model_name, pf)
    # a fit on all of a log leaves no validation part: the default split instead
    assert (s.split, s.rate_hz, s.filter_hz, s.cog_correction, s.j1939) == \
        (0.5, 200.0, 4.0, False, True)
    assert s.gear == 1 and veh.is_truck
    s, _ = data_settings(pf.model_name, pf, split=0.7, rate_hz=100.0, filter_hz=0.0,
                         cog_correction=True)
    assert (s.split, s.rate_hz, s.filter_hz, s.cog_correction) == (0.7, 100.0, None, True)
    s, veh = data_settings("model1", None, vehicle="bench_two_mass")
    assert not veh.is_truck and s.rate_hz is None and s.auto_filter     # from the data
    (tmp_path / "trial1.csv").write_text("time\n")      # found beside the params file
    assert logs_of(pf, []) == [str(tmp_path / "trial1.csv")]
    assert logs_of(pf, ["x.csv"]) == ["x.csv"]
    with pytest.raises(InputError, match="names no logs"):
        logs_of(params_from_document({**doc, "data": {}}, "q.yaml"), [])
    with pytest.raises(InputError, match="stretches of a whole drive"):
        logs_of(params_from_document({**doc, "data": {**doc["data"], "segments": [[1, 20]]}},
                                     "q.yaml"), [])


def test_a_candidates_refits_share_a_counted_iteration_limit_fold_by_fold():
    """The limit counts IPOPT iterations (the same on any machine); each fold gets an
    equal share, so a first fold that runs to its share leaves the second its part, and
    one that converges early passes nothing on: a fold takes the same iterations whether
    the folds run one after the other or at once in the workers."""
    from driveline_id.diagnose.stages import RefitLimit

    lim = RefitLimit(iterations=600)
    lim.begin_fold(2)
    lim.used = 299
    assert not lim.spent()
    lim.used = 300
    assert lim.spent() and "fold's share" in lim.reason()
    lim.begin_fold(2)
    assert not lim.spent()
    lim.used = 600
    assert lim.spent() and lim.reason() == "iteration limit of 600 reached"
    early = RefitLimit(iterations=600)
    early.begin_fold(2)
    early.used = 40
    early.begin_fold(2)
    early.used = 339
    assert not early.spent()
    early.used = 340
    assert early.spent() and "fold's share" in early.reason()
    # no iteration limit: only a deadline, if one is set
    assert not RefitLimit().spent()
    assert RefitLimit(deadline=0.0, seconds=120.0).spent()
    assert RefitLimit(deadline=0.0, seconds=120.0).reason() == "time limit of 120 s reached"


def test_curvature_settings_that_the_estimator_applies_alike_are_tried_once():
    from driveline_id.diagnose.stages import distinct_curvatures
    from driveline_id.vehicle import load_vehicle

    veh = load_vehicle()
    linear = build_model("model1+transmission_sensor_lag", gear=5, vehicle=veh)
    nonlinear = build_model("model1+drive_shaft_backlash", gear=5, vehicle=veh)
    assert linear.is_linear and not nonlinear.is_linear
    assert distinct_curvatures((False, None), linear) == [False]
    assert distinct_curvatures((False, None), nonlinear) == [False, True]
    assert distinct_curvatures((None, False), nonlinear) == [True, False]


def test_a_start_fit_tries_its_effects_curvature_settings_in_turn_each_with_a_time_limit(
        monkeypatch):
    """Model 3 (the clutch) Gauss-Newton first, the backlash the exact curvature first, a
    linear model once; a setting that fails hands over to the next, each with the
    candidates' time limit, and the exact curvature also where it cycles if Gauss-Newton
    follows."""
    import driveline_id.diagnose.stages as st
    from driveline_id.errors import SolverError
    from driveline_id.vehicle import load_vehicle

    veh = load_vehicle()
    opts = dg.DiagnoseOptions(candidate_time_s=90.0)
    assert st.start_curvatures(build_model("model1+cog_wheel_averaging", gear=5,
                                           vehicle=veh), opts) == [False]
    assert st.start_curvatures(build_model("model3+transmission_sensor_lag", gear=12,
                                           vehicle=veh), opts) == [False, True]
    assert st.start_curvatures(build_model("model1+drive_shaft_backlash", gear=5,
                                           vehicle=veh), opts) == [True, False]
    calls, failing = [], {False}

    def fake_fit(name, est, vehicle, init, o, ratios, fix, max_iter=None, limit=None,
                 state_curvature=None, cog_passes=None, stop_cycling=False):
        calls.append((state_curvature, limit.seconds, limit.deadline is not None,
                      stop_cycling))
        if state_curvature in failing:
            raise SolverError("Maximum_Iterations_Exceeded")
        return "fitted"

    monkeypatch.setattr(st, "fit_model", fake_fit)

    class Part:
        gear = 12

    assert st.fit_start_model("model3", [Part()], veh, options=opts) == "fitted"
    # Gauss-Newton runs to its own end, and so does the last setting
    assert calls == [(False, 90.0, True, False), (True, 90.0, True, False)]
    calls.clear()
    # the exact curvature gives up where it cycles when Gauss-Newton follows
    failing.add(True)
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        st.fit_start_model("model1+drive_shaft_backlash", [Part()], veh, options=opts)
    assert calls == [(True, 90.0, True, True), (False, 90.0, True, False)]
    calls.clear()
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        st.fit_start_model("model1", [Part()], veh, options=opts)
    assert calls == [(False, 90.0, True, False)]


def test_only_a_refit_that_another_curvature_setting_follows_gives_up_as_cycling(
        monkeypatch):
    """The backlash's exact-curvature refit, which Gauss-Newton follows, may stop where
    its iterates cycle; the last setting, and a linear model's only one, run to their
    own end."""
    from types import SimpleNamespace

    import driveline_id.diagnose.search as search
    from driveline_id.diagnose.stages import RefitLimit
    from driveline_id.errors import SolverError

    veh = load_vehicle()
    calls = []

    resumed = []

    def fake_fit(name, est, vehicle, init, o, ratios, fix, initial_states=None,
                 max_iter=None, limit=None, state_curvature=None, cog_passes=None,
                 settle_on_best=False, stop_cycling=False, resume=None):
        if resume is not None:
            resumed.append((state_curvature, stop_cycling))
            return resume
        calls.append((state_curvature, stop_cycling))
        if state_curvature:
            raise SolverError("estimation failed: IPOPT status Stopped_Cycling")
        return SimpleNamespace(cost=1.0, values=[{"alpha_b": 0.01}])

    monkeypatch.setattr(search, "fit_model", fake_fit)
    fold = SimpleNamespace(fit=SimpleNamespace(datasets=["part"]), fitted=["part"])
    opts = dg.DiagnoseOptions(warm_states=False)
    for effect, model, expected in (
            ("drive_shaft_backlash", "model1+drive_shaft_backlash",
             [(True, True), (False, False)] * 2),      # two starts of the width
            ("transmission_sensor_lag", "model1+transmission_sensor_lag", [(False, False)])):
        calls.clear()
        resumed.clear()
        errors: list[str] = []
        best = search._refit_fold(model, effect, fold, veh, opts, {}, {},
                                  build_model(model, gear=5, vehicle=veh), None,
                                  RefitLimit(), errors)
        assert best is not None and calls == expected
        assert all("Stopped_Cycling" in e for e in errors)
        # the best of several starts goes on with its sensor timing, as it was fitted
        assert resumed == ([(False, False)] if len(expected) > 2 else [])


def test_a_fit_given_up_as_cycling_goes_to_the_next_setting_without_a_staged_start(
        monkeypatch):
    """A cycle is what the next curvature setting cures: no staged start after it (the
    drive-shaft damping held, then freed), which follows any other failure."""
    from types import SimpleNamespace

    import driveline_id.diagnose.stages as st
    from driveline_id.errors import CyclingError, SolverError

    veh = load_vehicle()
    fixes, diverging = [], []

    def failing(error):
        def fake_fit(name, datasets, vehicle=None, options=None, ratios=None):
            fixes.append(sorted(options.fix))
            diverging.append(options.stop_diverging)
            if len(fixes) == 1:
                raise error("estimation failed")
            return SimpleNamespace(values=[{"c_d": 1000.0, "l": 5.0}], states=["x"])
        return fake_fit

    part = SimpleNamespace(gear=12)
    monkeypatch.setattr(st, "fit", failing(CyclingError))
    with pytest.raises(CyclingError):
        st.fit_model("model3", [part], veh, stop_cycling=True)
    assert fixes == [[]]
    fixes.clear()
    monkeypatch.setattr(st, "fit", failing(SolverError))
    st.fit_model("model3", [part], veh, stop_cycling=True)
    assert fixes == [[], ["c_d"], []]
    # every search fit gives up where it diverges: a remedy follows its failure
    assert diverging == [True] * 4


def test_a_validation_simulation_gives_up_where_it_cycles(short_lag, monkeypatch):
    """Single shooting follows a validation simulation that fails, so it is a fit that
    another setting follows: it stops where it cycles."""
    import driveline_id.diagnose.stages as st

    path, _ = short_lag
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model="model1"), veh)[0]
    val = dataset(lg.validation)
    seen = []
    real = st.fit

    def spy(name, datasets, vehicle=None, options=None, ratios=None):
        seen.append(options.stop_cycling)
        return real(name, datasets, vehicle=vehicle, options=options, ratios=ratios)

    monkeypatch.setattr(st, "fit", spy)
    m = build_model("model1", gear=val.gear, vehicle=veh)
    ev = st.simulate_validation("model1", m.default_values(), val, veh)
    assert seen == [True] and np.isfinite(ev.cost)


def test_candidate_workers_evaluate_their_intervals_in_one_thread():
    """Two workers already fill two cores: threads inside them would only contend."""
    from driveline_id.diagnose.search import _process_pool
    from driveline_id.estimate import interval_threads, set_interval_threads, worker_threads

    before = interval_threads()
    set_interval_threads(5)                  # what the workers must not inherit
    try:
        with _process_pool(2) as pool:
            assert pool.submit(interval_threads).result(timeout=60) == worker_threads(2)
    finally:
        set_interval_threads(before)


def test_the_start_models_folds_fitted_at_once_in_the_workers_are_the_serial_ones(short_lag):
    """Each fold is fitted alone: in two worker processes at once they are the same
    fits and validations, bit for bit, as one after the other here."""
    from driveline_id.diagnose.search import _process_pool
    from driveline_id.diagnose.stages import fit_stage

    veh, est, val = _fold_parts(short_lag)
    opts = dg.DiagnoseOptions(sensors="config")
    serial = fit_stage("model1", est, val, veh, options=opts)
    with _process_pool(2) as pool:
        parallel = fit_stage("model1", est, val, veh, options=opts, pool=pool)
    assert [f.name for f in parallel.folds] == [f.name for f in serial.folds]
    assert len(serial.folds) == 2
    for a, b in zip(serial.folds, parallel.folds, strict=True):
        assert a.fit.iterations == b.fit.iterations and a.fit.cost == b.fit.cost
        assert a.fit.values[0] == b.fit.values[0]
        assert a.validation_cost_per_sample == b.validation_cost_per_sample
        assert np.array_equal(a.evaluations[0].y_hat, b.evaluations[0].y_hat)
        assert np.array_equal(a.readings[0].noise.vector(), b.readings[0].noise.vector())


def test_a_steps_candidates_tested_fold_by_fold_in_the_workers_are_the_serial_ones(short_lag):
    """Each fold of each candidate is a task of its own in the workers (so a long
    candidate's two folds run at once): the candidates are the ones tested one fold after
    the other in this process, bit for bit, and an effect the model has is skipped."""
    import time

    from driveline_id.diagnose.findings import Step
    from driveline_id.diagnose.search import _process_pool, _test_all
    from driveline_id.diagnose.stages import fit_stage

    veh, est, val = _fold_parts(short_lag)
    effects = ("quadratic_air_drag", "transmission_sensor_lag", "cog_wheel_averaging")
    opts = dg.DiagnoseOptions(sensors="config", candidates=effects)
    current = fit_stage("model1+cog_wheel_averaging", est, val, veh, options=opts)
    serial = [dg.test_candidate(e, current, veh, opts) for e in effects[:2]]
    step = Step(1, current, [], [])
    with _process_pool(2) as pool:
        _test_all(step, current, veh, opts, None, time.perf_counter(), pool)
    assert [c.effect for c in step.candidates] == list(effects[:2])
    for a, b in zip(serial, step.candidates, strict=True):
        assert a.reason == b.reason and a.iterations == b.iterations > 0
        assert a.gap == b.gap and a.significant == b.significant
        assert a.test == b.test and np.array_equal(a.p_value, b.p_value, equal_nan=True)
        assert a.channel_reduction_percent == b.channel_reduction_percent
        for fa, fb in zip(a.stage.folds, b.stage.folds, strict=True):
            assert fa.fit.values[0] == fb.fit.values[0]
            assert np.array_equal(fa.evaluations[0].y_hat, fb.evaluations[0].y_hat)
            # predicted (after the folds, in this process) only above the practical floor
            assert (fa.readings[0] is None) == (fb.readings[0] is None) == (not a.readings)
            if fa.readings[0] is not None:
                assert np.array_equal(fa.readings[0].noise.vector(),
                                      fb.readings[0].noise.vector())
        assert a.stage.fixed == b.stage.fixed
    assert step.candidates[1].significant               # the hidden lag, named either way


@pytest.mark.parametrize("cores, jobs, workers, threads", [
    (2, None, 2, 1), (1, None, 1, 1), (16, None, 6, 2), (16, 3, 3, 4), (2, 1, 1, 2)])
def test_workers_one_per_core_and_the_cores_shared_out(monkeypatch, cores, jobs, workers,
                                                       threads):
    """A search starts one worker per core, at most a step's six candidates; the cores
    left over become threads of the workers' fits (at most four each)."""
    import driveline_id.diagnose.search as search
    import driveline_id.estimate.shooting as shooting

    monkeypatch.setattr(search, "available_cores", lambda: cores)
    monkeypatch.setattr(shooting, "available_cores", lambda: cores)
    n = search.search_jobs(jobs, 6)
    assert n == workers
    assert shooting.worker_threads(n) == threads


def test_candidates_start_in_the_order_of_their_expected_time():
    """A candidate's expected time counts its starts and, for a nonlinear model, its RK4
    sub-steps (a stiff nonlinear clutch needs several per grid step); an affine model
    steps with its step matrix, whatever its sub-steps."""
    from types import SimpleNamespace

    from driveline_id.diagnose.search import REFIT_COST, expected_cost

    veh = load_vehicle()
    m = build_model("model1", gear=1, vehicle=veh)
    current = SimpleNamespace(
        model_name=m.name, model=m, values=m.default_values(), starts={},
        folds=[SimpleNamespace(fitted=[SimpleNamespace(dt=0.01)])])
    opts = dg.DiagnoseOptions()
    effects = ("propeller_shaft_flexibility", "drive_shaft_backlash", "clutch_flexibility",
               "clutch_nonlinearity", "transmission_sensor_lag")
    cost = {e: expected_cost(e, current, veh, opts) for e in effects}
    # the backlash from two starts with the model's one sub-step
    assert cost["drive_shaft_backlash"] == pytest.approx(2 * REFIT_COST["drive_shaft_backlash"])
    # affine: the sub-steps a stiff spring needs do not count
    assert cost["clutch_flexibility"] == pytest.approx(1.0)
    assert cost["propeller_shaft_flexibility"] == \
        pytest.approx(REFIT_COST["propeller_shaft_flexibility"])
    # Model 3's stiff clutch spring needs two sub-steps in its nonlinear step
    assert cost["clutch_nonlinearity"] == pytest.approx(2 * REFIT_COST["clutch_nonlinearity"])
    assert cost["transmission_sensor_lag"] == pytest.approx(REFIT_COST["transmission_sensor_lag"])
    # the sensor-timing fit is a second start of the sensor lag
    current.starts = {"transmission_sensor_lag": {"alpha": 0.1}}
    assert expected_cost("transmission_sensor_lag", current, veh, opts) == \
        pytest.approx(2 * REFIT_COST["transmission_sensor_lag"])
    assert max(cost, key=cost.get) == "clutch_nonlinearity"


def test_a_candidate_below_the_practical_floor_is_rejected_without_predicting_its_readings(
        short_lag):
    """Its readings' predictions (a Kalman predictor and its noise fit per fold) could not
    change the decision: they are made only for a candidate whose gap shrinks by the
    floor, and with test_below_floor for every one, with the same gaps and decisions."""
    from driveline_id.diagnose.stages import fit_stage
    from driveline_id.diagnose.statistics import NOT_RUN_TEST_NAME, TEST_NAME

    veh, est, val = _fold_parts(short_lag)
    opts = dg.DiagnoseOptions(sensors="config")
    current = fit_stage("model1+cog_wheel_averaging", est, val, veh, options=opts)
    lag, drag = (dg.test_candidate(e, current, veh, opts)
                 for e in ("transmission_sensor_lag", "quadratic_air_drag"))
    # the hidden 0.11 s lag clears the floor and is tested on its predicted readings
    assert lag.reduction_percent > opts.min_reduction_percent and lag.test == TEST_NAME
    assert lag.significant and lag.p_value < opts.alpha_level and lag.readings > 0
    assert all(r is not None for f in lag.stage.folds for r in f.readings)
    # the drag changes nothing: rejected below the floor, its readings not predicted
    assert drag.reduction_percent < opts.min_reduction_percent
    assert not drag.significant and drag.test == NOT_RUN_TEST_NAME
    assert np.isnan(drag.p_value) and drag.readings == 0
    assert "run only above that floor" in drag.reason
    assert all(r is None for f in drag.stage.folds for r in f.readings)
    every = dg.test_candidate("quadratic_air_drag", current, veh,
                              replace(opts, test_below_floor=True))
    assert every.test == TEST_NAME and np.isfinite(every.p_value) and every.readings > 0
    assert not every.significant
    assert every.gap == drag.gap and every.iterations == drag.iterations
    assert every.reduction_percent == drag.reduction_percent


def test_cli_test_all_candidates_runs_every_candidates_test(short_lag, monkeypatch, tmp_path):
    """--test-all-candidates reaches the search as DiagnoseOptions.test_below_floor."""
    import cli.diagnose_cmd as cmd
    from driveline_id.errors import InputError

    seen = []

    def stop(start_model, pf, prepared, settings, veh, opts):
        seen.append(opts.test_below_floor)
        raise InputError("stopped before the search")

    monkeypatch.setattr(cmd, "diagnose_logs", stop)
    path, _ = short_lag
    for extra in ([], ["--test-all-candidates"]):
        r = CliRunner().invoke(main, ["diagnose", "--model", "model1", path, "--quiet",
                                      "--out", str(tmp_path / "d.yaml"), *extra])
        assert r.exit_code != 0 and "stopped before the search" in r.output
    assert seen == [False, True] and os.listdir(tmp_path) == []


def test_refit_start_gives_its_states_only_to_its_own_model_and_logs():
    """The sensor-timing fit's states warm-start the lag candidate's refit only where
    the refit is of the same model on the logs the fit was fitted on."""
    from types import SimpleNamespace

    from driveline_id.diagnose.stages import RefitStart

    t = np.arange(0.0, 2.0, 0.01)
    states = np.outer(np.sin(t), [1.0, 2.0, 3.0, 4.0, 5.0])
    start = RefitStart({"alpha": 0.1}, "model1+transmission_sensor_lag+cog_wheel_averaging",
                       (t,), (states,))
    same = [SimpleNamespace(t=t.copy())]
    # the same model named in another order
    got = start.states_for("model1+cog_wheel_averaging+transmission_sensor_lag", same)
    assert got is not None and np.array_equal(got[0], states)
    got[0][:] = 0.0                      # a copy: the start stays as it was
    assert np.array_equal(start.states[0], states)
    assert start.states_for("model1+transmission_sensor_lag", same) is None
    assert start.states_for(start.model_name, [SimpleNamespace(t=t + 0.01)]) is None
    assert start.states_for(start.model_name, [SimpleNamespace(t=t[:-1])]) is None
    assert start.states_for(start.model_name, same * 2) is None
