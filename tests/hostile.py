"""Hostile inputs for drvid: a seeded generator of cases, a runner and the summary table.

Each :class:`Case` is a ``drvid`` command line run in a fresh folder holding the
files the case writes there: logs made from a short simulated drive and then
damaged (constant torque, a standing vehicle, speeds in rpm, swapped columns, a
field too many, ...), params files with impossible values, devices, FIFOs and
files that are huge, binary or endless, and outputs aimed at the inputs. The
seed picks the gears, the simulated drives and the details of each damage; the
list of cases is the same for every seed.

:func:`run_case` runs a case in-process and checks what the project promises
(README, section Robustness): the exit code, the message (one ``Error:`` line with
the expected content, no traceback), every file that was there before byte for
byte unchanged, no partial output and no temporary file left, and the wall time.
:func:`measure_memory` runs a case in a subprocess and returns its peak RSS.

``python tests/hostile.py [SEED]`` runs every case and prints the summary table of
the README.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import re
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

#: the classes of the cases, in the order of the issue that collected them
CLASSES = {
    "output": "data loss: outputs over inputs, devices, stale temporaries",
    "bounded": "unbounded memory and hangs",
    "nonsense": "minutes on nonsense (gate and watchdog)",
    "silent": "accepted without a word",
    "message": "unclear messages and exit codes",
    "valid": "odd inputs handled well before (kept so)",
}
#: a nonsense log must end within this [s]
MAX_SECONDS = 10.0
#: peak memory allowed on the hostile inputs [bytes]
MAX_RSS = 2 << 30

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_PARAMS = ROOT / "configs" / "thesis_example.params.yaml"
DURATION = 20.0                    # s of the simulated base drives
RPM = 60.0 / (2.0 * np.pi)         # rad/s -> rpm


@dataclass
class Case:
    """One hostile command line and what drvid must do with it.

    Attributes
    ----------
    cls
        Class of :data:`CLASSES`.
    name
        Short name, unique.
    args
        ``drvid`` arguments; relative paths are inside the case's folder.
    setup
        Writes the case's files into the folder.
    exit_code
        Expected exit code.
    message
        Regular expressions the output must match (case-insensitive).
    creates
        Files a successful run writes (any other new file is a failure).
    memory
        Also measured in a subprocess (peak RSS below :data:`MAX_RSS`).
    interrupt_at
        Send SIGINT to the process at this solver iteration.
    removes
        Files of the setup that must be gone afterwards (stale temporaries).
    """

    cls: str
    name: str
    args: list[str]
    setup: Callable[[Path], None]
    exit_code: int
    message: tuple[str, ...] = ()
    creates: tuple[str, ...] = ()
    memory: bool = False
    interrupt_at: int | None = None
    removes: tuple[str, ...] = ()


# --------------------------------------------------------------------------------------
# base data
# --------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=16)
def base_drive(gear: int, seed: int, engine_speed: float = 120.0) -> pd.DataFrame:
    """A 20 s simulated drive (model1 with the 0.1 s transmission sensor lag), starting
    at ``engine_speed`` [rad/s]."""
    from driveline_id.synthetic import DriveSpec, synthesize
    from driveline_id.vehicle import load_vehicle

    veh = load_vehicle(None)
    log, _ = synthesize(DriveSpec(model="model1+transmission_sensor_lag", gear=gear,
                                  duration=DURATION, seed=seed,
                                  initial_wheel_speed=engine_speed / veh.lumped_ratio(gear)))
    return log


def _csv(df: pd.DataFrame, name: str, **kw) -> Callable[[Path], None]:
    def write(folder: Path) -> None:
        df.to_csv(folder / name, index=False, lineterminator=kw.pop("lt", "\n"), **kw)
    return write


def _text(name: str, text: str | bytes) -> Callable[[Path], None]:
    def write(folder: Path) -> None:
        p = folder / name
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text, encoding="utf-8", newline="")
    return write


def _all(*writers: Callable[[Path], None]) -> Callable[[Path], None]:
    def write(folder: Path) -> None:
        for w in writers:
            w(folder)
    return write


def _copy(src: Path, name: str) -> Callable[[Path], None]:
    return _text(name, src.read_bytes())


def _params_text(model: str = "model1", effects: str = "[]", gear: int = 1,
                 **values: float | str) -> str:
    base = {"J1": 4.0969, "J2": 7262.8, "k": 70642.0, "c": 7331.9, "b1": 0.43429,
            "b2": 202.62}
    base.update(values)
    lines = [f"  {k}: {{value: {v}}}" for k, v in base.items()]
    return (f"schema: drvid.params/1\nmodel: {model}\neffects: {effects}\n"
            f"vehicle: scania_144l530\ngear: {gear}\nratios: {{i_t: 16.41, i_f: 3.6238}}\n"
            f"parameters:\n" + "\n".join(lines) + "\nload: {value: 3000.0}\n")


def _mknod_full(folder: Path, name: str) -> None:
    """A character device like /dev/full (as root), else a FIFO."""
    p = folder / name
    try:
        os.mknod(p, 0o600 | stat.S_IFCHR, os.makedev(1, 7))
    except (PermissionError, OSError):
        os.mkfifo(p)


def _fifo(name: str) -> Callable[[Path], None]:
    return lambda folder: os.mkfifo(folder / name)


def _sparse(name: str, size: int) -> Callable[[Path], None]:
    def write(folder: Path) -> None:
        with open(folder / name, "wb") as fh:
            fh.write(b"time,engine_speed\n")
            fh.truncate(size)
    return write


def _long_log(hours: float, rows: int, seed: int) -> Callable[[Path], None]:
    """A long log of a plausible drive in gear 1 (torque steps, speeds following)."""
    def write(folder: Path) -> None:
        rng = np.random.default_rng(seed)
        t = np.arange(rows) * (hours * 3600.0 / rows)
        u = 500.0 + 300.0 * np.sign(np.sin(2 * np.pi * t / 6.0 + rng.uniform(0, 6)))
        w = 2.0 + 0.3 * np.sin(2 * np.pi * t / 60.0)
        data = np.column_stack([t, w * 59.57, w * 3.63, w, u, np.full(rows, 90.0),
                                np.ones(rows)])
        header = ("time,engine_speed,transmission_speed,wheel_speed,engine_torque,"
                  "friction_torque,gear")
        np.savetxt(folder / "long.csv", data, delimiter=",", header=header, comments="",
                   fmt=["%.3f", "%.3f", "%.4f", "%.5f", "%.2f", "%.1f", "%d"])
    return write


# --------------------------------------------------------------------------------------
# the generator
# --------------------------------------------------------------------------------------
def generate(seed: int = 0) -> list[Case]:
    """The hostile cases for ``seed`` (at least 60; the same names for every seed)."""
    rng = np.random.default_rng(seed)
    low = int(rng.choice([1, 2, 3]))                 # a low gear: speeds far from limits
    mid = int(rng.choice([5, 6, 7, 8]))
    top = int(rng.choice([11, 12]))                  # engine and wheel speeds similar
    s = int(rng.integers(0, 1000))
    log = base_drive(low, s)
    log_mid = base_drive(mid, s + 1)
    log_top = base_drive(top, s + 2, engine_speed=90.0)   # below 150 rad/s: wheel-like
    n = len(log)
    row = int(rng.integers(10, n - 10))              # a row to damage (0-based)
    good = _csv(log, "log.csv")
    cases: list[Case] = []

    def add(cls: str, name: str, args: list[str], setup, code: int, *msg: str, **kw) -> None:
        cases.append(Case(cls, name, args, setup, code, tuple(msg), **kw))

    params = _copy(EXAMPLE_PARAMS, "params.yaml")
    lag_params = _text("lag.yaml", _params_text(effects="[transmission_sensor_lag]",
                                                alpha=0.1))

    # -- output safety ------------------------------------------------------------------
    add("output", "fit --out is the log", ["fit", "log.csv", "--out", "log.csv"], good, 2,
        r"--out log\.csv is also an input", "nothing was written")
    add("output", "fit --out is a symlink to the log",
        ["fit", "log.csv", "--out", "alias.csv"],
        _all(good, lambda f: os.symlink("log.csv", f / "alias.csv")), 2,
        r"--out alias\.csv is the same file as the input log\.csv")
    add("output", "fit --out is a hard link of the log",
        ["fit", "log.csv", "--out", "hard.yaml"],
        _all(good, lambda f: os.link(f / "log.csv", f / "hard.yaml")), 2,
        r"same file as the input log\.csv")
    add("output", "fit --init file as --out",
        ["fit", "log.csv", "--init", "params.yaml", "--out", "params.yaml"],
        _all(good, params), 2, r"--out params\.yaml is also an input")
    add("output", "fit --columns file as --out",
        ["fit", "log.csv", "--columns", "cols.yaml", "--out", "cols.yaml"],
        _all(good, _text("cols.yaml", "gear: gear\n")), 2, r"--out cols\.yaml")
    add("output", "inspect --write over the Parquet log",
        ["inspect", "log.parquet", "--write", "log.parquet"],
        lambda f: log.to_parquet(f / "log.parquet", index=False), 2,
        r"--write log\.parquet is also an input")
    add("output", "inspect --out over the log", ["inspect", "log.csv", "--out", "log.csv"],
        good, 2, r"--out log\.csv is also an input")
    add("output", "inspect --plot over the log", ["inspect", "log.csv", "--plot", "log.csv"],
        good, 2, r"--plot log\.csv is also an input")
    add("output", "synth speed --out over its params",
        ["synth", "speed", "--out", "params.yaml", "--no-sim", "--no-plots"], params, 2,
        r"--out params\.yaml is also an input")
    add("output", "synth gearshift --out over its params",
        ["synth", "gearshift", "params.yaml", "--out", "params.yaml", "--no-sim",
         "--no-plots"], params, 2, r"--out params\.yaml is also an input")
    add("output", "validate --out over its params",
        ["validate", "params.yaml", "log.csv", "--out", "params.yaml", "--no-plots"],
        _all(good, params), 2, r"--out params\.yaml is also an input")
    add("output", "validate --html over the log",
        ["validate", "params.yaml", "log.csv", "--html", "log.csv", "--no-plots"],
        _all(good, params), 2, r"--html log\.csv is also an input")
    add("output", "diagnose --out-params over its params",
        ["diagnose", "params.yaml", "log.csv", "--out-params", "params.yaml"],
        _all(good, params), 2, r"--out-params params\.yaml is also an input")
    add("output", "fit --out a device (like /dev/full)",
        ["fit", "log.csv", "--out", "full"], _all(good, lambda f: _mknod_full(f, "full")), 2,
        r"--out full is a (character device|FIFO)", "not a regular file")
    add("output", "validate --out a FIFO",
        ["validate", "params.yaml", "log.csv", "--out", "pipe", "--no-plots"],
        _all(good, params, _fifo("pipe")), 2, r"--out pipe is a FIFO")
    add("output", "simulate --out equals --truth",
        ["simulate", "--out", "x.csv", "--truth", "x.csv"], lambda f: None, 2,
        "truth file must differ")
    add("output", "simulate --out and --truth are links of one file",
        ["simulate", "--out", "x.csv", "--truth", "y.yaml"],
        _all(_text("x.csv", "old\n"), lambda f: os.link(f / "x.csv", f / "y.yaml")), 2,
        "name the same file")
    dead = _dead_pid()
    add("output", "stale temporary of a killed run is removed",
        ["fit", "log.csv", "--out", "params.yaml", "--quiet"],
        _all(good, _text(f".params.yaml.{dead}.k1ll3d00.tmp", "half a params fi"),
             _stale_old(".params.yaml.x8x8x8x8.tmp")),
        0, creates=("params.yaml",),
        removes=(f".params.yaml.{dead}.k1ll3d00.tmp", ".params.yaml.x8x8x8x8.tmp"))
    add("output", "summarize --out over the summary",
        ["summarize", "out", "--out", "out/summary.csv", "--no-plot"],
        _summary_folder, 2, r"--out out/summary\.csv is also an input")

    # -- bounded memory and hangs --------------------------------------------------------
    add("bounded", "inspect /dev/zero", ["inspect", "/dev/zero"], lambda f: None, 1,
        r"/dev/zero: is a character device", "not a regular file", memory=True)
    add("bounded", "a FIFO as the log", ["fit", "fifo.csv", "--out", "p.yaml"],
        _fifo("fifo.csv"), 1, r"fifo\.csv: is a FIFO")
    add("bounded", "a file of NUL bytes", ["inspect", "nul.csv"],
        _text("nul.csv", bytes(4_000_000)), 1, r"nul\.csv: not a text file", "binary data",
        memory=True)
    add("bounded", "a 2 MiB header line", ["inspect", "wide.csv"],
        _text("wide.csv", "x" * (2 << 20) + "\n1\n"), 1, r"line 1 \(the header\) is longer")
    add("bounded", "a 2 MiB data line", ["inspect", "line.csv"],
        _text("line.csv", log.to_csv(index=False) + "1," * (1 << 20) + "\n"), 1,
        r"line \d+: longer than 1 MiB")
    add("bounded", "a 600 MiB (sparse) log", ["inspect", "huge.csv"],
        _sparse("huge.csv", 600 << 20), 1, r"huge\.csv: the file has 600 MiB",
        "more than the 512 MiB")
    add("bounded", "a gzip file as the log", ["inspect", "log.csv.gz"],
        _text("log.csv.gz", b"\x1f\x8b\x08\x00" + bytes(rng.integers(0, 256, 200,
                                                                   dtype=np.uint8))), 1,
        "gzip-compressed")
    add("bounded", "a 3 h log goes to the NLP", ["fit", "long.csv", "--out", "p.yaml"],
        _long_log(3.0, 135_000, s), 1, r"long\.csv: fitting 1\.5 h", "would need about",
        r"--max-duration \d+")
    add("bounded", "a 22 h, 1 M-row log", ["fit", "long.csv", "--out", "p.yaml"],
        _long_log(22.0, 1_000_000, s), 1, r"long\.csv: fitting 11\.0 h", "--max-duration",
        memory=True)
    add("bounded", "simulate --duration 1e7", ["simulate", "--duration", "1e7", "--out",
                                               "s.csv"], lambda f: None, 2,
        "--duration", "1800", memory=True)
    add("bounded", "a FIFO as the column map",
        ["inspect", "log.csv", "--columns", "cols.yaml"], _all(good, _fifo("cols.yaml")), 1,
        r"column map cols\.yaml: not a regular file")
    add("bounded", "a FIFO as the params file", ["synth", "speed", "p.yaml", "--no-sim"],
        _fifo("p.yaml"), 1, r"params file p\.yaml: not a regular file")

    # -- minutes on nonsense: every one ends in seconds ----------------------------------
    def fit_case(name: str, df: pd.DataFrame, *msg: str, extra: tuple[str, ...] = (),
                 code: int = 1, setup=None) -> None:
        add("nonsense", name, ["fit", "bad.csv", "--out", "p.yaml", *extra],
            setup or _csv(df, "bad.csv"), code, *msg)

    level = float(rng.uniform(300, 900))
    fit_case("zero torque", log.assign(engine_torque=log["friction_torque"]),
             r"bad\.csv: the input u = engine_torque - friction_torque is constant",
             r"RMS variation", r"23 Nm")
    fit_case("constant torque", log.assign(engine_torque=level, friction_torque=60.0),
             "is constant", r"below the 23 Nm")
    wiggle = log.assign(engine_torque=level + rng.normal(0, 3, n), friction_torque=60.0)
    fit_case("torque changing by noise only", wiggle, "hardly varies", r"below the 23 Nm")
    const = log.assign(engine_speed=120.0, transmission_speed=120.0 / 16.41,
                       wheel_speed=120.0 / 16.41 / 3.63) if low == 1 else log.assign(
        engine_speed=float(log["engine_speed"].mean()),
        transmission_speed=float(log["transmission_speed"].mean()),
        wheel_speed=float(log["wheel_speed"].mean()))
    fit_case("constant speeds", const, "speeds are constant", "do not respond")
    fit_case("standing vehicle", log.assign(engine_speed=0.0, transmission_speed=0.0,
                                            wheel_speed=0.0),
             "the vehicle stands", r"0\.5 rad/s", "Cut the log")
    fit_case("dead wheel sensor", log.assign(wheel_speed=0.0), "wheel_speed stays below",
             "dead sensor")
    fit_case("wheel speed in rpm, not declared",
             log.assign(wheel_speed=log["wheel_speed"] * RPM), "wheel_speed looks like rpm",
             r"wheel_speed: \{column: wheel_speed, unit: rpm\}")
    fit_case("transmission speed in rpm, not declared",
             log.assign(transmission_speed=log["transmission_speed"] * RPM),
             "transmission_speed looks like rpm")
    fit_case("engine and wheel columns swapped",
             log_top.assign(engine_speed=log_top["wheel_speed"],
                            wheel_speed=log_top["engine_speed"]),
             "speed columns seem swapped", "engine_speed holds wheel_speed")
    fit_case("engine and transmission columns swapped",
             log.assign(engine_speed=log["transmission_speed"],
                        transmission_speed=log["engine_speed"]),
             "speed columns seem swapped")
    noise = log.copy()
    for c, hi in (("engine_speed", 200), ("transmission_speed", 100), ("wheel_speed", 50),
                  ("engine_torque", 2000)):
        noise[c] = rng.uniform(1.0, hi, n)
    fit_case("random noise", noise, r"bad\.csv: (the (engine/transmission|transmission/wheel)"
             r" speed ratio|the speed ratios are those|the speed columns seem swapped|.* looks? "
             r"like rpm|the speeds do not respond)")
    other = next(g for g in (mid + 2, mid - 2, mid + 3) if 1 <= g <= 14)
    fit_case("gear column contradicts the speeds", log_mid.assign(gear=other),
             rf"speed ratios are those of gear {mid}, not of gear {other}",
             r"the gear column 'gear'", rf"--gear {mid}")
    fit_case("--gear contradicts the speeds", log_mid, rf"those of gear {mid}, not of gear "
             rf"{other}", r"\(--gear\)", extra=("--gear", str(other)))
    shifted = log.assign(engine_torque=np.roll(log["engine_torque"].to_numpy(), n // 2))
    fit_case("torque of another part of the drive", shifted,
             r"bad\.csv: the speeds do not respond to the input", r"adjusted R\^2")
    fit_case("two signals mapped to one column", log, r"reads signals engine_speed and "
             r"wheel_speed from the same column 'wheel_speed'",
             extra=("--columns", "cols.yaml"),
             setup=_all(_csv(log, "bad.csv"), _text("cols.yaml",
                                                    "engine_speed: wheel_speed\n")))
    fit_case("--fix J1=-4", log, r"--fix: J1 = -4: an inertia must be > 0",
             extra=("--fix", "J1=-4"), code=2)
    fit_case("--fix alpha=0", log, r"--fix: alpha = 0", "must be > 0 s",
             extra=("--fix", "alpha=0"), code=2)
    fit_case("fit diverging on wrong fixed values (watchdog)", log,
             r"estimation stopped: (the fit diverged|no progress|the model's equations gave "
             r"NaN)", "likely cause",
             extra=("--fix", f"J1={rng.uniform(300, 600):.0f}"))
    fit_case("--fix J2 a thousandth of nominal", log, r"--fix: J2 = 1 is implausible: below "
             r"7\.2\d+ kg m\^2", extra=("--fix", "J2=1"), code=2)

    # -- accepted without a word ---------------------------------------------------------
    add("silent", "params with J1 < 0 -> synth speed",
        ["synth", "speed", "neg.yaml", "--no-sim", "--no-plots"],
        _text("neg.yaml", _params_text(J1=-4.0969)), 1,
        r"params file neg\.yaml: parameters\.J1 = -4\.0969: an inertia must be > 0")
    add("silent", "params with J1 < 0 -> validate",
        ["validate", "neg.yaml", "log.csv", "--no-plots"],
        _all(good, _text("neg.yaml", _params_text(J1=-4.0969))), 1,
        r"parameters\.J1 = -4\.0969")
    add("silent", "params with alpha < 0 -> validate",
        ["validate", "lag.yaml", "log.csv", "--no-plots"],
        _all(good, _text("lag.yaml", _params_text(effects="[transmission_sensor_lag]",
                                                  alpha=-0.1))), 1,
        r"params file lag\.yaml: parameters\.alpha = -0\.1", "must be > 0 s")
    add("silent", "params with b2 < 0 -> synth gearshift",
        ["synth", "gearshift", "neg.yaml", "--no-sim", "--no-plots"],
        _text("neg.yaml", _params_text(b2=-5.0)), 1,
        r"parameters\.b2 = -5: a viscous friction must be >= 0")
    add("silent", "params with k = 1e12 -> synth",
        ["synth", "speed", "big.yaml", "--no-sim", "--no-plots"],
        _text("big.yaml", _params_text(k=1e12)), 1, r"parameters\.k = 1e\+12 is implausible")
    add("silent", "params with a zero ratio", ["synth", "speed", "r.yaml", "--no-sim"],
        _text("r.yaml", _params_text().replace("i_t: 16.41", "i_t: 0")), 1,
        r"ratios\.i_t = 0 must be a positive")
    lines = log.to_csv(index=False, lineterminator="\n").split("\n")
    extra_field = list(lines)
    extra_field[row + 1] += "," + f"{rng.uniform(0, 9):.2f}"
    add("silent", "a row with an extra field", ["fit", "x.csv", "--out", "p.yaml"],
        _text("x.csv", "\n".join(extra_field)), 1,
        rf"x\.csv, line {row + 2} \(row {row + 1}\): 8 fields, but the header has 7")
    shifted_all = list(lines)
    shifted_all[1:-1] = [ln + ",0" for ln in shifted_all[1:-1]]
    add("silent", "every row with a field more than the header", ["inspect", "x.csv"],
        _text("x.csv", "\n".join(shifted_all)), 1, r"line 2 \(row 1\): 8 fields")
    dup = log.assign(engine_speed_2=log["engine_speed"] * 0.5).rename(
        columns={"engine_speed_2": "engine_speed"})
    add("silent", "two columns named engine_speed", ["fit", "dup.csv", "--out", "p.yaml"],
        _csv(dup, "dup.csv"), 1,
        r"dup\.csv: the header has 2 columns named 'engine_speed' \(columns 2 and 8\)")
    add("silent", "the same log twice", ["fit", "log.csv", "log.csv", "--out", "p.yaml"],
        good, 1, r"log\.csv and log\.csv are the same log", "halves the standard deviations")
    add("silent", "the same drive as CSV and Parquet",
        ["fit", "log.csv", "log.parquet", "--out", "p.yaml"],
        _all(good, lambda f: log.to_parquet(f / "log.parquet", index=False)), 1,
        r"log\.csv and log\.parquet are the same log \(the same samples\)")
    add("silent", "simulate --slope 500", ["simulate", "--slope", "500", "--out", "s.csv"],
        lambda f: None, 2, r"--slope", r"-35\.0<=x<=35\.0")
    add("silent", "simulate --set k=-1", ["simulate", "--set", "k=-1", "--out", "s.csv"],
        lambda f: None, 2, r"--set: k = -1: a stiffness must be > 0")

    # -- messages and exit codes ---------------------------------------------------------
    for value, pat in (("0", r"k = 0: a stiffness must be > 0"),
                       ("nan", r"k = nan is not a finite number"),
                       ("inf", r"k = inf is not a finite number"),
                       ("abc", r"--fix 'k=abc': 'abc' is not a number"),
                       ("", r"--fix 'k=': '' is not a number")):
        add("message", f"--fix k={value}", ["fit", "log.csv", "--fix", f"k={value}",
                                            "--out", "p.yaml"], good, 2, pat)
    add("message", "--fix without a value", ["fit", "log.csv", "--fix", "k", "--out",
                                             "p.yaml"], good, 2, "expected NAME=VALUE")
    add("message", "--fix of no parameter", ["fit", "log.csv", "--fix", "k_c=1e4", "--out",
                                             "p.yaml"], good, 2,
        r"--fix k_c: model1\+transmission_sensor_lag\+cog_wheel_averaging has no parameter "
        r"'k_c'")
    add("message", "fit-batch --fix k=abc",
        ["fit-batch", "log.csv", "--fix", "k=abc", "--out-dir", "out"], good, 2,
        "'abc' is not a number")
    add("message", "synth with k = 0 names file and parameter",
        ["synth", "speed", "k0.yaml", "--no-sim", "--no-plots"],
        _text("k0.yaml", _params_text(k=0.0)), 1, r"params file k0\.yaml: parameters\.k = 0")
    add("message", "synth with k = NaN", ["synth", "gearshift", "kn.yaml", "--no-sim"],
        _text("kn.yaml", _params_text(k=".nan")), 1,
        r"params file kn\.yaml: parameters\.k = nan is not a finite number")
    add("message", "validate with c = inf", ["validate", "ci.yaml", "log.csv", "--no-plots"],
        _all(good, _text("ci.yaml", _params_text(c=".inf"))), 1,
        r"parameters\.c = inf is not a finite number")
    cell = log.astype({"engine_speed": object})
    cell.loc[row, "engine_speed"] = "inf"
    add("message", "an inf cell prints as inf", ["inspect", "inf.csv"],
        _csv(cell, "inf.csv"), 1, rf"column 'engine_speed', row {row + 1} .*value inf is "
                                  rf"not a finite number")
    garbage = log.astype({"engine_torque": object})
    garbage.loc[row, "engine_torque"] = "\x01\x02\x1b[31m" + "z" * 5000
    add("message", "a garbage cell is cut", ["inspect", "g.csv"], _csv(garbage, "g.csv"), 1,
        r"value '\\x01\\x02\\x1b\[31mzzz.*\.\.\.' is not a number")
    add("message", "--init of another model family, named",
        ["fit", "log.csv", "--init", "m3.yaml", "--out", "p.yaml"],
        _all(good, _text("m3.yaml", _model3_params())), 0,
        r"warning: --init m3\.yaml is a fit of model3, not of model1\+transmission_sensor_lag"
        r"\+cog_wheel_averaging: starting values taken for none", creates=("p.yaml",))
    add("message", "--init of another model warns", ["fit", "log.csv", "--init", "lag.yaml",
                                                     "--model", "model1", "--out", "p.yaml"],
        _all(good, lag_params), 0, r"warning: --init lag\.yaml is a fit of "
                                   r"model1\+transmission_sensor_lag, not of model1",
        creates=("p.yaml",))
    add("message", "Ctrl-C during the solve", ["fit", "log.csv", "--out", "p.yaml"], good,
        130, "Interrupted", interrupt_at=2)
    add("message", "--max-time ran out", ["fit", "log.csv", "--out", "p.yaml",
                                          "--max-time", "1e-9"], good, 1,
        r"estimation stopped: stopped after \d+ s, the time limit \(--max-time 1e-09\)")

    # -- odd but valid ---------------------------------------------------------------------
    add("valid", "BOM and CRLF", ["inspect", "v.csv"],
        _text("v.csv", "\ufeff" + log.to_csv(index=False, lineterminator="\r\n")), 0,
        r"Rows +\d+")
    add("valid", "tab separated", ["inspect", "v.csv"], _csv(log, "v.csv", sep="\t"), 0,
        r"Rows +\d+")
    add("valid", "semicolons", ["inspect", "v.csv"], _csv(log, "v.csv", sep=";"), 0,
        r"Rows +\d+")
    add("valid", "classic Mac line ends", ["inspect", "v.csv"],
        _text("v.csv", log.to_csv(index=False, lineterminator="\r")), 0, r"Rows +\d+")
    add("valid", "quoted and scientific numbers", ["inspect", "v.csv"],
        _text("v.csv", _quoted_scientific(log)), 0, r"Rows +\d+")
    add("valid", "time in ms with a column map", ["inspect", "v.csv", "--columns", "ms.yaml"],
        _all(_csv(log.assign(time=log["time"] * 1000.0), "v.csv"),
             _text("ms.yaml", "time: {column: time, unit: ms}\n")), 0, r"Rows +\d+")
    gap = log.copy()
    gap.loc[row, "wheel_speed"] = np.nan
    add("valid", "a short gap is bridged", ["inspect", "v.csv"], _csv(gap, "v.csv"), 0,
        "bridged 1 empty cell")
    add("valid", "Parquet log", ["inspect", "v.parquet"],
        lambda f: log.to_parquet(f / "v.parquet", index=False), 0, r"Rows +\d+")
    add("valid", "billion laughs column map", ["inspect", "log.csv", "--columns", "l.yaml"],
        _all(good, _text("l.yaml", _laughs())), 1, r"column map l\.yaml: unknown signal")
    add("valid", "!!python/object executes nothing",
        ["inspect", "log.csv", "--columns", "e.yaml"],
        _all(good, _text("e.yaml", "engine_speed: !!python/object/apply:os.remove "
                                   "['log.csv']\n")), 1, "not valid YAML")
    return cases


def _dead_pid() -> int:
    """The id of a process that has ended."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _stale_old(name: str) -> Callable[[Path], None]:
    def write(folder: Path) -> None:
        p = folder / name
        p.write_text("old")
        os.utime(p, (0, 0))
    return write


