"""The Python API (driveline_id.api, docs/api.md): its tables against the truth of the
sample logs, its state space against the model library's linearisation, its files
against the command line's, and the README's example run as written."""

from __future__ import annotations

import io
import re
import shutil
import subprocess
import sys

import control
import numpy as np
import pandas as pd
import pytest
import yaml
from matplotlib.figure import Figure

import driveline_id as drv
from driveline_id import api
from driveline_id.errors import ConfigError, UsageError
from driveline_id.report import render_figures, validation_figures


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


@pytest.fixture(scope="module")
def trial1_fit(data_dir):
    return drv.fit(str(data_dir / "trial1.csv"))


@pytest.fixture(scope="module")
def trial2_check(data_dir):
    return api.validate(str(data_dir / "trial2.truth.yaml"), str(data_dir / "trial2.csv"))


def test_fit_recovers_the_truth_of_trial1(trial1_fit, data_dir):
    p = trial1_fit.parameters
    assert list(p.columns) == ["value", "std", "unit", "description", "fixed", "flag"]
    truth = api.read_params(data_dir / "trial1.truth.yaml").parameters["value"]
    assert p.loc["k", "value"] == pytest.approx(70640.0, rel=0.02)
    for name, tol in (("J1", 0.01), ("J2", 0.01), ("alpha", 0.1)):
        assert p.loc[name, "value"] == pytest.approx(truth[name], rel=tol), name
    assert p.loc["k", "unit"] == "Nm/rad" and p.loc["alpha", "unit"] == "s"
    assert (p["std"] > 0).all() and not p["fixed"].any()
    # the std the file keeps is the estimator's, to two digits
    assert p.loc["k", "std"] == pytest.approx(trial1_fit.result.std[0]["k"], rel=0.01)


def test_covariance_is_the_correlation_scaled_by_the_stds(trial1_fit):
    cov, corr = trial1_fit.covariance, trial1_fit.correlation
    assert list(cov.index) == list(cov.columns) == trial1_fit.result.free_names
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(cov, cov.T)
    full = [trial1_fit.result.theta_std[n] for n in cov.index]
    assert np.sqrt(np.diag(cov)) == pytest.approx(full, rel=1e-12)
    # the table's std is the file's, to two digits
    std = trial1_fit.parameters.loc[cov.index, "std"].to_numpy()
    assert np.sqrt(np.diag(cov)) == pytest.approx(std, rel=0.05)


def test_fit_percent_per_log_and_part(trial1_fit, data_dir):
    fp = trial1_fit.fit_percent
    assert fp.index.names == ["file", "part"]
    val = fp.loc[(str(data_dir / "trial1.csv"), "validation")]
    assert (val[["engine_speed", "transmission_speed", "wheel_speed"]] > 95).all()
    assert val["cost_per_sample"] > 0


def test_fit_plot_shows_both_parts(trial1_fit):
    fig = trial1_fit.plot()
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    fp = trial1_fit.fit_percent.xs("validation", level="part").iloc[0]
    assert labels[1] == f"validation: fit {fp['transmission_speed']:.1f} %"
    with pytest.raises(UsageError, match="1 log"):
        trial1_fit.plot(log=1)


def test_state_space_matches_the_library_linearisation(trial1_fit):
    ss = trial1_fit.state_space()
    m, values = trial1_fit.driveline()
    A, B, H, C = m.linearise(values)
    assert (ss.nstates, ss.ninputs, ss.noutputs) == (4, 2, 3)
    assert ss.input_labels == ["u", "l"]
    assert ss.output_labels == ["engine_speed", "transmission_speed", "wheel_speed"]
    assert ss.state_labels == m.state_names
    assert np.allclose(ss.D, 0.0)
    assert np.allclose(control.dcgain(ss), -C @ np.linalg.solve(A, np.hstack([B, H])))
    # stationary: the transmission turns i_f, the engine i_t i_f times the wheel
    g = control.dcgain(ss)
    i_t, i_f = m.i_t, m.i_f
    assert g[0, 0] / g[2, 0] == pytest.approx(i_t * i_f, rel=1e-9)
    assert g[1, 0] / g[2, 0] == pytest.approx(i_f, rel=1e-9)
    assert g[2, 0] > 0 > g[2, 1]           # torque speeds the truck up, the load slows it


def test_another_gear_needs_a_physical_set(trial1_fit):
    with pytest.raises(UsageError, match="physical"):
        trial1_fit.state_space(gear=5)


