"""Log ingestion: formats, column maps and units, gap bridging, every bad-input class."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pandas as pd
import pytest
from logtools import BAD_CASES, make_log_frame, write_bad_log, write_log, write_text

from driveline_id.errors import ConfigError, InputError
from driveline_id.logs import Log, read_column_map, read_log
from driveline_id.vehicle import ColumnSpec

RPM = 2 * math.pi / 60


@pytest.fixture
def frame() -> pd.DataFrame:
    return make_log_frame(duration=30.0, seed=1)


def test_reads_csv_in_si_units(tmp_path, frame):
    path = write_log(tmp_path / "trial.csv", frame)
    log = read_log(path)
    assert isinstance(log, Log)
    assert log.path == str(path)
    assert log.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert log.gear == 1
    assert log.warnings == []
    assert log.time.dtype == np.float64
    assert np.all(np.diff(log.time) > 0)
    for sig in ("time", "engine_speed", "transmission_speed", "wheel_speed",
                "engine_torque", "friction_torque"):
        np.testing.assert_allclose(getattr(log, sig), frame[sig].to_numpy(), rtol=1e-12)
    np.testing.assert_allclose(log.u, frame.engine_torque - frame.friction_torque)
    assert log.duration == pytest.approx(frame.time.iloc[-1] - frame.time.iloc[0])


def test_parquet_and_csv_give_identical_logs(tmp_path, frame):
    a = read_log(write_log(tmp_path / "trial.csv", frame))
    b = read_log(write_log(tmp_path / "trial.parquet", frame))
    for sig in ("time", "engine_speed", "transmission_speed", "wheel_speed",
                "engine_torque", "friction_torque"):
        np.testing.assert_array_equal(getattr(a, sig), getattr(b, sig))
    assert a.gear == b.gear and a.warnings == b.warnings


def test_column_map_with_rpm_knm_and_ms(tmp_path, frame):
    other = pd.DataFrame({
        "t_ms": frame.time * 1000.0,
        "n_eng": frame.engine_speed / RPM,
        "n_trans": frame.transmission_speed / RPM,
        "w": frame.wheel_speed,
        "M_eng": frame.engine_torque / 1000.0,
        "M_fr": frame.friction_torque,
        "Gang": 1,
        "unrelated": "x",
    })
    path = write_log(tmp_path / "other.csv", other)
    cmap = write_text(tmp_path / "columns.yaml", (
        "time: {column: t_ms, unit: ms}\n"
        "engine_speed: {column: n_eng, unit: rpm}\n"
        "transmission_speed: {column: n_trans, unit: rpm}\n"
        "wheel_speed: w\n"
        "engine_torque: {column: M_eng, unit: kNm}\n"
        "friction_torque: {column: M_fr, unit: Nm}\n"
        "gear: Gang\n"
    ))
    columns = read_column_map(cmap)
    assert columns["engine_speed"] == ColumnSpec("n_eng", "rpm")
    log = read_log(path, columns=columns)
    ref = read_log(write_log(tmp_path / "ref.csv", frame))
    for sig in ("time", "engine_speed", "transmission_speed", "wheel_speed",
                "engine_torque", "friction_torque"):
        np.testing.assert_allclose(getattr(log, sig), getattr(ref, sig), rtol=1e-12)


def test_column_map_under_columns_key_and_as_dict(tmp_path, frame):
    df = frame.rename(columns={"engine_speed": "n"})
    df["n"] = df["n"] / RPM
    path = write_log(tmp_path / "a.csv", df)
    f = write_text(tmp_path / "c.yaml", "columns:\n  engine_speed: {column: n, unit: rpm}\n")
    a = read_log(path, columns=read_column_map(f))
    b = read_log(path, columns={"engine_speed": ColumnSpec("n", "rpm")})
    c = read_log(path, columns={"engine_speed": {"column": "n", "unit": "rpm"}})
    np.testing.assert_allclose(a.engine_speed, frame.engine_speed, rtol=1e-12)
    np.testing.assert_array_equal(a.engine_speed, b.engine_speed)
    np.testing.assert_array_equal(a.engine_speed, c.engine_speed)


@pytest.mark.parametrize("text, part", [
    ("engine_speed: {column: n, unit: rps}\n", "unit 'rps'"),
    ("motor_speed: n\n", "unknown signal"),
    ("[1, 2\n", "not valid YAML"),
])
def test_bad_column_map(tmp_path, text, part):
    f = write_text(tmp_path / "c.yaml", text)
    with pytest.raises(ConfigError, match=part) as exc:
        read_column_map(f)
    assert "c.yaml" in str(exc.value)


def test_missing_column_map_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        read_column_map(tmp_path / "nope.yaml")


def test_short_gaps_are_bridged_with_a_warning(tmp_path, frame):
    df = frame.copy()
    df.loc[[10, 11], "engine_speed"] = np.nan       # rows 11-12
    df.loc[200, "friction_torque"] = np.nan         # row 201
    log = read_log(write_log(tmp_path / "gaps.csv", df))
    t = frame.time.to_numpy()
    x = frame.engine_speed.to_numpy()
    expect = np.interp(t[[10, 11]], t[[9, 12]], x[[9, 12]])
    np.testing.assert_allclose(log.engine_speed[[10, 11]], expect, rtol=1e-12)
    assert len(log.warnings) == 2
    w = log.warnings[0]
    assert "engine_speed" in w and "2 empty cells" in w and "rows 11-12" in w
    assert f"time {t[10]:.3f}-{t[11]:.3f} s" in w
    assert "friction_torque" in log.warnings[1] and "row 201" in log.warnings[1]


def test_gap_limit_in_rows_and_seconds(tmp_path, frame):
    df = frame.copy()
    df.loc[20:22, "wheel_speed"] = np.nan           # 3 rows: bridged
    assert read_log(write_log(tmp_path / "three.csv", df)).warnings
    df.loc[23, "wheel_speed"] = np.nan              # 4 rows: refused
    with pytest.raises(InputError, match="4 consecutive empty cells"):
        read_log(write_log(tmp_path / "four.csv", df))
    slow = make_log_frame(duration=30.0, dt_range=(0.2, 0.2))
    slow.loc[10, "wheel_speed"] = np.nan            # 1 row, 0.4 s unknown: bridged
    assert read_log(write_log(tmp_path / "slow1.csv", slow)).warnings
    slow.loc[11, "wheel_speed"] = np.nan            # 2 rows, 0.6 s unknown: refused
    with pytest.raises(InputError, match=r"0\.60 s"):
        read_log(write_log(tmp_path / "slow2.csv", slow))


@pytest.mark.parametrize("case", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_input_message_names_file_column_and_row(tmp_path, case):
    path = write_bad_log(tmp_path / f"bad_{case[0]}.csv", case)
    with pytest.raises(InputError) as exc:
        read_log(path)
    msg = str(exc.value)
    assert str(path) in msg
    for part in case[2]:
        assert part in msg, f"{part!r} not in {msg!r}"
    assert "\n" not in msg


def test_bad_input_in_parquet_names_row(tmp_path, frame):
    df = frame.copy()
    df.loc[30, "time"] = df.loc[29, "time"]
    path = write_log(tmp_path / "dup.parquet", df)
    with pytest.raises(InputError, match="row 31") as exc:
        read_log(path)
    assert "file line" not in str(exc.value)  # a Parquet file has no lines


def test_gear_option_overrides_the_column(tmp_path, frame):
    df = frame.copy()
    df.loc[60:, "gear"] = 2
    log = read_log(write_log(tmp_path / "g.csv", df), gear=3)
    assert log.gear == 3
    no_col = write_log(tmp_path / "nog.csv", frame.drop(columns=["gear"]))
    assert read_log(no_col, gear=1).gear == 1
    with pytest.raises(InputError, match="gear 20 .from --gear. does not exist"):
        read_log(no_col, gear=20)


def test_rpm_hint_for_a_spike_is_not_a_unit_claim(tmp_path, frame):
    df = frame.copy()
    df.loc[50, "engine_speed"] = 460.0
    with pytest.raises(InputError, match="spikes") as exc:
        read_log(write_log(tmp_path / "spike.csv", df))
    assert "row 51" in str(exc.value)


def test_knm_declared_but_nm_logged(tmp_path, frame):
    path = write_log(tmp_path / "nm.csv", frame)
    with pytest.raises(InputError, match="probably in Nm"):
        read_log(path, columns={"engine_torque": ColumnSpec("engine_torque", "kNm")})


def test_milliseconds_declared_as_seconds(tmp_path, frame):
    df = frame.copy()
    df["time"] = df["time"] * 1000.0
    with pytest.raises(InputError, match="look like milliseconds") as exc:
        read_log(write_log(tmp_path / "ms.csv", df))
    assert "unit: ms" in str(exc.value)


def test_extra_columns_semicolons_and_blank_trailing_lines(tmp_path, frame):
    df = frame.copy()
    df.insert(2, "comment", "ok")
    df["fuel"] = 1.0
    text = df.to_csv(index=False, sep=";") + "\n\n"
    log = read_log(write_text(tmp_path / "semi.csv", text))
    np.testing.assert_allclose(log.wheel_speed, frame.wheel_speed, rtol=1e-12)
    assert len(log) == len(frame)


def test_decimal_comma_hint(tmp_path, frame):
    text = frame.to_csv(index=False, sep=";", decimal=",")
    with pytest.raises(InputError, match="decimal comma"):
        read_log(write_text(tmp_path / "comma.csv", text))


def test_file_problems(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_log(tmp_path / "missing.csv")
    with pytest.raises(InputError, match="not a Parquet file"):
        read_log(write_text(tmp_path / "fake.parquet", "time\n1\n"))
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputError, match="not a text file"):
        read_log(binary)
    with pytest.raises(InputError, match="is a directory"):
        read_log(tmp_path)


def test_select(tmp_path, frame):
    log = read_log(write_log(tmp_path / "t.csv", frame))
    part = log.select(5.0, 10.0)
    assert part.time[0] >= 5.0 and part.time[-1] <= 10.0
    assert len(part) == int(((log.time >= 5) & (log.time <= 10)).sum())
    np.testing.assert_array_equal(part.u, log.u[(log.time >= 5) & (log.time <= 10)])
    assert part.gear == log.gear and part.sha256 == log.sha256
    with pytest.raises(InputError, match="no rows"):
        log.select(100.0, 200.0)


def test_an_hour_at_20_hz_loads(tmp_path):
    df = make_log_frame(duration=3600.0, dt_range=(0.045, 0.055))
    path = write_log(tmp_path / "hour.csv", df)
    log = read_log(path)
    assert len(log) == len(df) > 60000
    np.testing.assert_allclose(log.time, df["time"].to_numpy(), rtol=0, atol=1e-9)


def _signals(log: Log) -> dict[str, np.ndarray]:
    return {s: getattr(log, s) for s in ("time", "engine_speed", "transmission_speed",
                                         "wheel_speed", "engine_torque", "friction_torque")}


@pytest.mark.parametrize("variant", ["text column", "quoted cell", "blank line",
                                     "empty cell", "mac line ends", "semicolons",
                                     "trailing blank lines", "windows line ends",
                                     "byte order mark"])
def test_plain_csv_reads_as_pandas_does(tmp_path, frame, variant):
    """A CSV of plain numbers is read without pandas; any other CSV (text, quotes, blank
    lines, empty cells, \\r line ends) by pandas: the same cells give the same signals
    bit for bit, and the other log really takes the other route."""
    from driveline_id.log_table import PlainColumns, _open_table, _read_frame

    plain = write_log(tmp_path / "plain.csv", frame)
    text = plain.read_text()
    lines = text.splitlines()
    if variant == "text column":
        other = write_log(tmp_path / "other.csv", frame.assign(comment="dry road"))
    elif variant == "quoted cell":
        lines[5] = lines[5].replace(",", ',"', 1).replace(",", '",', 2).replace('",', ",", 1)
        other = write_text(tmp_path / "other.csv", "\n".join(lines) + "\n")
    elif variant == "blank line":
        lines.insert(200, "")
        other = write_text(tmp_path / "other.csv", "\n".join(lines) + "\n")
    elif variant == "trailing blank lines":
        other = write_text(tmp_path / "other.csv", text + "\n \n\n")
    elif variant == "empty cell":
        cells = lines[300].split(",")
        cells[1] = ""
        lines[300] = ",".join(cells)
        other = write_text(tmp_path / "other.csv", "\n".join(lines) + "\n")
    elif variant == "mac line ends":
        other = write_text(tmp_path / "other.csv", "\r".join(lines) + "\r")
    elif variant == "windows line ends":
        other = write_text(tmp_path / "other.csv", "\r\n".join(lines) + "\r\n")
    elif variant == "byte order mark":
        other = write_text(tmp_path / "other.csv", "\ufeff" + text)
    else:
        other = write_text(tmp_path / "other.csv", text.replace(",", ";"))
    # the delimiter, line ends, a byte order mark and blank lines after the data do not
    # make a log less plain
    still_plain = variant in ("semicolons", "trailing blank lines", "windows line ends",
                              "byte order mark")
    for path, kind in ((plain, PlainColumns),
                       (other, PlainColumns if still_plain else pd.DataFrame)):
        is_csv, header, sep = _open_table(path, str(path))
        assert isinstance(_read_frame(path, str(path), is_csv, header, sep, header[:2]), kind)
    a = read_log(plain)
    if variant == "blank line":
        with pytest.raises(InputError, match="row 200"):
            read_log(other)
        return
    b = read_log(other)
    for sig, values in _signals(a).items():
        if variant == "empty cell" and sig == "engine_speed":
            assert b.engine_speed[299] == pytest.approx(np.interp(        # bridged
                a.time[299], a.time[[298, 300]], a.engine_speed[[298, 300]]), rel=1e-12)
            values = np.delete(values, 299)
            np.testing.assert_array_equal(np.delete(b.engine_speed, 299), values)
            continue
        np.testing.assert_array_equal(getattr(b, sig), values, err_msg=sig)


def test_fit_of_a_plain_csv_never_imports_pandas(tmp_path):
    """`drvid fit` on a CSV log of numbers reads, fits and writes without importing pandas
    (its import takes longer than the whole fit of a 60 s log)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "trial.csv"
    shutil.copy(Path(__file__).resolve().parents[1] / "data" / "trial1.csv", path)
    code = ("import sys; from cli.main import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n    assert not e.code, e\n"
            "print('pandas' in sys.modules, 'pyarrow' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, "fit", str(path), "-q",
                          "--out", str(tmp_path / "p.yaml")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["False", "False"]
    assert (tmp_path / "p.yaml").is_file()


def test_parquet_of_numbers_reads_without_pandas_as_pandas_does(tmp_path, frame):
    """A Parquet log of float and integer columns (nulls included) is read by pyarrow
    alone; one with a text column in use by pandas; the signals are the same."""
    from driveline_id.log_table import PlainColumns, _open_table, _read_frame

    holes = frame.copy()
    holes.loc[100, "engine_speed"] = np.nan       # a null, bridged
    holes["gear"] = holes["gear"].astype("int32")
    texts = holes.assign(time=holes["time"].map(repr))
    routes = {}
    for tag, df in (("numbers", holes), ("text", texts)):
        path = write_log(tmp_path / f"{tag}.parquet", df)
        is_csv, header, _ = _open_table(path, str(path))
        routes[tag] = type(_read_frame(path, str(path), is_csv, header, "", header))
        routes[tag + " log"] = read_log(path)
    assert routes["numbers"] is PlainColumns and routes["text"] is pd.DataFrame
    a, b = routes["numbers log"], routes["text log"]
    assert a.gear == b.gear == 1
    for sig, values in _signals(a).items():
        np.testing.assert_array_equal(getattr(b, sig), values, err_msg=sig)
    assert np.isfinite(a.engine_speed).all()


def test_arrow_columns_become_floats_with_nan_for_nulls():
    """Sliced and several chunks, nulls, signed, unsigned and float types: the values of
    pyarrow's own conversion."""
    import pyarrow as pa

    from driveline_id.log_table import _chunked_values

    columns = [
        pa.chunked_array([pa.array([1, None, 3, 4], pa.int64()).slice(1),
                          pa.array([None, None], pa.int64()), pa.array([7], pa.int64())]),
        pa.chunked_array([pa.array([1.5, 2.5, None, 1.0], pa.float32())]),
        pa.chunked_array([pa.array([5, 6, 70000], pa.uint32()).slice(1, 2)]),
        pa.chunked_array([pa.array([-5, None, 8, 9], pa.int8()).slice(1)]),
    ]
    for col in columns:
        want = np.array([np.nan if v is None else v for v in col.to_pylist()], dtype=float)
        got = _chunked_values(col)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)