def _summary_folder(folder: Path) -> None:
    out = folder / "out"
    out.mkdir()
    cols = "file,status,gear,vehicle,params_file,error\n"
    (out / "summary.csv").write_text(cols + "a.csv,ok,1,scania_144l530,out/a.yaml,\n")


def _model3_params() -> str:
    vals = {"J1": 3.6, "J2": 132.0, "J3": 7300.0, "k_c1": 1500.0, "k_c2": 15000.0,
            "theta_c1": 0.04, "theta_c2": 0.2, "c_c": 30.0, "k_d": 70800.0, "c_d": 7340.0,
            "b2": 116.0, "b3": 236.0}
    lines = [f"  {k}: {{value: {v}}}" for k, v in vals.items()]
    return ("schema: drvid.params/1\nmodel: model3\neffects: []\nvehicle: scania_144l530\n"
            "gear: 1\nratios: {i_t: 16.41, i_f: 3.63}\nparameters:\n" + "\n".join(lines)
            + "\nload: {value: 500.0}\n")


def _quoted_scientific(log: pd.DataFrame) -> str:
    head = ",".join(f'"{c}"' for c in log.columns)
    rows = [",".join(f'"{v:.6e}"' if k % 2 else f"{v:.6e}" for k, v in enumerate(r))
            for r in log.to_numpy(dtype=float)]
    return "\n".join([head, *rows]) + "\n"


