"""Fleet scale: `drvid fit-batch` on a dask LocalCluster, skip logic, `drvid summarize`."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.batch import (
    GroupBy,
    expand_inputs,
    fleet_statistics,
    plan_batch,
    read_summary,
    robust_outliers,
    run_batch,
    settings_hash,
)
from driveline_id.errors import InputError
from driveline_id.params import entry_value
from driveline_id.pipeline import Settings, params_document, run_fit
from driveline_id.synthetic import DriveSpec, synthesize, write_log

MODEL = "model1"
N_GOOD = 8                  # logs of the default truck, k as the vehicle config gives it
DURATION = 20.0             # s per log
PLANTED_K = 140000.0        # true k of the outlier log, twice the default
FIT_OPTS = ["--model", MODEL, "--gear", "1"]


def _drive(path: Path, seed: int, duration: float = DURATION, values=None, **cols) -> Path:
    log, _ = synthesize(DriveSpec(model=MODEL, gear=1, duration=duration, seed=seed,
                                  values=values))
    for k, v in cols.items():
        log[k] = v
    write_log(path, log)
    return path


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """8 normal logs, one with a far-off k, one with a non-numeric cell, one text file."""
    d = tmp_path_factory.mktemp("fleet")
    logs = d / "logs"
    logs.mkdir()
    good = [_drive(logs / f"trial_{i:02d}.csv", seed=i) for i in range(N_GOOD)]
    planted = _drive(logs / "trial_stiff.csv", seed=100, values={"k": PLANTED_K})
    bad = logs / "trial_bad.csv"
    df = pd.read_csv(good[0])
    df["engine_speed"] = df["engine_speed"].astype(object)
    df.loc[40, "engine_speed"] = "1O4.2"
    df.to_csv(bad, index=False)
    text = logs / "notes.parquet"
    text.write_text("this is not a log\n", encoding="utf-8")
    return {"dir": d, "logs": logs, "good": good, "planted": planted, "bad": bad,
            "text": text}


@pytest.fixture(scope="module")
def batch(fleet):
    """The whole folder fitted once through the command line on 2 local workers."""
    out = fleet["dir"] / "batch_out"
    r = CliRunner().invoke(main, ["fit-batch", str(fleet["logs"]), *FIT_OPTS, "--jobs", "2",
                                  "--out-dir", str(out)])
    return {"result": r, "out": out, "summary": read_summary(out)}


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cl, \
            Client(cl) as c:
        yield c


# --- the batch -------------------------------------------------------------------------
def test_batch_writes_params_and_summary(batch, fleet):
    r, out, df = batch["result"], batch["out"], batch["summary"]
    assert r.exit_code == 1, r.output          # some logs failed
    assert "11 log(s): 9 ok, 2 failed; 11 fit(s) run on 2 worker(s)" in r.output
    assert len(df) == N_GOOD + 3
    ok = df[df["status"] == "ok"]
    assert len(ok) == N_GOOD + 1
    assert (out / "summary.csv").is_file() and (out / "summary.parquet").is_file()
    csv = pd.read_csv(out / "summary.csv")
    assert list(csv.columns) == list(df.columns)
    for col in ("file", "group", "gear", "model", "status", "error", "k", "k_std", "load",
                "road_slope_percent", "fit_est_engine_speed", "fit_val_wheel_speed",
                "solver_status", "iterations", "wall_s", "sha256", "settings_hash"):
        assert col in df.columns
    assert set(ok["solver_status"]) <= {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
    assert (ok["fit_val_engine_speed"] > 80).all()
    for _, row in ok.iterrows():
        doc = yaml.safe_load(Path(row["params_file"]).read_text())
        assert doc["schema"] == "drvid.params/1"
        assert doc["batch"]["settings_hash"] == row["settings_hash"]
        assert doc["data"]["sha256"] == [row["sha256"]]
        assert Path(row["params_file"]).stem == Path(row["file"]).stem
    # no temporary files left behind
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_failed_logs_are_reported_and_others_finish(batch, fleet):
    df = batch["summary"].set_index("file")
    bad = df.loc[str(fleet["bad"])]
    assert bad["status"] == "failed"
    assert "trial_bad.csv" in bad["error"] and "engine_speed" in bad["error"]
    assert "row 41" in bad["error"] and "1O4.2" in bad["error"]
    text = df.loc[str(fleet["text"])]
    assert text["status"] == "failed" and "not a Parquet file" in text["error"]
    assert not Path(bad["params_file"]).exists()
    assert "failed logs:" in batch["result"].output
    assert all(df.loc[str(p), "status"] == "ok" for p in fleet["good"])


@pytest.mark.slow
def test_batch_equals_serial_fits(batch, fleet):
    """The cluster's fits are those of run_fit in this process, to solver tolerance."""
    df = batch["summary"].set_index("file")
    settings = Settings(model=MODEL, gear=1)
    for path in [*fleet["good"], fleet["planted"]]:
        res, logs, vals, veh = run_fit([str(path)], settings)
        doc = params_document(res, logs, vals, veh, settings)
        row = df.loc[str(path)]
        for name, e in doc["parameters"].items():
            assert row[name] == pytest.approx(entry_value(e), rel=1e-6), (path.name, name)
            assert row[f"{name}_std"] == pytest.approx(e["std"], rel=1e-6, abs=1e-12)
        assert row["load"] == pytest.approx(entry_value(doc["load"]), rel=1e-6)
        assert row["iterations"] == doc["solver"]["iterations"]
        fp = doc["fit"]["validation"]["nrmse_fit_percent"]["transmission_speed"]
        assert row["fit_val_transmission_speed"] == pytest.approx(fp, rel=1e-6)