def test_to_yaml_reads_back_the_same_model(trial1_fit, tmp_path):
    path = trial1_fit.to_yaml(tmp_path / "p.yaml")
    assert path.read_text().startswith("# drvid fit: model1+transmission_sensor_lag")
    back = drv.read_params(path)
    assert back.name == trial1_fit.name and back.gear == 1
    pd.testing.assert_frame_equal(back.parameters, trial1_fit.parameters)
    assert back.load == trial1_fit.load
    a, b = back.state_space(), trial1_fit.state_space()
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in "ABCD")
    assert np.allclose(back.correlation, trial1_fit.correlation, atol=5e-5)


def test_to_yaml_writes_what_drvid_fit_writes(simulated_log, tmp_path, drvid):
    log, _ = simulated_log("cli_api", model="model1", gear=1, duration=20.0, seed=3)
    r = drvid("fit", log, "--model", "model1", "--split", "1", "--out", tmp_path / "cli.yaml",
              "--quiet")
    assert r.exit_code == 0, r.output
    api.fit(log, model="model1", split=1.0).to_yaml(tmp_path / "api.yaml")

    def timeless(name):             # the solver's timings differ from run to run
        text = (tmp_path / name).read_text()
        return re.sub(r"(build_s|solve_s|wall_s): [0-9.e+-]+", r"\1: T", text)

    assert timeless("cli.yaml") == timeless("api.yaml")


def test_validate_trial2_with_its_truth(trial2_check):
    fp = trial2_check.fit_percent
    assert list(fp.index) == ["trial2.truth"] and (fp.to_numpy() > 95).all()
    assert (trial2_check.verdicts == "pass").all().all()
    tests = trial2_check.tests
    assert len(tests) == 6 and set(tests["test"]) == {"whiteness", "independence"}
    assert ((tests["p_value"] >= 0.05) == (tests["verdict"] == "pass")).all()
    assert (tests["samples"] > 1000).all()
    doc = trial2_check.document
    assert doc["schema"] == "drvid.validation/1"
    assert doc["nrmse_fit_percent"]["wheel_speed"] == pytest.approx(fp.loc["trial2.truth",
                                                                           "wheel_speed"])


def test_validation_figures_render(trial2_check):
    figs = trial2_check.figures()
    assert sorted(figs) == sorted(f"trial2.truth_{k}.png" for k in
                                  ("speeds", "transmission_zoom", "torsion", "residuals",
                                   "correlation"))
    assert all(isinstance(f, Figure) for f in figs.values())
    assert len(figs["trial2.truth_speeds.png"].axes) == 4     # torsion and three speeds
    assert len(figs["trial2.truth_correlation.png"].axes) == 6
    buf = io.BytesIO()
    figs["trial2.truth_speeds.png"].savefig(buf, format="png")
    assert buf.getvalue().startswith(b"\x89PNG")
    pngs = render_figures(trial2_check.result)
    assert list(pngs) == [n for n, _ in validation_figures(trial2_check.result)]
    assert all(b.startswith(b"\x89PNG") for b in pngs.values())


def test_validate_a_fit_in_memory_on_its_held_out_part(trial1_fit):
    check = trial1_fit.validate()
    fp = trial1_fit.fit_percent.xs("validation", level="part").iloc[0]
    for ch in ("engine_speed", "transmission_speed", "wheel_speed"):
        assert check.fit_percent.iloc[0][ch] == pytest.approx(fp[ch], abs=0.05), ch


def test_synth_speed_reproduces_5_25(example_params, tmp_path):
    c = drv.synth_speed(example_params, run_simulations=False)
    assert c.kind == "speed"
    assert c.gains["Kx"] == pytest.approx([7624.6, 34.705, 2357.3], rel=1e-4)
    assert c.margins["phase_margin_deg"] == pytest.approx(60.5, abs=0.05)
    assert np.all(c.closed_loop_poles.real < 0)
    assert "discrete" in c.document
    back = yaml.safe_load(c.to_yaml(tmp_path / "c.yaml").read_text())
    assert back["gains"] == c.document["gains"]


def test_diagnose_names_the_sensor_lag_of_trial1(data_dir):
    d = api.diagnose(str(data_dir / "trial1.csv"), model="model1", max_steps=1,
                     effects=["transmission_sensor_lag"],
                     cross_validate=False, sensors="config")
    assert list(d.findings["effect"]) == ["transmission_sensor_lag"]
    assert d.findings.loc[0, "gap_after"] < d.findings.loc[0, "gap_before"]
    assert d.final.parameters.loc["alpha", "value"] == pytest.approx(0.1, rel=0.1)
    assert d.document["schema"] == "drvid.diagnosis/1"


