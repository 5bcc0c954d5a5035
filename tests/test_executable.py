"""The ``drvid`` executable (``cli.main:run``): it ends the process as soon as the
command returns, so its exit codes and outputs are checked in real processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
RUN = "from cli.main import run; run()"


def _drvid(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", RUN, *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_written_files_are_complete_and_the_exit_code_is_zero(tmp_path):
    p = _drvid("simulate", "--duration", "5", "--out", "log.csv", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    lines = (tmp_path / "log.csv").read_text(encoding="utf-8").splitlines()
    assert len(lines) > 40 and lines[-1].count(",") == lines[0].count(",")
    truth = yaml.safe_load((tmp_path / "log.truth.yaml").read_text(encoding="utf-8"))
    assert truth["parameters"]["k"]["value"] > 0


def test_a_user_error_ends_with_its_message_and_exit_code(tmp_path):
    p = _drvid("fit", "missing.csv", "--out", "p.yaml", cwd=tmp_path)
    assert p.returncode == 1
    assert "missing.csv" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "p.yaml").exists()
    usage = _drvid("fit", "--substeps", "zero", cwd=tmp_path)
    assert usage.returncode == 2 and "--substeps" in usage.stderr


def test_help_reaches_the_pipe_whole(tmp_path):
    p = _drvid("fit", "--help", cwd=tmp_path)
    assert p.returncode == 0
    # the whole text, up to click's last line, though the process ends at once
    assert p.stdout.startswith("Usage: drvid fit")
    assert "Show this message and exit." in p.stdout.rstrip().splitlines()[-1]
    assert "--model" in p.stdout and len(p.stdout.splitlines()) > 20
