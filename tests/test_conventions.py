"""One option vocabulary and one exit-code rule across the commands (docs/commands.md)."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = str(ROOT / "configs" / "thesis_example.params.yaml")
TRIAL2 = str(ROOT / "data" / "trial2.csv")
COMPUTING = (["fit"], ["fit-batch"], ["validate"], ["diagnose"], ["inspect"], ["segments"],
             ["simulate"], ["summarize"], ["synth", "speed"], ["synth", "gearshift"])


def _help(cmd: list[str]) -> str:
    r = CliRunner().invoke(main, [*cmd, "--help"])
    assert r.exit_code == 0, r.output
    return r.output


@pytest.mark.parametrize("cmd", COMPUTING, ids=" ".join)
def test_every_command_has_quiet_and_verbose(cmd):
    text = _help(cmd)
    assert "--quiet" in text and "--verbose" in text


def test_plot_options_are_named_alike():
    for cmd in (["validate"], ["diagnose"], ["synth", "speed"], ["synth", "gearshift"]):
        text = _help(cmd)
        assert "--plot-dir" in text and "--no-plots" in text, cmd
    assert "--report-dir" not in _help(["diagnose"])       # the earlier name, hidden
    assert "--no-plots" in _help(["summarize"])


def test_fit_batch_has_the_fit_options():
    fit, batch = _help(["fit"]), _help(["fit-batch"])
    for opt in ("--free", "--init", "--split-time", "--substeps", "--no-cog-correction",
                "--discretisation", "--fix", "--rate", "--filter-hz", "--max-iter"):
        assert opt in fit and opt in batch, opt
    assert "--no-cog-correction" in _help(["diagnose"])


def test_a_gear_mismatch_exits_1_everywhere(tmp_path):
    r1 = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--gear", "4", "--no-plots",
                                   "--out", str(tmp_path / "c.yaml")])
    r2 = CliRunner().invoke(main, ["validate", EXAMPLE, TRIAL2, "--no-plots",
                                   "--out", str(tmp_path / "v.yaml")])
    assert r1.exit_code == r2.exit_code == 1, (r1.output, r2.output)
    assert "gear" in r1.output and "gear" in r2.output
    assert not any(tmp_path.iterdir())


def test_a_malformed_command_line_exits_2(tmp_path):
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--sensor", "flywheel"])
    assert r.exit_code == 2
    r = CliRunner().invoke(main, ["fit", TRIAL2, "--model", "model9",
                                  "--out", str(tmp_path / "p.yaml")])
    assert r.exit_code == 2 and "model9" in r.output


def test_quiet_prints_nothing_and_verbose_reports_the_stages(tmp_path):
    out = tmp_path / "s.csv"
    r = CliRunner().invoke(main, ["simulate", "--duration", "12", "--seed", "2", "--out",
                                  str(out), "--quiet"])
    assert r.exit_code == 0 and r.output == "" and out.exists()
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                                  "--out", str(tmp_path / "c.yaml"), "--quiet"])
    assert r.exit_code == 0 and r.output == ""
    r = CliRunner().invoke(main, ["fit", str(out), "--model", "model1", "--split", "1",
                                  "--out", str(tmp_path / "p.yaml"), "--verbose"])
    assert r.exit_code == 0, r.output
    assert "samples at 100 Hz" in r.output        # the data as prepared
    assert "iterations (NLP built in" in r.output
    # the switch is per command: the next command is not verbose
    r = CliRunner().invoke(main, ["fit", str(out), "--model", "model1", "--split", "1",
                                  "--out", str(tmp_path / "p2.yaml"), "--quiet"])
    assert r.exit_code == 0 and r.output == ""


def test_files_written_are_reported_alike(tmp_path):
    out = tmp_path / "s.csv"
    r = CliRunner().invoke(main, ["simulate", "--duration", "12", "--seed", "2", "--out",
                                  str(out)])
    assert r.exit_code == 0
    said = [ln for ln in r.output.splitlines() if ln.lower().startswith("wrote")]
    assert len(said) == 2 and all(ln.startswith("wrote ") for ln in said), r.output
    r = CliRunner().invoke(main, ["inspect", str(out), "--no-sensor-check",
                                  "--out", str(tmp_path / "i.yaml")])
    assert r.exit_code == 0 and f"wrote {tmp_path / 'i.yaml'}" in r.output
