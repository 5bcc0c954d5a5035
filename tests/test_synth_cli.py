"""``drvid synth speed`` and ``drvid synth gearshift`` on the thesis example params file."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from cli.main import main

EXAMPLE = str(Path(__file__).resolve().parents[1] / "configs" / "thesis_example.params.yaml")


def run(args, cwd: Path):
    old = os.getcwd()
    os.chdir(cwd)
    try:
        res = CliRunner().invoke(main, args, catch_exceptions=False)
        files = {p.name: p for p in cwd.resolve().rglob("*") if p.is_file()}
        docs = {n: yaml.safe_load(p.read_text()) for n, p in files.items()
                if n.endswith(".yaml")}
    finally:
        os.chdir(old)
    return res, files, docs


def test_speed_writes_controller(tmp_path):
    res, files, docs = run(["synth", "speed", EXAMPLE, "--gear", "1"], tmp_path)
    assert res.exit_code == 0, res.output
    doc = docs["controller_speed.yaml"]
    assert doc["schema"] == "drvid.controller/2" and doc["kind"] == "speed"
    assert doc["params_file"] == EXAMPLE and doc["gear"] == 1
    assert doc["design"] == {"eta": 5e-8, "alpha": 1e-4, "beta_l": 0.0}
    g = doc["gains"]
    assert g["Kx"][0] == pytest.approx(7620, rel=5e-3)
    assert g["Kr"] == pytest.approx(4470, rel=5e-3)
    assert g["Kl"] == pytest.approx(0.125, rel=5e-3)
    assert doc["observer"]["sensor"] == "engine" and doc["observer"]["rho"] == 5e5
    assert len(doc["observer"]["Kf"]) == 3
    assert doc["margins"]["phase_margin_deg"] == pytest.approx(60.5, rel=0.01)
    assert math.isinf(doc["margins"]["gain_margin"])
    assert doc["operating_point"]["u0"] == pytest.approx(109, abs=0.5)
    assert len(doc["closed_loop_poles"]) == 6
    sims = doc["figures"]["simulations"]
    assert set(sims) == {"model1", "model3"}
    lq, rqv = sims["model1"]["lqg"], sims["model1"]["rqv_kp25"]
    assert lq["overshoot_percent"] < rqv["overshoot_percent"]
    assert lq["oscillation_amplitude_rad_s"] < rqv["oscillation_amplitude_rad_s"]
    pngs = sorted(n for n in files if n.endswith(".png"))
    assert "speed_output_ratio.png" in pngs and "speed_example_5_1.png" in pngs
    assert len(pngs) == len(doc["figures"]["plots"]) == 8
    out = res.output
    assert "Kx = (7624.6, 34.705, 2357.3)" in out
    assert "phase 60.5 deg, gain inf" in out and "rqv_kp25" in out
    assert "wrote controller_speed.yaml" in out


def test_speed_wheel_sensor_design_only(tmp_path):
    res, files, docs = run(["synth", "speed", EXAMPLE, "--sensor", "wheel", "--no-sim",
                            "--no-plots", "--beta", "0.5", "--out", "w.yaml"], tmp_path)
    assert res.exit_code == 0, res.output
    doc = docs["w.yaml"]
    assert doc["observer"]["rho"] == 1e14
    assert doc["margins"]["phase_margin_deg"] == pytest.approx(59.9, rel=0.01)
    assert doc["margins"]["gain_margin"] == pytest.approx(35.0, rel=0.02)
    assert doc["design"]["beta_l"] == 0.5
    assert doc["figures"]["simulations"] == {} and not any(n.endswith(".png") for n in files)


def test_gearshift_writes_controller(tmp_path):
    res, files, docs = run(["synth", "gearshift", EXAMPLE, "--threshold", "10", "--no-plots",
                            "--out", "shift.yaml"], tmp_path)
    assert res.exit_code == 0, res.output
    doc = docs["shift.yaml"]
    assert doc["kind"] == "gearshift" and doc["design"]["eta"] == 0.03
    g = doc["gains"]
    assert g["Kx"] == pytest.approx([4212.3, 20.7, -1252.1], rel=5e-3)
    assert g["K0"] == pytest.approx(2.37e-4, rel=5e-3)
    assert doc["margins"]["phase_margin_deg"] == pytest.approx(77.3, rel=0.01)
    assert doc["margins"]["gain_margin"] == pytest.approx(2.82, rel=0.02)
    assert doc["operating_point"]["u0"] == pytest.approx(138, abs=0.5)
    assert doc["figures"]["threshold_Nm"] == 10.0
    s1 = doc["figures"]["simulations"]["model1"]
    for case in ("plain", "oscillating", "impulse"):
        assert s1[f"lqg_{case}"]["shift_time_s"] < s1[f"undamped_{case}"]["shift_time_s"]
    assert "model3" in doc["figures"]["simulations"]
    assert "undamped condition (6.39)" in res.output and "lqg_plain" in res.output


def test_wrong_gear_is_an_input_error(tmp_path):
    res, files, _ = run(["synth", "speed", EXAMPLE, "--gear", "4"], tmp_path)
    assert res.exit_code == 1
    assert "describes gear 1, not gear 4" in res.output
    assert "Traceback" not in res.output and "controller_speed.yaml" not in files


def test_missing_params_file(tmp_path):
    res, files, _ = run(["synth", "gearshift"], tmp_path)
    assert res.exit_code == 1
    assert "params.yaml not found" in res.output and not files


def test_params_missing_parameter(tmp_path):
    bad = tmp_path / "bad.params.yaml"
    text = Path(EXAMPLE).read_text().replace("  k: {value: 70642.0, unit: Nm/rad}", "")
    bad.write_text(text)
    res, files, _ = run(["synth", "speed", str(bad), "--no-sim", "--no-plots"], tmp_path)
    assert res.exit_code == 1
    assert "parameters.k" in res.output and "controller_speed.yaml" not in files


def test_help_has_examples():
    runner = CliRunner()
    for cmd in ("speed", "gearshift"):
        res = runner.invoke(main, ["synth", cmd, "--help"])
        assert res.exit_code == 0
        assert "Examples:" in res.output and f"drvid synth {cmd}" in res.output
    res = runner.invoke(main, ["synth", "speed", EXAMPLE, "--sensor", "transmission"])
    assert res.exit_code == 2


def test_speed_and_gearshift_designs_do_not_replace_each_other(tmp_path):
    for kind in ("speed", "gearshift"):
        res, files, docs = run(["synth", kind, EXAMPLE, "--no-sim", "--no-plots"], tmp_path)
        assert res.exit_code == 0, res.output
    assert docs["controller_speed.yaml"]["kind"] == "speed"
    assert docs["controller_gearshift.yaml"]["kind"] == "gearshift"


def test_an_operating_point_below_idle_is_warned_about(tmp_path):
    """Gear 14 at the thesis's 2 rad/s wheel speed: the engine would turn at 14 rad/s."""
    import yaml

    from driveline_id.vehicle import load_vehicle

    v = load_vehicle()
    assert v.engine_speed_range == (63.0, 230.0)
    assert v.engine_speed_warning(120.0, "x") is None
    assert "below idle" in v.engine_speed_warning(26.4, "gear 8")
    assert "above the engine's range" in v.engine_speed_warning(300.0, "gear 1")
    res, _, docs = run(["synth", "gearshift", EXAMPLE, "--no-sim", "--no-plots"], tmp_path)
    assert res.exit_code == 0 and "warning" not in res.output
    assert docs["controller_gearshift.yaml"]["warnings"] == []
    pf = yaml.safe_load(open(EXAMPLE))
    assert pf["gear"] == 1
