"""Numbers in files: estimates rounded to what their std supports, with unit and meaning;
poles written one way."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.params import entry_value, read_params, round_std, round_to_std

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = str(ROOT / "configs" / "thesis_example.params.yaml")


@pytest.mark.parametrize(("value", "std", "rounded", "std_rounded"), [
    (70572.41790033023, 408.89136752399867, 70570.0, 410.0),
    (0.1030976242418049, 0.004669355083549603, 0.1031, 0.0047),
    (226.89476157869746, 108.40046332702676, 230.0, 110.0),
    (-0.0193045, 0.0005, -0.0193, 0.0005),
    (4.1043444, 0.0, 4.1043444, 0.0),          # no std (fixed): as it is
])
def test_values_keep_the_digits_their_std_supports(value, std, rounded, std_rounded):
    assert round_to_std(value, std) == pytest.approx(rounded, rel=1e-12)
    assert round_std(std) == pytest.approx(std_rounded, rel=1e-12)


def test_full_precision_is_read_unless_the_value_was_edited():
    e = {"value": 70570.0, "std": 410.0, "value_full": 70572.41790033023}
    assert entry_value(e) == 70572.41790033023
    assert entry_value({**e, "value": 71000.0}) == 71000.0       # edited by hand
    assert entry_value({"value": 3.0}) == 3.0


def test_a_fit_writes_rounded_values_units_and_meanings(tmp_path):
    log = tmp_path / "s.csv"
    r = CliRunner().invoke(main, ["simulate", "--duration", "20", "--seed", "3", "--out",
                                  str(log), "--quiet"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "p.yaml"
    r = CliRunner().invoke(main, ["fit", str(log), "--model", "model1", "--out", str(out),
                                  "--quiet"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(out.read_text())
    pf = read_params(str(out))
    for name, e in doc["parameters"].items():
        assert e["unit"] and len(e["description"]) > 10, (name, e)
        if e["fixed"]:
            continue
        full = e.get("value_full", e["value"])
        assert e["value"] == round_to_std(full, e["std"]), (name, e)
        assert e["std"] == round_std(e["std"])
        # the commands compute with the full precision
        assert pf.values[name] == full
    assert "engine, transmission" in doc["parameters"]["J1"]["description"]
    assert "wheels and vehicle" in doc["parameters"]["J2"]["description"]
    assert doc["load"]["value"] == round_to_std(doc["load"]["value_full"], doc["load"]["std"])
    assert pf.values["l"] == doc["load"]["value_full"]


def test_controller_poles_are_all_re_im_pairs(tmp_path):
    out = tmp_path / "c.yaml"
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                                  "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(out.read_text())
    poles = (doc["closed_loop_poles"] + doc["open_loop_poles"] + doc["observer"]["poles"]
             + doc["open_loop_zeros"]["G_um"])
    assert all(isinstance(p, list) and len(p) == 2 for p in poles), poles
    assert [-172.571, 0.0] in doc["closed_loop_poles"]            # a real one, im = 0
    r = CliRunner().invoke(main, ["show", str(out)])
    assert "-2.78471 - 5.61045i" in r.output
    assert "-172.571" in r.output and "[-172.571" not in r.output
