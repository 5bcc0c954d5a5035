"""``drvid inspect``: summary, outputs, and the bad-input contract (exit 1, one message)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml
from click.testing import CliRunner
from logtools import BAD_CASES, make_log_frame, write_bad_log, write_log, write_text

from cli.main import main
from driveline_id.logs import read_log
from driveline_id.preprocess import preprocess


def run(*args: str):
    # these logs are made up (sinusoidal speeds), not a driveline's response: the sensor
    # timing check, which fits a model, is tested on simulated logs in test_sensors.py
    return CliRunner().invoke(main, ["inspect", *map(str, args), "--no-sensor-check"])


@pytest.fixture
def good(tmp_path):
    return write_log(tmp_path / "trial1.csv", make_log_frame(duration=30.0, seed=2))


def test_summary(good):
    r = run(good)
    assert r.exit_code == 0, r.output
    out = r.output
    log = read_log(good)
    for part in ("trial1.csv", f"Rows          {len(log)}", "Duration      30.", "median",
                 "% outside 0.05-0.11 s", "Gear          1 (from column 'gear')",
                 "lumped ratio i = i_t i_f = 59.57", "engine speed", "rad/s",
                 "u = M_m - M_fr:m", "100 Hz grid", f"{len(preprocess(log))} uniform samples",
                 "6 Hz zero-phase Butterworth", "Warnings      none"):
        assert part in out, f"{part!r} not in output:\n{out}"


def test_help_has_an_example():
    r = CliRunner().invoke(main, ["inspect", "--help"])
    assert r.exit_code == 0
    assert "Example:" in r.output and "drvid inspect trial1.csv" in r.output


@pytest.mark.parametrize("case", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_input_exits_1_with_one_message(tmp_path, case):
    path = write_bad_log(tmp_path / f"bad_{case[0]}.csv", case)
    out_png, out_pq = tmp_path / "p.png", tmp_path / "p.parquet"
    r = run(path, "--plot", out_png, "--write", out_pq)
    assert r.exit_code == 1, r.output
    assert isinstance(r.exception, SystemExit)  # handled, not a crash
    assert "Traceback" not in r.output
    assert r.output.startswith("Error: ") and r.output.count("Error:") == 1
    assert str(path) in r.output
    for part in case[2]:
        assert part in r.output
    # no partial output, no temporary files left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_subprocess_has_no_traceback(tmp_path):
    path = write_bad_log(tmp_path / "rpm.csv", next(c for c in BAD_CASES if c[0] == "rpm"))
    code = "from cli.main import main; main(prog_name='drvid')"
    p = subprocess.run([sys.executable, "-c", code, "inspect", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    assert "probably in rpm" in p.stderr and "--columns" in p.stderr


def test_gear_option_and_ratio_check(good):
    r = run(good, "--gear", "3")
    assert r.exit_code == 0, r.output
    assert "Gear          3 (from --gear)" in r.output
    assert "does not match gear 3" in r.output and "nearest gear is 1" in r.output


def test_bridged_gap_is_reported(tmp_path):
    df = make_log_frame(duration=30.0)
    df.loc[[40, 41], "transmission_speed"] = np.nan
    r = run(write_log(tmp_path / "gap.csv", df))
    assert r.exit_code == 0, r.output
    assert "bridged 2 empty cells" in r.output and "rows 41-42" in r.output


def test_columns_file_with_rpm(tmp_path):
    df = make_log_frame(duration=30.0)
    ref = read_log(write_log(tmp_path / "ref.csv", df))
    df = df.rename(columns={"engine_speed": "n_mot"})
    df["n_mot"] *= 60 / (2 * math.pi)
    path = write_log(tmp_path / "rpm.parquet", df)
    cols = write_text(tmp_path / "cols.yaml", "engine_speed: {column: n_mot, unit: rpm}\n")
    out = tmp_path / "summary.yaml"
    r = run(path, "--columns", cols, "--out", out)
    assert r.exit_code == 0, r.output
    assert "'n_mot' (rpm)" in r.output
    s = yaml.safe_load(out.read_text())
    assert s["schema"] == "drvid.inspect/1"
    assert s["signals"]["engine_speed"]["max"] == pytest.approx(ref.engine_speed.max(), rel=1e-9)
    assert s["gear"]["lumped_ratio"] == pytest.approx(59.5683)


def test_write_parquet_and_plot(good, tmp_path):
    out_pq, out_png = tmp_path / "prep.parquet", tmp_path / "prep.png"
    r = run(good, "--rate", "50", "--filter-hz", "5", "--write", out_pq, "--plot", out_png)
    assert r.exit_code == 0, r.output
    table = pq.read_table(out_pq)
    df = table.to_pandas()
    assert list(df.columns) == ["time", "engine_speed", "transmission_speed", "wheel_speed", "u"]
    # the data fit uses: speed samples moved back by the config's cog intervals
    from driveline_id.pipeline import Settings, data_cog_shift
    from driveline_id.vehicle import load_vehicle

    veh = load_vehicle()
    cogs = data_cog_shift(Settings(model="model1"), veh)
    prep = preprocess(read_log(good), rate_hz=50.0, filter_hz=5.0, cogs=cogs)
    assert cogs and "cog timing  each speed sample moved back" in r.output
    np.testing.assert_array_equal(df["time"], prep.t)
    np.testing.assert_array_equal(df[["engine_speed", "transmission_speed", "wheel_speed"]],
                                  prep.y)
    np.testing.assert_array_equal(df["u"], prep.u)
    assert b"drvid" in table.schema.metadata
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []
    # --no-cog-correction: the stamps as logged, as fit --no-cog-correction
    r = run(good, "--rate", "50", "--filter-hz", "5", "--write", out_pq, "--no-cog-correction")
    assert r.exit_code == 0 and "none (--no-cog-correction)" in r.output
    plain = preprocess(read_log(good), rate_hz=50.0, filter_hz=5.0)
    np.testing.assert_array_equal(pq.read_table(out_pq).to_pandas()["wheel_speed"],
                                  plain.y[:, 2])


def test_write_into_missing_directory_fails_cleanly(good, tmp_path):
    r = run(good, "--write", tmp_path / "nope" / "prep.parquet")
    assert r.exit_code == 1
    assert "Traceback" not in r.output and "does not exist" in r.output


def test_failed_write_keeps_the_old_file(good, tmp_path, monkeypatch):
    target = tmp_path / "prep.parquet"
    target.write_bytes(b"old")

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq, "write_table", broken)
    r = run(good, "--write", target)
    assert r.exit_code == 1 and "No space left" in r.output
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


@pytest.mark.parametrize("args, code, part", [
    (["--rate", "10", "--filter-hz", "6"], 1, "Nyquist"),
    (["--rate", "0"], 2, "--rate"),
    (["--gear", "15"], 1, "gear 15 (from --gear) does not exist"),
    (["--vehicle", "no_such_truck"], 1, "no_such_truck"),
])
def test_option_errors(good, args, code, part):
    r = run(good, *args)
    assert r.exit_code == code, r.output
    assert part in r.output and "Traceback" not in r.output


def test_missing_file(tmp_path):
    r = run(tmp_path / "absent.csv")
    assert r.exit_code == 1 and "absent.csv: file not found" in r.output


def test_no_filter_is_noted(good):
    r = run(good, "--filter-hz", "0")
    assert r.exit_code == 0
    assert "filter      none" in r.output and "no low-pass filter" in r.output


def test_parquet_input(tmp_path):
    df = make_log_frame(duration=30.0)
    a = run(write_log(tmp_path / "a.csv", df)).output
    b = run(write_log(tmp_path / "a.parquet", df)).output
    # same summary apart from the file name and hash
    drop = ("File", "sha256")
    strip = [ln for ln in a.splitlines() if not ln.startswith(drop)]
    assert strip == [ln for ln in b.splitlines() if not ln.startswith(drop)]
    assert isinstance(pd.read_parquet(tmp_path / "a.parquet"), pd.DataFrame)


def test_drvid_help_lists_every_command_without_importing_them():
    import subprocess
    import sys

    from cli.main import _COMMANDS, LazyGroup

    code = ("import sys; from click.testing import CliRunner; from cli.main import main; "
            "r = CliRunner().invoke(main, ['--help']); print(r.output); "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy', 'casadi', "
            "'driveline_id.pipeline'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    for name in _COMMANDS:
        assert f"  {name} " in out
    assert out.strip().endswith("[]"), out       # no heavy module was imported
    # every listed command exists, and unknown names are not commands
    for name in _COMMANDS:
        assert LazyGroup._load(name).name in (name, name.replace("-", "_"))
    assert LazyGroup._load("gravity") is None
