"""Recordings whose signals keep their own clocks: MDF4 (decoded, raw J1939, DBC), long tables."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id import j1939
from driveline_id.can_recording import record_j1939, write_can_mf4, write_channels_mf4
from driveline_id.errors import InputError
from driveline_id.logs import RecordingOptions, read_log
from driveline_id.params import entry_value
from driveline_id.pipeline import Settings, run_fit
from driveline_id.synthetic import DriveSpec, synthesize, write_log, write_truth

CONFIG = os.path.join(os.path.dirname(__file__), "..", "configs", "scania_144l530.yaml")
SPEC = DriveSpec(model="model1", gear=1, duration=60.0, seed=61)


@pytest.fixture(scope="module")
def j1939_drive(tmp_path_factory):
    d = tmp_path_factory.mktemp("j1939")
    frames, truth = record_j1939(SPEC)
    path = d / "drive.mf4"
    write_can_mf4(path, frames)
    write_truth(d / "drive.truth.yaml", truth)
    return str(path), frames, truth


def _fit_j1939(path, out):
    """``drvid fit PATH --j1939 --model model1``; the params file written."""
    r = CliRunner().invoke(main, ["fit", str(path), "--j1939", "--model", "model1", "--quiet",
                                  "--out", str(out)])
    assert r.exit_code == 0, r.output
    return yaml.safe_load(out.read_text())


def _fit(paths, **kw):
    res, _, _, _ = run_fit(list(paths), Settings(model="model1", **kw), None)
    return res


def test_simulated_j1939_recording_fits_k_and_j2_within_5_percent(j1939_drive, tmp_path):
    path, _, truth = j1939_drive
    out = tmp_path / "p.yaml"
    doc = _fit_j1939(path, out)
    true = truth["parameters"]
    for name in ("k", "J2"):
        assert doc["parameters"][name]["value"] == pytest.approx(true[name]["value"], rel=0.05)
    assert doc["data"]["j1939"] is True
    # validate decodes the recording the same way, from the params file
    r = CliRunner().invoke(main, ["validate", str(out), "--out", str(tmp_path / "v.yaml"),
                                  "--no-plots"])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("seed", [62, 63])
def test_a_recording_without_transmission_speed_recovers_k_and_j2(tmp_path, seed):
    """Many trucks send no ETC1: the fit uses the engine and wheel speeds, (3.2) without its
    transmission term; the transmission sensor's lag and cogs are held and said so."""
    frames, truth = record_j1939(DriveSpec(model="model1", gear=1, duration=60.0, seed=seed))
    path = tmp_path / "no_etc1.mf4"
    write_can_mf4(path, [f for f in frames if j1939.split_id(f[1])[0] != 61442])
    out = tmp_path / "p.yaml"
    r = CliRunner().invoke(main, ["fit", str(path), "--j1939", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "no transmission speed in the recording" in r.output
    assert "alpha held at 0.1, cogs_transmission held at 40" in r.output
    assert "transmission speed sensor: not in the log" in r.output
    doc = yaml.safe_load(out.read_text())
    for name in ("k", "J2"):
        assert doc["parameters"][name]["value"] == \
            pytest.approx(truth["parameters"][name]["value"], rel=0.05)
    assert doc["parameters"]["alpha"]["fixed"] is True
    assert doc["data"]["speeds_used"] == [["engine_speed", "wheel_speed"]]
    r = CliRunner().invoke(main, ["validate", str(out), "--out", str(tmp_path / "v.yaml"),
                                  "--no-plots"])
    assert r.exit_code == 0, r.output
    v = yaml.safe_load((tmp_path / "v.yaml").read_text())
    text = yaml.safe_dump(v)
    assert "n/a" in text
    if seed == 62:
        # diagnose works on the speeds the log has
        r = CliRunner().invoke(main, ["diagnose", str(out), "--effects", "drive_shaft_backlash",
                                      "--max-steps", "1", "--no-plots", "--quiet",
                                      "--out", str(tmp_path / "d.yaml"),
                                      "--out-params", str(tmp_path / "dp.yaml")])
        assert r.exit_code == 0, r.output
        d = yaml.safe_load((tmp_path / "d.yaml").read_text())
        assert d["findings"] == []


def test_each_j1939_signal_keeps_its_own_clock(j1939_drive):
    path, frames, _ = j1939_drive
    log = read_log(path, recording=RecordingOptions(j1939=True))
    assert log.own_clocks and log.gear == 1
    n = {s: int(np.isfinite(getattr(log, s)).sum())
         for s in ("engine_speed", "transmission_speed", "wheel_speed")}
    # ETC1 every 10 ms, EEC1 every 20 ms, CCVS1 every 100 ms over about 60 s
    assert 5800 < n["transmission_speed"] < 6100
    assert 2900 < n["engine_speed"] < 3050
    assert 580 < n["wheel_speed"] < 610
    assert "SA 0x17" in log.sources["wheel_speed"] and "SPN 84" in log.sources["wheel_speed"]
    assert any("reference torque 2400 Nm from EC1" in x for x in log.notes)
    # percent torques in Nm: eighths of a per cent (3 Nm) of 2400 Nm, at EEC1's instants
    # (those of the engine speed), interpolated between them
    tq = log.engine_torque[np.isfinite(log.engine_speed)]
    assert np.allclose(tq / 3.0, np.round(tq / 3.0), atol=1e-9)
    assert not np.allclose(log.engine_torque / 3.0, np.round(log.engine_torque / 3.0))


def test_long_table_gives_the_same_fit_as_the_wide_log(tmp_path):
    df, _ = synthesize(DriveSpec(model="model1", gear=1, duration=40.0, seed=62))
    wide = tmp_path / "wide.csv"
    write_log(wide, df)
    rows = [pd.DataFrame({"time": df.time, "signal": c, "value": df[c]})
            for c in ("engine_speed", "transmission_speed", "wheel_speed", "engine_torque",
                      "friction_torque", "gear")]
    long = tmp_path / "long.parquet"
    pd.concat(rows).to_parquet(long, index=False)
    a, b = _fit([wide]), _fit([long])
    for name in ("J1", "J2", "k", "c"):
        assert b.theta[name] == pytest.approx(a.theta[name], rel=1e-6)


def test_a_long_table_without_the_signals_names_what_it_has(tmp_path):
    p = tmp_path / "long.csv"
    p.write_text("time,signal,value\n0,n_eng,1\n0.1,n_eng,2\n0.2,M_eng,5\n")
    r = CliRunner().invoke(main, ["fit", str(p), "--out", str(tmp_path / "p.yaml")])
    assert r.exit_code == 1 and "no engine speed" in r.output
    assert "signals not used: M_eng, n_eng" in r.output and "Traceback" not in r.output
    # signals named by numbers (CAN ids): still names, not a table of numbers
    p.write_text("time,signal,value\n0,190,1\n0.1,190,2\n0.2,513,5\n")
    r = CliRunner().invoke(main, ["fit", str(p), "--out", str(tmp_path / "p.yaml")])
    assert r.exit_code == 1 and "no engine speed" in r.output
    assert "signals not used: 190, 513" in r.output and "Traceback" not in r.output
    p.write_text("time,signal,value\n0,engine_speed,fast\n")
    r = CliRunner().invoke(main, ["fit", str(p), "--out", str(tmp_path / "p.yaml")])
    assert r.exit_code == 1 and "column 'value', row 1" in r.output and "'fast'" in r.output
    assert not (tmp_path / "p.yaml").exists()


def test_decoded_mdf4_channels_are_read_by_the_column_map(tmp_path):
    df, _ = synthesize(DriveSpec(model="model1", gear=3, duration=20.0, seed=63))
    rpm = 60.0 / (2.0 * np.pi)
    t = df.time.to_numpy()
    chans = {"EngSpd": (t, df.engine_speed * rpm, "rpm"),
             "OutShaftSpd": (t[::2], df.transmission_speed[::2] * rpm, "rpm"),
             "WhlSpd": (t + 0.003, df.wheel_speed, "rad/s"),
             "EngTq": (t, df.engine_torque, "Nm"), "FricTq": (t, df.friction_torque, "Nm"),
             "Gear": (t, df.gear.astype(float), "")}
    path = tmp_path / "bench.mf4"
    write_channels_mf4(path, chans)
    cmap = tmp_path / "cols.yaml"
    cmap.write_text(yaml.safe_dump({
        "engine_speed": {"column": "EngSpd", "unit": "rpm"},
        "transmission_speed": {"column": "OutShaftSpd", "unit": "rpm"},
        "wheel_speed": {"column": "WhlSpd", "unit": "rad/s"},
        "engine_torque": {"column": "EngTq", "unit": "Nm"},
        "friction_torque": {"column": "FricTq", "unit": "Nm"},
        "gear": {"column": "Gear"}}))
    from driveline_id.logs import read_column_map

    log = read_log(path, columns=read_column_map(cmap))
    assert log.own_clocks and log.gear == 3
    ok = np.isfinite(log.engine_speed)
    k = np.searchsorted(t, log.time[ok])
    assert np.allclose(t[k], log.time[ok]) and ok.sum() > 240
    assert log.engine_speed[ok] == pytest.approx(df.engine_speed.to_numpy()[k], abs=1e-9)
    assert np.isfinite(log.transmission_speed).sum() == pytest.approx(len(df) / 2, abs=1)
    # a channel name the recording lacks: named, with the close matches
    cmap.write_text(cmap.read_text().replace("OutShaftSpd", "OutShaftSpeed"))
    with pytest.raises(InputError, match=r"no channel 'OutShaftSpeed'.*similar: OutShaftSpd"):
        read_log(path, columns=read_column_map(cmap))


DBC = """VERSION ""

NS_ :

BS_:

BU_: ENG TRN BDY

BO_ 2364540158 EEC1: 8 ENG
 SG_ EngSpeed : 24|16@1+ (0.125,0) [0|8031.875] "rpm" Vector__XXX
 SG_ EngTorqueNm : 16|8@1+ (24,-3000) [-3000|3000] "Nm" Vector__XXX

BO_ 2566840318 EEC3: 8 ENG
 SG_ FrictionNm : 0|8@1+ (24,-3000) [-3000|3000] "Nm" Vector__XXX

BO_ 2364539646 ETC1: 8 TRN
 SG_ OutputShaftSpeed : 8|16@1+ (0.125,0) [0|8031.875] "rpm" Vector__XXX

BO_ 2566844926 CCVS1: 8 BDY
 SG_ WheelSpeedRad : 8|16@1+ (0.00208667,0) [0|100] "rad/s" Vector__XXX

BO_ 2565867006 ETC2: 8 TRN
 SG_ CurrentGear : 24|8@1+ (1,-125) [-125|125] "" Vector__XXX
"""


def test_a_dbc_decodes_the_raw_frames_like_the_j1939_profile(j1939_drive, tmp_path):
    path, _, _ = j1939_drive
    dbc = tmp_path / "truck.dbc"
    dbc.write_text(DBC)
    cmap = tmp_path / "cols.yaml"
    spec = {"engine_speed": {"column": "EngSpeed", "unit": "rpm"},
            "transmission_speed": {"column": "OutputShaftSpeed", "unit": "rpm"},
            "wheel_speed": {"column": "WheelSpeedRad", "unit": "rad/s"},
            "engine_torque": {"column": "EngTorqueNm", "unit": "Nm"},
            "friction_torque": {"column": "FrictionNm", "unit": "Nm"},
            "gear": {"column": "CurrentGear"}}
    cmap.write_text(yaml.safe_dump(spec))
    from driveline_id.logs import read_column_map

    a = read_log(path, columns=read_column_map(cmap), recording=RecordingOptions(dbc=str(dbc)))
    b = read_log(path, recording=RecordingOptions(j1939=True))
    assert a.gear == b.gear == 1
    for s in ("engine_speed", "transmission_speed"):
        x, y = getattr(a, s), getattr(b, s)
        ok = np.isfinite(x) & np.isfinite(y)
        assert ok.sum() > 1000 and np.allclose(x[ok], y[ok], rtol=1e-12)
    # the wheel speed: 1/256 km/h per bit and r_w = 0.52 m in the DBC's factor (5 digits)
    ok = np.isfinite(a.wheel_speed) & np.isfinite(b.wheel_speed)
    assert np.allclose(a.wheel_speed[ok], b.wheel_speed[ok], rtol=1e-4)
    # a DBC without a signal the column map names: one message naming it, exit 1
    dbc.write_text(DBC.replace("SG_ FrictionNm", "SG_ FrictionTq"))
    r = CliRunner().invoke(main, ["fit", path, "--dbc", str(dbc), "--columns", str(cmap),
                                  "--out", str(tmp_path / "p.yaml")])
    assert r.exit_code == 1 and "defines no signal 'FrictionNm'" in r.output
    assert "similar: FrictionTq" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "p.yaml").exists()


def test_bad_recordings_get_one_message_exit_1_and_no_output(j1939_drive, tmp_path):
    path, frames, _ = j1939_drive
    run = CliRunner()
    out = tmp_path / "p.yaml"

    def fails(args, *words):
        r = run.invoke(main, [*args, "--out", str(out)])
        assert r.exit_code == 1, r.output
        for w in words:
            assert w in r.output, r.output
        assert "Traceback" not in r.output and not out.exists()
        assert [f for f in os.listdir(tmp_path) if f.startswith(".")] == []

    # a corrupt MDF4: the logger died while writing
    data = open(path, "rb").read()
    bad = tmp_path / "cut.mf4"
    bad.write_bytes(data[: len(data) // 3])
    fails(["fit", str(bad), "--j1939"], "not a readable MDF4 file")
    bad.write_bytes(b"MDF     4.10    " + b"\x00" * 100)
    fails(["fit", str(bad), "--j1939"], "not a readable MDF4 file")
    # raw frames without a way to decode them
    fails(["fit", path], "raw CAN frames", "--j1939", "--dbc")
    # no EC1 and no reference torque in the config
    no_ref = [f for f in frames if j1939.split_id(f[1])[0] not in (j1939.PGN_TP_CM,
                                                                     j1939.PGN_TP_DT)]
    p2 = tmp_path / "noref.mf4"
    write_can_mf4(p2, no_ref)
    fails(["fit", str(p2), "--j1939"], "no engine reference torque", "engine: {reference_torque")
    # ... which the config can state
    veh = yaml.safe_load(open(CONFIG))
    veh["engine"] = {"reference_torque": 2400.0}
    vfile = tmp_path / "truck.yaml"
    vfile.write_text(yaml.safe_dump(veh))
    r = run.invoke(main, ["fit", str(p2), "--j1939", "--vehicle", str(vfile), "--quiet",
                          "--model", "model1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    out.unlink()
    # a recording whose transmission speed stops for 3 s
    gap = [f for f in frames if not (j1939.split_id(f[1])[0] == 61442 and 20.0 < f[0] < 23.0)]
    p3 = tmp_path / "gap.mf4"
    write_can_mf4(p3, gap)
    fails(["fit", str(p3), "--j1939"], "transmission speed", "no value from time 19.9")
    # no usable signal at all: a recording of other messages
    other = [(f[0], j1939.make_id(65262, 0), f[2]) for f in frames[:500]]
    p4 = tmp_path / "other.mf4"
    write_can_mf4(p4, other)
    fails(["fit", str(p4), "--j1939"], "none of the J1939 messages drvid reads")
    # a recording without engine speed cannot be fitted (without transmission speed it can)
    no_eec1 = [f for f in frames if j1939.split_id(f[1])[0] != 61444]
    p5 = tmp_path / "no_eec1.mf4"
    write_can_mf4(p5, no_eec1)
    fails(["fit", str(p5), "--j1939"], "no engine speed, engine torque signal")


# --------------------------------------------------------------------------------------
# whole drives
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def whole_drive(tmp_path_factory):
    from driveline_id.can_recording import record_whole_drive

    d = tmp_path_factory.mktemp("whole")
    frames, truth = record_whole_drive(seed=5, stretch=30.0)
    path = d / "drive.mf4"
    write_can_mf4(path, frames)
    return str(path), frames, truth


def test_segments_match_the_shift_times_and_say_why_the_rest_is_dropped(whole_drive, tmp_path):
    path, _, truth = whole_drive
    out = tmp_path / "seg.yaml"
    r = CliRunner().invoke(main, ["segments", path, "--j1939", "--out", str(out),
                                  "--plot", str(tmp_path / "seg.png")])
    assert r.exit_code == 0, r.output
    segs = yaml.safe_load(out.read_text())["segments"]
    usable = [s for s in segs if s["usable"]]
    assert [s["gear"] for s in usable] == [s["gear"] for s in truth["segments"]] == \
        [2, 3, 4, 5, 6, 5]
    for s, t in zip(usable, truth["segments"], strict=True):
        assert abs(s["start"] - t["start"]) <= 0.5 and abs(s["end"] - t["end"]) <= 0.5
    reasons = {s["reason"] for s in segs if not s["usable"]}
    assert {"braking", "no gear engaged (neutral or shifting)"} <= reasons   # idle: braked
    assert any("clutch open or slipping" in x for x in reasons)      # the launch
    assert (tmp_path / "seg.png").stat().st_size > 10000


def test_a_whole_drive_is_fitted_with_one_command(whole_drive, tmp_path):
    """Gears 2-6, five shifts, idle: k and J2 within 5 %, each gear's lumped J1 within
    10 % of the truth; the same drive as a long table gives the same parameters."""
    path, frames, truth = whole_drive
    out = tmp_path / "p.yaml"
    doc = _fit_j1939(path, out)
    phys = truth["segments"][0]["parameters"]
    for name in ("k", "J2"):
        assert doc["parameters"][name]["value"] == pytest.approx(phys[name], rel=0.05)
    assert len(doc["trials"]) == 6 and len(doc["data"]["segments"]) == 6
    for tr, seg in zip(doc["trials"], truth["segments"], strict=True):
        assert tr["gear"] == seg["gear"]
        assert tr["lumped"]["J1"] == pytest.approx(seg["parameters"]["J1"], rel=0.10)
    # validate re-reads the stretches, each with its own fitted load
    r = CliRunner().invoke(main, ["validate", str(out), "--out", str(tmp_path / "v.yaml"),
                                  "--no-plots"])
    assert r.exit_code == 0, r.output
    # the same drive, decoded, as a long table (time, signal, value)
    log_rows = []
    rec = j1939.decode([f[0] for f in frames], [f[1] for f in frames], [f[2] for f in frames])
    names = {"engine_speed": ("engine_speed", j1939.RPM),
             "transmission_output_shaft_speed": ("transmission_speed", j1939.RPM),
             "wheel_based_vehicle_speed": ("wheel_speed", j1939.KMH / 0.52),
             "transmission_current_gear": ("gear", 1.0),
             "nominal_friction_percent_torque": ("friction_torque", 24.0)}
    for spn, (sig, f) in names.items():
        s = rec.signals[spn]
        log_rows.append(pd.DataFrame({"time": s.time, "signal": sig, "value": s.value * f}))
    tq = rec.signals["actual_engine_percent_torque"]
    frac = rec.signals["actual_engine_percent_torque_fraction"]
    log_rows.append(pd.DataFrame({"time": tq.time, "signal": "engine_torque",
                                  "value": (tq.value + frac.value) * 24.0}))
    long = tmp_path / "drive_long.csv"
    pd.concat(log_rows).sort_values("time", kind="stable").to_csv(long, index=False)
    out2 = tmp_path / "p2.yaml"
    r = CliRunner().invoke(main, ["fit", str(long), "--model", "model1", "--quiet",
                                  "--out", str(out2)])
    assert r.exit_code == 0, r.output
    doc2 = yaml.safe_load(out2.read_text())
    for name in ("J1", "J2", "k", "c"):
        assert entry_value(doc2["parameters"][name]) == \
            pytest.approx(entry_value(doc["parameters"][name]), rel=1e-6)


def test_a_drive_without_a_usable_segment_is_one_clear_error(whole_drive, tmp_path):
    path, frames, _ = whole_drive
    # keep only the idle and the launch: nothing in one gear with the clutch closed
    early = [f for f in frames if f[0] < 11.0]
    p = tmp_path / "idle.mf4"
    write_can_mf4(p, early)
    out = tmp_path / "p.yaml"
    r = CliRunner().invoke(main, ["fit", str(p), "--j1939", "--out", str(out)])
    assert r.exit_code == 1 and "no stretch of the drive is usable" in r.output, r.output
    assert "drvid segments" in r.output and not out.exists()


def test_a_recording_without_friction_torque_takes_the_configs_friction_map(tmp_path):
    frames, truth = record_j1939(DriveSpec(model="model1", gear=1, duration=60.0, seed=62))
    path = tmp_path / "no_eec3.mf4"
    write_can_mf4(path, [f for f in frames if j1939.split_id(f[1])[0] != 65247])
    out = tmp_path / "p.yaml"
    r = CliRunner().invoke(main, ["fit", str(path), "--j1939", "--model", "model1",
                                  "--out", str(out)])
    assert r.exit_code == 1 and "no friction torque signal" in r.output
    assert "engine: {friction: [F0, F1]}" in r.output and not out.exists()
    veh = yaml.safe_load(open(CONFIG))
    veh["engine"] = {"friction": [60.0, 0.25]}          # the simulator's friction
    vfile = tmp_path / "truck.yaml"
    vfile.write_text(yaml.safe_dump(veh))
    r = CliRunner().invoke(main, ["fit", str(path), "--j1939", "--model", "model1",
                                  "--vehicle", str(vfile), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "M_fr:m from the vehicle config's friction map, 60 + 0.25 w Nm" in r.output
    doc = yaml.safe_load(out.read_text())
    for name in ("k", "J2"):
        assert doc["parameters"][name]["value"] == \
            pytest.approx(truth["parameters"][name]["value"], rel=0.05)
