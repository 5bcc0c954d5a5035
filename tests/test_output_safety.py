"""Output safety: atomic writes never replace inputs or devices, keep the old file on any
failure, leave no temporary file; batch summaries merge under a lock with normal modes."""

from __future__ import annotations

import errno
import multiprocessing
import os
import stat
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner
from hostile import base_drive

from cli.main import main
from driveline_id import atomic
from driveline_id.atomic import (
    atomic_write,
    atomic_write_text,
    check_outputs,
    clean_stale_temporaries,
    input_scope,
    note_input,
)
from driveline_id.batch import read_summary, run_batch, write_summary
from driveline_id.errors import InputError, UsageError
from driveline_id.pipeline import Settings


def _tmp_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def _device(path: Path) -> str:
    """A character device like /dev/full (as root) or a FIFO; returns what it is."""
    try:
        os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(1, 7))
        return "a character device"
    except (PermissionError, OSError):
        os.mkfifo(path)
        return "a FIFO"


def test_an_input_is_never_replaced(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("old log\n")
    link = tmp_path / "link.csv"
    os.link(log, link)
    with input_scope():
        note_input(log)
        for target in (log, link):
            with pytest.raises(UsageError, match="replace the input"):
                atomic_write_text(target, "params")
    assert log.read_text() == "old log\n" and _tmp_files(tmp_path) == []
    # outside a command's scope the same file is an ordinary output
    atomic_write_text(link, "new\n")
    assert link.read_text() == "new\n" and log.read_text() == "old log\n"


def test_devices_fifos_and_folders_are_refused(tmp_path):
    dev = tmp_path / "full"
    kind = _device(dev)
    mode = os.lstat(dev).st_mode
    with pytest.raises(UsageError, match=f"is {kind}, not a regular file"):
        atomic_write_text(dev, "params")
    assert os.lstat(dev).st_mode == mode        # still the device / FIFO
    with pytest.raises(UsageError, match="is a directory"):
        atomic_write_text(tmp_path, "params")
    with pytest.raises(UsageError, match="name the same file"):
        check_outputs([("--out", tmp_path / "a.yaml"), ("--html", tmp_path / "a.yaml")])
    assert _tmp_files(tmp_path) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_an_unwritable_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(InputError, match="not writable"):
            atomic_write_text(ro / "p.yaml", "x")
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("where", ["write", "flush", "rename", "interrupt"])
def test_a_failure_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch, where):
    target = tmp_path / "params.yaml"
    target.write_text("old params\n")

    def write(tmp: str) -> None:
        Path(tmp).write_text("new but part")
        if where == "write":
            raise OSError(errno.ENOSPC, "No space left on device")
        if where == "interrupt":
            raise KeyboardInterrupt

    if where == "flush":
        def fsync(fd):
            raise OSError(errno.EIO, "Input/output error")
        monkeypatch.setattr(atomic.os, "fsync", fsync)
    if where == "rename":
        def replace(a, b):
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        monkeypatch.setattr(atomic.os, "replace", replace)
    expected = KeyboardInterrupt if where == "interrupt" else InputError
    with pytest.raises(expected) as exc:
        atomic_write(target, write)
    if expected is InputError:
        assert "cannot write" in str(exc.value) and "the old file is kept" in str(exc.value)
    assert target.read_text() == "old params\n" and _tmp_files(tmp_path) == []


def test_an_empty_write_is_a_failure(tmp_path):
    target = tmp_path / "out.yaml"
    with pytest.raises(InputError, match="nothing was written"):
        atomic_write(target, lambda tmp: None)
    assert not target.exists() and _tmp_files(tmp_path) == []