def _laughs() -> str:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    prev = "a"
    for name in "bcdefgh":
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
        prev = name
    return "\n".join(lines) + f"\nengine_speed: *{prev}\n"


# --------------------------------------------------------------------------------------
# running a case
# --------------------------------------------------------------------------------------
@dataclass
class Outcome:
    """What happened when a case ran."""

    case: Case
    exit_code: int
    output: str
    seconds: float
    problems: list[str] = field(default_factory=list)

    @property
    def handled(self) -> bool:
        return not self.problems


def snapshot(folder: Path) -> dict[str, tuple]:
    """Every entry under ``folder``: kind, and the SHA-256 of a regular file."""
    out: dict[str, tuple] = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = os.lstat(p)
            rel = str(p.relative_to(folder))
            if stat.S_ISREG(st.st_mode):
                out[rel] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
            else:
                out[rel] = (stat.S_IFMT(st.st_mode), None)
    return out


@contextlib.contextmanager
def _chdir(path: Path) -> Iterator[None]:
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


@contextlib.contextmanager
def _interrupt_at(iteration: int | None) -> Iterator[None]:
    """Make the fit's progress display send SIGINT at ``iteration``."""
    if iteration is None:
        yield
        return
    import cli.fit_cmd as fit_cmd

    original = fit_cmd.stderr_progress

    def progress(after_s: float = 2.0):
        def report(it: int, cost: float, viol: float) -> None:
            if it == iteration:
                os.kill(os.getpid(), signal.SIGINT)
        return report

    fit_cmd.stderr_progress = progress
    try:
        yield
    finally:
        fit_cmd.stderr_progress = original