def test_second_run_fits_nothing_and_force_refits(batch, fleet, tmp_path):
    out = batch["out"]
    pf = Path(batch["summary"].set_index("file").loc[str(fleet["good"][0]), "params_file"])
    mtime = pf.stat().st_mtime_ns
    r = CliRunner().invoke(main, ["fit-batch", str(fleet["logs"]), *FIT_OPTS,
                                  "--out-dir", str(out)])
    assert "0 fit(s) run, 11 log(s) unchanged" in r.output, r.output
    df = read_summary(out)
    assert df["cached"].all() and len(df) == N_GOOD + 3
    assert (df["status"] == "ok").sum() == N_GOOD + 1
    assert pf.stat().st_mtime_ns == mtime
    assert sorted(Path(f).name for f in df[df["status"] == "failed"]["file"]) == [
        "notes.parquet", "trial_bad.csv"]

    # a changed log and changed settings refit; --force refits an unchanged one
    logs = tmp_path / "logs"
    logs.mkdir()
    a = logs / "a.csv"
    b = logs / "b.csv"
    a.write_bytes(fleet["good"][0].read_bytes())
    b.write_bytes(fleet["good"][1].read_bytes())
    sub = tmp_path / "out"
    res = run_batch([str(logs / "*.csv")], Settings(model=MODEL, gear=1), sub, jobs=1)
    assert res.fits_run == 2 and res.n_ok == 2
    again = run_batch([str(logs / "*.csv")], Settings(model=MODEL, gear=1), sub, jobs=1)
    assert again.fits_run == 0 and again.n_cached == 2
    pd.testing.assert_frame_equal(res.summary.drop(columns=["cached"]),
                                  again.summary.drop(columns=["cached"]))
    _drive(b, seed=N_GOOD + 1)                      # b changes
    changed = run_batch([str(logs)], Settings(model=MODEL, gear=1), sub, jobs=1)
    assert changed.fits_run == 1
    assert not changed.summary.set_index("file").loc[str(b), "cached"]
    forced = CliRunner().invoke(main, ["fit-batch", str(a), *FIT_OPTS, "--out-dir", str(sub),
                                       "--jobs", "1", "--force"])
    assert forced.exit_code == 0, forced.output
    assert "1 fit(s) run on 1 worker(s), 0 log(s) unchanged" in forced.output
    other = plan_batch([str(a)], Settings(model=MODEL, gear=1, split=0.6), sub)
    assert len(other.tasks) == 1                    # other settings: not up to date