def test_file_mode_follows_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.yaml", "x\n")
        write_summary(pd.DataFrame({"file": ["a.csv"], "status": ["ok"]}), tmp_path / "o")
    finally:
        os.umask(old)
    for p in (tmp_path / "a.yaml", tmp_path / "o" / "summary.csv",
              tmp_path / "o" / "summary.parquet"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o644, p


def test_stale_temporaries_of_killed_runs_are_removed(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        stale = tmp_path / f".params.yaml.{dead.pid}.abcd1234.tmp"
        running = tmp_path / f".params.yaml.{alive.pid}.efgh5678.tmp"
        old = tmp_path / ".params.yaml.qwerty12.tmp"
        other = tmp_path / f".other.yaml.{dead.pid}.abcd1234.tmp"
        for p in (stale, running, old, other):
            p.write_text("half")
        os.utime(old, (0, 0))
        atomic_write_text(tmp_path / "params.yaml", "whole\n")
        assert sorted(_tmp_files(tmp_path)) == sorted([running.name, other.name])
        assert clean_stale_temporaries(tmp_path, "other.yaml") == [other.name]
    finally:
        alive.kill()
        alive.wait()
    assert (tmp_path / "params.yaml").read_text() == "whole\n"


def _rows(tag: str, n: int) -> pd.DataFrame:
    return pd.DataFrame({"file": [f"{tag}{k}.csv" for k in range(n)],
                         "params_file": [f"out/{tag}{k}.yaml" for k in range(n)],
                         "status": ["ok"] * n, "gear": [1] * n, "vehicle": ["v"] * n})


def _write_many(folder: str, tag: str) -> None:
    for k in range(15):
        write_summary(_rows(tag, k + 1), folder)


def test_summaries_of_concurrent_batches_merge(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_write_many, args=(str(folder), tag)) for tag in "ab"]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    df = read_summary(folder)
    assert sorted(df["file"]) == sorted([f"a{k}.csv" for k in range(15)]
                                        + [f"b{k}.csv" for k in range(15)])
    assert _tmp_files(folder) == [] and sorted(p.name for p in folder.iterdir()) == [
        "summary.csv", "summary.parquet"]
    # a refit replaces its row and keeps the others
    again = _rows("a", 1).assign(status="failed")
    write_summary(again, folder)
    df = read_summary(folder).set_index("file")
    assert len(df) == 30 and df.loc["a0.csv", "status"] == "failed"


def test_two_fit_batch_runs_into_one_folder_keep_all_rows(tmp_path):
    logs = []
    for k, gear in enumerate((1, 3)):
        p = tmp_path / f"log{k}.csv"
        base_drive(gear, 40 + k).to_csv(p, index=False)
        logs.append(p)
    out = tmp_path / "out"
    old = os.umask(0o022)
    try:
        for p in logs:
            res = run_batch([str(p)], Settings(model="model1"), out, jobs=1)
            assert res.n_ok == 1
    finally:
        os.umask(old)
    df = read_summary(out)
    assert sorted(Path(f).name for f in df["file"]) == ["log0.csv", "log1.csv"]
    assert sorted(p.name for p in out.glob("*.yaml")) == ["log0.yaml", "log1.yaml"]
    for name in ("summary.csv", "summary.parquet", "log0.yaml"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o644
    assert _tmp_files(out) == []
    csv = pd.read_csv(out / "summary.csv")
    assert sorted(Path(f).name for f in csv["file"]) == ["log0.csv", "log1.csv"]


def test_fit_keeps_the_old_params_file_when_the_fit_fails(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    base_drive(1, 3).assign(engine_torque=500.0, friction_torque=60.0).to_csv(
        "flat.csv", index=False)
    Path("params.yaml").write_text("previous fit\n")
    r = CliRunner().invoke(main, ["fit", "flat.csv"])
    assert r.exit_code == 1 and "is constant" in r.output
    assert Path("params.yaml").read_text() == "previous fit\n"
    assert _tmp_files(tmp_path) == []


def test_a_replaced_output_gets_a_one_line_note(tmp_path):
    from click.testing import CliRunner

    from cli.main import main

    log = tmp_path / "t.csv"
    r = CliRunner().invoke(main, ["simulate", "--duration", "20", "--out", str(log)])
    assert r.exit_code == 0 and "exists and will be replaced" not in r.output
    r = CliRunner().invoke(main, ["simulate", "--duration", "20", "--out", str(log)])
    assert r.exit_code == 0
    assert f"note: {log} exists and will be replaced (--out)" in r.output