def _output_problems(case: Case, result) -> list[str]:
    """What is wrong with the exit code and the printed output of ``case``."""
    out = result.output
    problems = []
    if result.exit_code != case.exit_code:
        problems.append(f"exit code {result.exit_code}, expected {case.exit_code}")
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        problems.append(f"unhandled {type(result.exception).__name__}: {result.exception}")
    if "Traceback" in out:
        problems.append("a traceback in the output")
    for pat in case.message:
        if not re.search(pat, out, flags=re.IGNORECASE | re.DOTALL):
            problems.append(f"message lacks /{pat}/")
    if out.count("Error:") > 1:
        problems.append("more than one Error: line")
    text = "\n".join(ln for ln in out.splitlines() if not ln.startswith("  iter "))
    if len(text) > 4000:
        problems.append(f"output of {len(text)} characters")
    return problems


def _file_problems(case: Case, before: dict, after: dict) -> list[str]:
    """What is wrong with the files after ``case``: inputs changed, files left or missing."""
    problems = []
    before = dict(before)
    for rel in case.removes:
        if rel in after:
            problems.append(f"{rel} not removed")
        before.pop(rel, None)
    for rel, what in before.items():
        if after.get(rel) != what:
            problems.append(f"input {rel} changed" if rel in after else f"input {rel} gone")
    for rel in sorted(set(after) - set(before)):
        if case.exit_code != 0 or rel not in case.creates:
            problems.append(f"new file {rel}")
    problems += [f"temporary file {rel} left" for rel in after if rel.endswith(".tmp")]
    for rel in case.creates if case.exit_code == 0 else ():
        if rel not in after:
            problems.append(f"{rel} not written")
    return problems