def test_summarize_flags_the_planted_outlier(batch, fleet, tmp_path):
    out = batch["out"]
    table = tmp_path / "fleet.yaml"
    r = CliRunner().invoke(main, ["summarize", str(out), "--out", str(table)])
    assert r.exit_code == 0, r.output
    assert "vehicle scania_144l530, gear 1: 9 log(s) fitted" in r.output
    outl = r.output.split("outliers (")[1]
    assert "trial_stiff.csv: k = " in outl
    assert "trial_00.csv" not in outl
    assert "2 log(s) failed" in r.output
    assert (out / "summary.png").stat().st_size > 10_000
    doc = yaml.safe_load(table.read_text())
    assert doc["schema"] == "drvid.fleet/1"
    (g,) = doc["groups"]
    assert g["gear"] == 1 and g["logs"] == N_GOOD + 1
    flagged = [(o["file"], o["parameter"]) for o in g["outliers"]]
    assert ("trial_stiff.csv", "k") in flagged
    k = g["parameters"]["k"]
    assert k["min"] < k["median"] < PLANTED_K * 0.7 < k["max"]
    csv = tmp_path / "fleet.csv"
    r = CliRunner().invoke(main, ["summarize", str(out / "summary.csv"), "--out", str(csv),
                                  "--plot", str(tmp_path / "p.png")])
    assert r.exit_code == 0, r.output
    t = pd.read_csv(csv)
    assert t.set_index("parameter").loc["k", "outliers"] == "trial_stiff.csv"
    assert (tmp_path / "p.png").is_file()


# --- grouping --------------------------------------------------------------------------
def test_group_by_column_fits_each_truck_jointly(tmp_path, client):
    logs = tmp_path / "logs"
    logs.mkdir()
    for i, truck in enumerate(["T1", "T2", "T1", "T2"]):
        _drive(logs / f"drive{i}.csv", seed=20 + i, duration=20.0, truck_id=truck)
    mixed, _ = synthesize(DriveSpec(model=MODEL, gear=1, duration=5.0, seed=30))
    mixed["truck_id"] = np.where(np.arange(len(mixed)) < 20, "T1", "T2")
    write_log(logs / "mixed.csv", mixed)
    res = run_batch([str(logs)], Settings(model=MODEL, gear=1), tmp_path / "out",
                    group_by="truck_id", client=client)
    df = res.summary.set_index("file")
    assert res.fits_run == 2 and res.n_ok == 4 and res.n_failed == 1
    assert sorted(p.name for p in (tmp_path / "out").glob("*.yaml")) == ["T1.yaml", "T2.yaml"]
    assert "not constant" in df.loc[str(logs / "mixed.csv"), "error"]
    assert "row 21" in df.loc[str(logs / "mixed.csv"), "error"]
    t1 = df[df["group"] == "T1"]
    assert len(t1) == 2 and t1["k"].nunique() == 1 and t1["load"].nunique() == 2
    doc = yaml.safe_load((tmp_path / "out" / "T1.yaml").read_text())
    assert len(doc["trials"]) == 2 and doc["batch"]["group"] == "T1"
    st = fleet_statistics(res.summary)
    assert int(st.table.set_index("parameter").loc["k", "n"]) == 2   # one value per fit


def test_group_by_regex_and_inputs(tmp_path):
    assert GroupBy.parse("truck_id").kind == "column"
    gb = GroupBy.parse(r"^(truck\d+)_")
    assert gb.kind == "regex" and gb.key("fleet/truck12_2024-01-01.csv") == "truck12"
    with pytest.raises(InputError, match="does not match"):
        gb.key("fleet/other.csv")
    with pytest.raises(InputError, match="exactly one group"):
        GroupBy.parse(r"(a)(b)")
    (tmp_path / "x.csv").write_text("time\n0\n")
    (tmp_path / "y.parquet").write_text("")
    (tmp_path / "readme.txt").write_text("")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "summary.csv").write_text("file\n")
    paths, notes = expand_inputs([str(tmp_path), str(tmp_path / "*.csv"),
                                  str(tmp_path / "none*.csv"), str(tmp_path / "out/*.csv")],
                                 exclude=tmp_path / "out")
    assert [Path(p).name for p in paths] == ["x.csv", "y.parquet"]
    assert any("matches no file" in n for n in notes)
    with pytest.raises(InputError, match="no log files"):
        expand_inputs([str(tmp_path / "none*.csv")])
    plan = plan_batch([str(tmp_path / "x.csv"), str(tmp_path / "sub" / "x.csv")],
                      Settings(), tmp_path / "out")
    names = [Path(t.params_file).name for t in plan.tasks]
    assert len(set(names)) == 2 and all(n.startswith("x") for n in names)