def test_errors_name_what_is_wrong(data_dir, tmp_path):
    with pytest.raises(UsageError, match="no setting 'splitt'"):
        drv.fit(str(data_dir / "trial1.csv"), splitt=0.5)
    with pytest.raises(UsageError, match="no parameter 'k_c'"):
        drv.fit(str(data_dir / "trial1.csv"), model="model1", fix={"k_c": 1.0})
    with pytest.raises(ConfigError, match="not found"):
        drv.read_params(tmp_path / "none.yaml")
    with pytest.raises(UsageError, match="no option"):
        api.diagnose(str(data_dir / "trial1.csv"), model="model1", sensor="config")


def test_import_stays_light():
    code = ("import sys, driveline_id; heavy = [m for m in ('casadi', 'pandas', 'matplotlib', "
            "'control', 'scipy') if m in sys.modules]; print(heavy); "
            "print(callable(driveline_id.fit), 'casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split("\n")
    assert out[0] == "[]"                       # nothing heavy until the API is used
    assert out[1] == "True True"


def test_readme_example_runs(repo_root, tmp_path, capsys):
    text = (repo_root / "README.md").read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    (tmp_path / "data").mkdir()
    shutil.copy(repo_root / "data" / "trial1.csv", tmp_path / "data")
    ns: dict = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        exec(compile(code, "README.md", "exec"), ns)
    printed = capsys.readouterr().out
    # what the text after the block says it prints
    p = ns["model"].parameters
    assert round(p.loc["k", "value"]) == 70572 and p.loc["k", "std"] == 410
    fp = ns["check"].fit_percent.iloc[0].round(1)
    assert (fp["engine_speed"], fp["transmission_speed"], fp["wheel_speed"]) == (98.5, 96.8,
                                                                                  98.4)
    g = control.dcgain(ns["ss"])
    assert round(g[0, 0], 2) == 2.02 and round(g[0, 0] / g[2, 0], 2) == 59.57
    assert "['u', 'l']" in printed and (tmp_path / "params.yaml").exists()
    assert all(isinstance(f, Figure) for f in ns["figures"].values())


def test_a_document_in_memory_is_checked_like_a_file(example_params):
    from driveline_id.params import params_from_document, read_params

    pf = read_params(example_params)
    again = params_from_document(pf.raw, example_params)
    assert (again.values, again.ratios, again.model_name) == (pf.values, pf.ratios,
                                                              pf.model_name)
    bad = {**pf.raw, "parameters": {**pf.raw["parameters"], "k": {"value": -1.0}}}
    with pytest.raises(ConfigError, match=r"in memory: parameters.k = -1: a stiffness must be > 0"):
        params_from_document(bad, "in memory")
    with pytest.raises(ConfigError, match="unknown schema"):
        api.Model({**pf.raw, "schema": "drvid.params/9"}).state_space()


def test_fit_of_a_bench_takes_the_plants_model_grid_and_filter(data_dir):
    """As `drvid fit data/bench1.csv --vehicle bench_two_mass`: the config's model, the
    grid from the logging rate and the filter from the shaft resonance."""
    f = drv.fit(str(data_dir / "bench1.csv"), vehicle="bench_two_mass",
                model="model1+coulomb_friction")
    truth = yaml.safe_load((data_dir / "bench1.truth.yaml").read_text())["parameters"]
    for name in ("J1", "J2", "k"):
        assert f.parameters.loc[name, "value"] == pytest.approx(truth[name]["value"],
                                                                rel=0.01), name
    assert f.logs[0].full.rate_hz == pytest.approx(1000.0, rel=0.01)
    assert f.document["data"]["filter_hz"] > 6.0
    from driveline_id.vehicle import load_vehicle

    plain = drv.fit(str(data_dir / "bench1.csv"), vehicle="bench_two_mass")
    assert plain.settings.model == load_vehicle("bench_two_mass").default_model


def test_diagnose_without_effects_leaves_the_candidates_to_the_plants_rule():
    from driveline_id.api.diagnosing import _options

    assert _options({}, effects=None, max_steps=1).candidates is None
    assert _options({}, effects=["drive_shaft_backlash"],
                    max_steps=1).candidates == ("drive_shaft_backlash",)
    with pytest.raises(UsageError, match="unknown effect 'gravity'"):
        _options({}, effects=["gravity"], max_steps=1)