def run_case(case: Case, folder: Path) -> Outcome:
    """Run ``case`` in the new folder ``folder`` and check everything it must satisfy."""
    from click.testing import CliRunner

    from cli.main import main

    folder.mkdir(parents=True, exist_ok=False)
    case.setup(folder)
    before = snapshot(folder)
    with _chdir(folder), _interrupt_at(case.interrupt_at):
        t0 = time.perf_counter()
        result = CliRunner().invoke(main, case.args)
        seconds = time.perf_counter() - t0
    problems = _output_problems(case, result) + _file_problems(case, before, snapshot(folder))
    if seconds > MAX_SECONDS:
        problems.append(f"took {seconds:.1f} s (limit {MAX_SECONDS:g} s)")
    return Outcome(case, result.exit_code, result.output, seconds, problems)


_RUNNER = ("import sys\nfrom cli.main import main\n"
           "sys.argv = ['drvid', *sys.argv[1:]]\nmain()\n")


def measure_memory(case: Case, folder: Path) -> tuple[int, int]:
    """Run ``case`` in a subprocess in the new folder ``folder``: (exit code, peak RSS [bytes])."""
    folder.mkdir(parents=True, exist_ok=False)
    case.setup(folder)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH",
                                                                              "")}
    proc = subprocess.Popen([sys.executable, "-c", _RUNNER, *case.args], cwd=folder, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, int(usage.ru_maxrss) * 1024


def summary_table(outcomes: list[Outcome]) -> str:
    """The README table: cases and handled cases per class."""
    lines = ["| class | cases | handled |", "|---|---:|---:|"]
    for cls, text in CLASSES.items():
        sel = [o for o in outcomes if o.case.cls == cls]
        lines.append(f"| {text} | {len(sel)} | {sum(o.handled for o in sel)} |")
    lines.append(f"| **all** | **{len(outcomes)}** | **{sum(o.handled for o in outcomes)}** |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run every case of a seed and print the summary table and the failures."""
    import tempfile

    argv = sys.argv[1:] if argv is None else argv
    seed = int(argv[0]) if argv else 0
    sys.path.insert(0, str(ROOT))
    outcomes = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, case in enumerate(generate(seed)):
            outcomes.append(run_case(case, Path(tmp) / f"case{k:03d}"))
    print(f"seed {seed}: {len(outcomes)} cases, slowest "
          f"{max(o.seconds for o in outcomes):.1f} s")
    print(summary_table(outcomes))
    for o in outcomes:
        if o.problems:
            print(f"- {o.case.cls} / {o.case.name}: {'; '.join(o.problems)}\n  {o.output}")
    return 0 if all(o.handled for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