def test_settings_hash_and_robust_rule(tmp_path):
    s = Settings(model=MODEL, gear=1)
    assert settings_hash(s) == settings_hash(Settings(model=MODEL, gear=1))
    assert settings_hash(s) != settings_hash(Settings(model=MODEL, gear=1, split=0.6))
    assert settings_hash(s) == settings_hash(Settings(model=MODEL, gear=1,
                                                      vehicle="scania_144l530"))
    cfg = tmp_path / "truck.yaml"
    cfg.write_text("name: a\n")
    h1 = settings_hash(Settings(vehicle=str(cfg)))
    cfg.write_text("name: b\n")
    assert settings_hash(Settings(vehicle=str(cfg))) != h1
    x = np.array([10.0, 10.2, 9.9, 10.1, 9.8, 10.05, 30.0])
    flag, z = robust_outliers(x)
    assert flag.tolist() == [False] * 6 + [True] and z[-1] > 3.5
    mad = np.median(np.abs(x - np.median(x)))
    assert z[-1] == pytest.approx((30.0 - 10.05) / (1.4826 * mad))
    assert not robust_outliers(x, std=np.full(7, 6.0))[0].any()   # inside its own error
    assert robust_outliers(x, std=np.full(7, 1.0))[0][-1]
    assert not robust_outliers(x[[0, 1, 6]])[0].any()                # too few fits
    assert not robust_outliers(np.full(6, 3.0))[0].any()             # fixed parameter


def test_cli_help_and_usage_errors(tmp_path):
    r = CliRunner().invoke(main, ["fit-batch", "--help"])
    assert r.exit_code == 0 and "Examples:" in r.output and "--group-by" in r.output
    r = CliRunner().invoke(main, ["summarize", "--help"])
    assert r.exit_code == 0 and "MAD" in r.output
    r = CliRunner().invoke(main, ["fit-batch", str(tmp_path / "none*.csv")])
    assert r.exit_code == 1 and "no log files" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["summarize", str(tmp_path)])
    assert r.exit_code == 1 and "no summary.parquet" in r.output
    (tmp_path / "a.csv").write_text("time\n0\n")
    r = CliRunner().invoke(main, ["fit-batch", str(tmp_path), "--group-by", "(a)(b)",
                                  "--out-dir", str(tmp_path / "o")])
    assert r.exit_code == 2 and "exactly one group" in r.output
    assert not (tmp_path / "o").exists()


def test_fleet_panel_has_units_error_bars_and_boxes_only_for_large_groups():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.container import ErrorbarContainer

    from driveline_id.batch.fleet import MIN_FOR_OUTLIERS, _fleet_panel, _unit

    rng = np.random.default_rng(0)
    n_big = MIN_FOR_OUTLIERS + 1
    df = pd.DataFrame({
        "k": np.concatenate([[70000.0, 71000.0], 70500 + 300 * rng.standard_normal(n_big)]),
        "k_std": np.concatenate([[400.0, 500.0], np.full(n_big, 350.0)]),
        "label": [f"log{i}" for i in range(2 + n_big)],
        "gear": ["1", "1"] + ["5"] * n_big,
    })
    fig, ax = plt.subplots()
    _fleet_panel(ax, df, df["gear"], ["1", "5"], "k", set())
    bars = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    # every fit carries its std as an error bar of that length
    segs = [s for c in bars for s in c.lines[2][0].get_segments()]
    halves = sorted(round((s[1][1] - s[0][1]) / 2) for s in segs)
    assert halves == sorted(df["k_std"].round().tolist())
    # one box (6 line artists: box, median, whiskers, caps) for the group of n_big fits, a
    # median bar for the pair
    medians = [ln for ln in ax.lines if ln.get_color() == "tab:orange"]
    assert len(medians) == 1 and medians[0].get_ydata()[0] == pytest.approx(70500.0)
    xs = [float(np.mean(ln.get_xdata())) for ln in ax.lines
          if ln.get_color() != "tab:orange" and ln.get_linestyle() != "None"]
    assert xs and all(1.6 < x < 2.4 for x in xs), xs     # box lines only at the second group
    assert _unit("k") == "Nm/rad" and _unit("J_in") == "kg m^2"
    plt.close(fig)


