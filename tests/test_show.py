"""drvid show: the output files as tables (text, CSV, JSON, Markdown)."""

from __future__ import annotations

import csv
import io
import json
import os

import pytest
import yaml
from click.testing import CliRunner

from cli.main import main

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "configs",
                       "thesis_example.params.yaml")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("show")
    r = CliRunner()
    log = d / "t.csv"
    assert r.invoke(main, ["simulate", "--duration", "30", "--seed", "3",
                           "--out", str(log)]).exit_code == 0
    out = {"params": d / "p.yaml", "validation": d / "v.yaml", "controller": d / "c.yaml"}
    assert r.invoke(main, ["fit", str(log), "--model", "model1", "--quiet",
                           "--out", str(out["params"])]).exit_code == 0
    assert r.invoke(main, ["validate", str(out["params"]), "--no-plots",
                           "--out", str(out["validation"])]).exit_code == 0
    assert r.invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                           "--out", str(out["controller"])]).exit_code == 0
    return out


def test_params_table_holds_the_files_values_in_every_format(files):
    doc = yaml.safe_load(files["params"].read_text())
    r = CliRunner().invoke(main, ["show", str(files["params"]), "--format", "json"])
    assert r.exit_code == 0, r.output
    rows = {x["parameter"]: x for x in json.loads(r.output)}
    for name, e in doc["parameters"].items():
        assert rows[name]["value"] == e["value"] and rows[name]["std"] == e["std"]
    assert rows["k"]["rel_std_percent"] == pytest.approx(
        100 * doc["parameters"]["k"]["std"] / doc["parameters"]["k"]["value"], abs=0.06)
    r = CliRunner().invoke(main, ["show", str(files["params"]), "--format", "csv"])
    table = list(csv.reader(io.StringIO(r.output)))
    assert table[0][:3] == ["parameter", "value", "std"] and len(table) == len(rows) + 1
    r = CliRunner().invoke(main, ["show", str(files["params"]), "--format", "markdown"])
    assert r.output.splitlines()[1].startswith("|---|") and "| k |" in r.output
    r = CliRunner().invoke(main, ["show", str(files["params"])])
    assert "drvid.params/1" in r.output and "Nm/rad" in r.output


def test_validation_and_controller_tables(files):
    v = yaml.safe_load(files["validation"].read_text())
    r = CliRunner().invoke(main, ["show", str(files["validation"]), str(files["controller"]),
                                  "--format", "json"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["show", str(files["validation"]), "--format", "json"])
    rows = {x["speed"]: x for x in json.loads(r.output)}
    assert rows["wheel_speed"]["fit_percent"] == v["nrmse_fit_percent"]["wheel_speed"]
    assert rows["engine_speed"]["whiteness"] in ("pass", "fail")
    r = CliRunner().invoke(main, ["show", str(files["controller"])])
    assert "Kx" in r.output and "phase_margin_deg" in r.output


def test_show_refuses_other_files_with_one_message(tmp_path):
    cfg = os.path.join(os.path.dirname(__file__), "..", "configs", "scania_144l530.yaml")
    r = CliRunner().invoke(main, ["show", cfg])
    assert r.exit_code == 1 and "schema 'drvid.vehicle/1' is not one drvid shows" in r.output
    r = CliRunner().invoke(main, ["show", str(tmp_path / "none.yaml")])
    assert r.exit_code == 1 and "no such file" in r.output and "Traceback" not in r.output
