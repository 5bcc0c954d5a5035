"""Synthetic drive logs for the tests: damped driveline oscillations, uneven sampling.

The speeds follow a slow acceleration in gear 1 of the default vehicle with a
damped oscillation (1.2 Hz, decay 0.7 1/s) restarted by a torque step every
8 s, like the shuffle after a throttle step (thesis fig. 3.5). Time stamps are
non-equidistant, with intervals drawn from 0.05-0.11 s as in thesis section 3.2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

I_T1, I_F = 16.41, 3.63      # default vehicle, gear 1
STEP_PERIOD = 8.0            # s between torque steps
OSC_HZ, OSC_DECAY = 1.2, 0.7  # damped oscillation after each step


def make_log_frame(duration: float = 30.0, seed: int = 0, gear: int | None = 1,
                   dt_range: tuple[float, float] = (0.05, 0.11)) -> pd.DataFrame:
    """A log in the default columns and SI units (rad/s, Nm, s).

    Parameters
    ----------
    duration
        Length [s], at least.
    seed
        Random seed of the sampling intervals.
    gear
        Value of the gear column; None leaves the column out.
    dt_range
        Range of the sampling intervals [s].
    """
    rng = np.random.default_rng(seed)
    n = int(duration / dt_range[0]) + 2
    t = np.concatenate(([0.0], np.cumsum(rng.uniform(*dt_range, n))))
    t = np.round(t[t <= duration + dt_range[1]], 4)
    tau = np.mod(t, STEP_PERIOD)
    osc = np.exp(-OSC_DECAY * tau) * np.sin(2 * np.pi * OSC_HZ * tau)
    wheel_base = 2.0 + 0.5 * np.sin(2 * np.pi * t / 60.0)
    df = pd.DataFrame({
        "time": t,
        "engine_speed": I_T1 * I_F * wheel_base + 3.0 * osc,
        "transmission_speed": I_F * wheel_base + 0.2 * osc,
        "wheel_speed": wheel_base - 0.005 * osc,
        "engine_torque": 800.0 + 300.0 * (np.floor(t / STEP_PERIOD) % 2),
        "friction_torque": 100.0 + 0.1 * I_T1 * I_F * wheel_base,
    })
    if gear is not None:
        df["gear"] = gear
    return df


def write_log(path: str | Path, df: pd.DataFrame | None = None, **kwargs) -> Path:
    """Write ``df`` (default: :func:`make_log_frame` with ``kwargs``) as CSV or Parquet.

    The format follows the suffix: ``.parquet`` -> Parquet, anything else CSV.
    """
    path = Path(path)
    if df is None:
        df = make_log_frame(**kwargs)
    if path.suffix == ".parquet":
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write a raw text file (for malformed CSV logs)."""
    path = Path(path)
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------
# bad inputs: (id, function df -> df or raw text, substrings the message must contain)
# Rows in messages are 1-based data rows; the CSV file line is row + 1.
# --------------------------------------------------------------------------------------
def _set(df: pd.DataFrame, row: int, col: str, value) -> pd.DataFrame:
    df = df.copy()
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        df[col] = df[col].astype(object)
    df.loc[row - 1, col] = value
    return df


def _missing_column(df):
    return df.drop(columns=["wheel_speed"])


def _non_numeric(df):
    return _set(df, 12, "engine_torque", "12O.5")


def _long_gap(df):
    df = df.copy()
    df.loc[19:23, "transmission_speed"] = np.nan   # rows 20-24: 5 cells
    return df


def _edge_gap(df):
    df = df.copy()
    df.loc[0:1, "friction_torque"] = np.nan        # rows 1-2
    return df


def _duplicate_time(df):
    df = df.copy()
    df.loc[30, "time"] = df.loc[29, "time"]        # row 31 equals row 30
    return df


def _decreasing_time(df):
    df = df.copy()
    df.loc[40, "time"] = df.loc[39, "time"] - 0.01  # row 41 before row 40
    return df


def _time_gap(df):
    df = df.copy()
    df.loc[100:, "time"] += 1.5                    # between rows 100 and 101
    return df


def _too_short(df):
    return df.iloc[:40].copy()


def _gear_change(df):
    df = df.copy()
    df.loc[60:, "gear"] = 2                        # changes at row 61
    return df


def _gear_missing(df):
    return df.drop(columns=["gear"])


def _gear_unknown(df):
    df = df.copy()
    df["gear"] = 15
    return df


def _rpm(df):
    df = df.copy()
    df["engine_speed"] = df["engine_speed"] * 60.0 / (2 * np.pi)
    return df


def _wheel_rpm(df):
    df = df.copy()
    df["wheel_speed"] = df["wheel_speed"] * 60.0 / (2 * np.pi) * 10.0
    return df


def _torque(df):
    return _set(df, 7, "engine_torque", 25000.0)


def _negative(df):
    return _set(df, 9, "wheel_speed", -8.0)


def _time_empty(df):
    df = df.copy()
    df.loc[4, "time"] = np.nan                     # row 5
    return df


#: each case: id, mutation of the good frame (or raw CSV text), required message parts
BAD_CASES = [
    ("missing_column", _missing_column, ["wheel_speed", "Columns found", "'time'"]),
    ("non_numeric", _non_numeric, ["engine_torque", "row 12", "'12O.5'"]),
    ("long_gap", _long_gap, ["transmission_speed", "rows 20-24", "time "]),
    ("edge_gap", _edge_gap, ["friction_torque", "rows 1-2", "start"]),
    ("duplicate_time", _duplicate_time, ["'time'", "row 31", "row 30", "strictly increasing"]),
    ("decreasing_time", _decreasing_time, ["'time'", "row 41", "row 40"]),
    ("time_gap", _time_gap, ["'time'", "row 100", "row 101", "gap"]),
    ("time_empty", _time_empty, ["'time'", "row 5", "empty"]),
    ("too_short", _too_short, ["too short", "40 rows", "time 0.000-"]),
    ("gear_change", _gear_change, ["'gear'", "row 61", "from 1 to 2", "--gear"]),
    ("gear_missing", _gear_missing, ["gear", "--gear"]),
    ("gear_unknown", _gear_unknown, ["'gear'", "row 1", "gear 15", "gears 1-14"]),
    ("rpm", _rpm, ["'engine_speed'", "row 1", "rpm", "--columns"]),
    ("wheel_rpm", _wheel_rpm, ["'wheel_speed'", "row 1", "150 rad/s"]),
    ("torque", _torque, ["'engine_torque'", "row 7", "10000 Nm"]),
    ("negative_speed", _negative, ["'wheel_speed'", "row 9", "negative"]),
    ("empty_file", "", ["empty"]),
    ("header_only", "time,engine_speed,transmission_speed,wheel_speed,engine_torque,"
     "friction_torque,gear\n", ["header but no data rows"]),
]


def write_bad_log(path: str | Path, case) -> Path:
    """Write the bad log of ``case`` (an entry of :data:`BAD_CASES`) to ``path``."""
    _, make, _ = case
    if isinstance(make, str):
        return write_text(path, make)
    return write_log(path, make(make_log_frame(duration=30.0)))