def _exit_on_second(task, settings, sh):
    """A stand-in fit: the worker of trial_01 dies, the others report a plain failure."""
    import os as _os

    from driveline_id.batch import task_failed

    if task.name == "trial_01":
        _os._exit(3)
    return task_failed(task, "not fitted in this test", settings, sh, error_type="InputError")


def test_a_dying_worker_fails_its_log_and_the_batch_finishes(tmp_path, monkeypatch):
    import driveline_id.batch.run as batch_run

    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(3):
        (logs / f"trial_{i:02d}.csv").write_text("time,engine_speed\n0,1\n", encoding="utf-8")
    monkeypatch.setattr(batch_run, "fit_task", _exit_on_second)
    res = run_batch([str(logs)], Settings(model=MODEL, gear=1), tmp_path / "out", jobs=2)
    s = res.summary.set_index("file")
    assert len(s) == 3
    dead = s.loc[str(logs / "trial_01.csv")]
    assert dead["status"] == "failed" and dead["error_type"] == "worker"
    assert "did not finish on its worker" in dead["error"]
    # a lost worker is retried by the next run, a plain failure with the same data is not
    again = run_batch([str(logs)], Settings(model=MODEL, gear=1), tmp_path / "out", jobs=2)
    assert again.fits_run >= 1
    assert str(logs / "trial_01.csv") in set(
        again.summary.loc[~again.summary["cached"].astype(bool), "file"])


#: a stand-in fit's duration [s] in the interrupt test
_STAND_IN_S = 0.3


def _slow_marker(task, settings, sh):
    """A stand-in fit of :data:`_STAND_IN_S` that leaves a marker file when it ends."""
    import time as _time

    from driveline_id.batch import task_failed

    _time.sleep(_STAND_IN_S)
    Path(task.files[0]).with_suffix(".done").write_text("", encoding="utf-8")
    return task_failed(task, "not fitted in this test", settings, sh, error_type="InputError")


def _interrupt_at_first_result(state):
    if state.done >= 1:
        raise KeyboardInterrupt


def test_ctrl_c_ends_a_process_batch_without_running_its_queued_fits(tmp_path, monkeypatch):
    """Before, the pool's own shutdown undid the cancelling of the queued fits, and the
    command ran all of them before it could exit; now the workers stop at once."""
    import time

    import driveline_id.batch.run as batch_run

    logs = tmp_path / "logs"
    logs.mkdir()
    n = 12
    for i in range(n):
        (logs / f"trial_{i:02d}.csv").write_text("time,engine_speed\n0,1\n", encoding="utf-8")
    monkeypatch.setattr(batch_run, "fit_task", _slow_marker)
    with pytest.raises(KeyboardInterrupt):
        run_batch([str(logs)], Settings(model=MODEL, gear=1), tmp_path / "out", jobs=2,
                  progress=_interrupt_at_first_result)
    # long enough for two workers to have run every fit had they gone on
    time.sleep(_STAND_IN_S * (n / 2 + 2))
    done = sorted(logs.glob("*.done"))
    assert 1 <= len(done) <= 4, [p.name for p in done]
    assert not list((tmp_path / "out").glob("*.yaml"))
