"""Recordings whose signals each keep their own clock: long tables, MDF4, CAN logs.

A CAN logger or a measurement tool records every signal at its own instants
(J1939 messages come at 10-100 Hz, asynchronously). :class:`Drive` holds such a
recording as one :class:`Channel` per signal (instants, SI values, where it came
from) and turns a stretch of it into a :class:`~driveline_id.logs.Log`:

* the log's time axis is the union of the speed channels' instants over the
  stretch all required channels cover; each speed signal is NaN where its own
  sensor gave no reading, so that resampling, the cog-wheel timing and the
  residual tests at the logged instants each use a channel's own instants;
* the torques, inputs of the model, are interpolated linearly from their own
  instants onto that axis (the resampling onto the fit's grid interpolates them
  in the same way);
* the gear is a channel of its own; a stretch must be in one gear (whole drives
  are cut into such stretches by :mod:`driveline_id.segments`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .logs import (
    MAX_TIME_GAP,
    MIN_ROWS,
    SPEED_MAX,
    SPEED_MIN,
    SPEEDS,
    TORQUE_MAX,
    TORQUES,
    Log,
)
from .vehicle import Vehicle

#: the signals of a log, in the order of docs/log-format.md
LOG_SIGNALS = (*SPEEDS, *TORQUES)
#: signals a recording may lack: many trucks send no transmission output speed; the fit
#: then uses the engine and wheel speeds (cost (3.2) without its transmission term)
OPTIONAL = ("transmission_speed",)


@dataclass
class Channel:
    """One signal on its own clock, in SI units (s, rad/s, Nm; the gear a number)."""

    name: str
    time: np.ndarray
    value: np.ndarray
    source: str                    # where it came from: column, channel, SPN and sender

    def __post_init__(self) -> None:
        t = np.asarray(self.time, dtype=float)
        v = np.asarray(self.value, dtype=float)
        keep = np.isfinite(t) & np.isfinite(v)
        t, v = t[keep], v[keep]
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        # a repeated instant keeps its last value (a logger that wrote a message twice)
        last = np.r_[t[1:] != t[:-1], True] if t.size else np.zeros(0, bool)
        self.time, self.value = t[last], v[last]

    def __len__(self) -> int:
        return int(self.time.size)

    def between(self, t0: float, t1: float) -> Channel:
        keep = (self.time >= t0) & (self.time <= t1)
        return Channel(self.name, self.time[keep], self.value[keep], self.source)


@dataclass
class Drive:
    """A recording: channels on their own clocks, with provenance.

    Attributes
    ----------
    path, sha256
        The file and its hash.
    channels
        Signal name (``engine_speed``, ..., ``gear``) -> :class:`Channel`.
    notes
        What reading did (decoded messages, senders, skipped frames), one line each.
    """

    path: str
    sha256: str
    channels: dict[str, Channel]
    notes: list[str] = field(default_factory=list)

    @property
    def span(self) -> tuple[float, float]:
        """The time all log signals cover [s]."""
        chans = [self.channels[s] for s in LOG_SIGNALS if s in self.channels and
                 len(self.channels[s])]
        if not chans:
            return 0.0, 0.0
        return max(c.time[0] for c in chans), min(c.time[-1] for c in chans)

    def missing(self) -> list[str]:
        """Log signals the recording does not have."""
        return [s for s in LOG_SIGNALS if s not in self.channels or not len(self.channels[s])]

    def gear_at(self, t: np.ndarray) -> np.ndarray:
        """The gear channel's last value at or before each instant (NaN before the first)."""
        g = self.channels.get("gear")
        if g is None or not len(g):
            return np.full(np.shape(t), np.nan)
        k = np.searchsorted(g.time, t, side="right") - 1
        out = np.where(k >= 0, g.value[np.clip(k, 0, None)], np.nan)
        return out

    def to_log(self, vehicle: Vehicle, *, t0: float | None = None, t1: float | None = None,
               gear: int | None = None, min_duration: float = 5.0) -> Log:
        """The stretch ``t0..t1`` (default: all the signals cover) as a :class:`Log`.

        Raises
        ------
        InputError
            Naming the file and the signal, for a missing signal, a gap longer than
            1 s in one signal, implausible values, or a gear that changes or is not
            known (without ``gear``).
        """
        if "friction_torque" in self.missing() and vehicle.friction_map and \
                "engine_speed" not in self.missing():
            # the config's friction map at the engine speed's instants, stated
            e = self.channels["engine_speed"]
            f = sum(c * e.value ** k for k, c in enumerate(vehicle.friction_map))
            coef = " + ".join(f"{c:g}" + ("" if k == 0 else " w" if k == 1 else f" w^{k}")
                              for k, c in enumerate(vehicle.friction_map))
            fr = Channel("friction_torque", e.time, f, f"the vehicle's friction map {coef} "
                         f"[Nm] at the engine speed")
            note = (f"no friction torque in the recording: M_fr:m from the vehicle config's "
                    f"friction map, {coef} Nm (w: engine speed, rad/s)")
            with_map = Drive(self.path, self.sha256, {**self.channels, "friction_torque": fr},
                             self.notes)
            return with_map._log(vehicle, t0, t1, gear, min_duration, [note])
        return self._log(vehicle, t0, t1, gear, min_duration, [])

    def _log(self, vehicle: Vehicle, t0: float | None, t1: float | None, gear: int | None,
             min_duration: float, derived: list[str]) -> Log:
        name = self.path
        absent = [s for s in self.missing() if s in OPTIONAL]
        miss = [s for s in self.missing() if s not in OPTIONAL]
        if miss:
            have = ", ".join(sorted(self.channels)) or "none"
            raise InputError(
                f"{name}: no {', '.join(m.replace('_', ' ') for m in miss)} signal in the "
                f"recording (signals found: {have}); map the recording's name for it in a "
                f"column map (--columns FILE), or for a raw CAN recording give a DBC that "
                f"defines it (--dbc FILE) or decode it as J1939 (--j1939)"
                + (" (a friction torque can come from the vehicle config's map, "
                   "'engine: {friction: [F0, F1]}')" if "friction_torque" in miss else "")
                + "."
                + "".join(f" The recording: {n}." for n in self.notes if "not used" in n)
            )
        a, b = self.span
        a = a if t0 is None else max(a, float(t0))
        b = b if t1 is None else min(b, float(t1))
        if not b - a >= min_duration:
            raise InputError(
                f"{name}: the signals cover each other over {max(b - a, 0):.2f} s "
                f"(time {a:.3f}-{b:.3f} s); at least {min_duration:g} s are needed."
            )
        parts = {s: self.channels[s].between(a, b) for s in LOG_SIGNALS if s not in absent}
        for s, c in parts.items():
            _check_channel(name, s, c)
        t = np.unique(np.concatenate([parts[s].time for s in SPEEDS if s in parts]))
        if t.size < MIN_ROWS:
            raise InputError(f"{name}: only {t.size} speed readings between time {a:.3f} s and "
                             f"{b:.3f} s; at least {MIN_ROWS} are needed.")
        arrays = {}
        for s in SPEEDS:
            x = np.full(t.size, np.nan)
            if s in parts:
                x[np.searchsorted(t, parts[s].time)] = parts[s].value
            arrays[s] = x
        for s in TORQUES:
            arrays[s] = np.interp(t, parts[s].time, parts[s].value)
        g = self._stretch_gear(t, gear, vehicle)
        sources = {s: f"{parts[s].source}, {len(parts[s])} values" for s in parts}
        if "gear" in self.channels and gear is None:
            sources["gear"] = self.channels["gear"].source
        warnings = derived + [
            f"no {s.replace('_', ' ')} in the recording: fitted on the other speeds "
            f"(cost (3.2) without its {s.split('_')[0]} term)" for s in absent]
        return Log(path=name, sha256=self.sha256, time=t, gear=g, warnings=warnings,
                   own_clocks=True, notes=list(self.notes), sources=sources, **arrays)

    def _stretch_gear(self, t: np.ndarray, gear: int | None, vehicle: Vehicle) -> int:
        if gear is not None:
            try:
                return vehicle.check_gear(gear)
            except Exception:
                raise InputError(f"{self.path}: gear {gear} (from --gear) does not exist for "
                                 f"vehicle {vehicle.name!r} (gears {vehicle.gears[0]}-"
                                 f"{vehicle.gears[-1]})") from None
        g = self.gear_at(t)
        if np.isnan(g).all():
            raise InputError(f"{self.path}: no gear signal in the recording and no --gear "
                             f"given; the gear must be known to fit. Pass --gear G, or map "
                             f"the recording's gear signal in a column map.")
        known = g[np.isfinite(g)]
        change = np.flatnonzero(known[1:] != known[:-1])
        if change.size:
            k = int(np.flatnonzero(np.isfinite(g))[change[0] + 1])
            raise InputError(
                f"{self.path}: the gear changes from {known[change[0]]:g} to "
                f"{known[change[0] + 1]:g} at time {t[k]:.3f} s; a fit of one stretch needs "
                f"one gear. `drvid segments {self.path}` lists the stretches in one gear; "
                f"`drvid fit` on the whole drive fits them together.")
        v = float(known[0])
        if v != round(v) or int(v) not in vehicle.gears:
            raise InputError(f"{self.path}: gear {v:g} (signal {self.channels['gear'].source}) "
                             f"does not exist for vehicle {vehicle.name!r} (gears "
                             f"{vehicle.gears[0]}-{vehicle.gears[-1]}); check the signal or "
                             f"pass --gear G.")
        return int(v)


def _check_channel(name: str, sig: str, c: Channel) -> None:
    """A signal's own gaps and plausibility (the checks of a CSV column, on its clock)."""
    label = sig.replace("_", " ")
    if len(c) < 2:
        raise InputError(f"{name}: {label} ({c.source}) has {len(c)} value(s) in the stretch; "
                         f"a fit needs it throughout.")
    dt = np.diff(c.time)
    k = int(np.argmax(dt))
    if dt[k] > MAX_TIME_GAP:
        raise InputError(
            f"{name}: {label} ({c.source}) has no value from time {c.time[k]:.3f} s to "
            f"{c.time[k + 1]:.3f} s ({dt[k]:.2f} s); the longest interval accepted is "
            f"{MAX_TIME_GAP:g} s. Fit the stretches before and after the gap separately.")
    x = c.value
    if sig in SPEEDS:
        bad = (x > SPEED_MAX[sig]) | (x < SPEED_MIN)
        what = ("rad/s", f"(accepted {SPEED_MIN:g} to {SPEED_MAX[sig]:g} rad/s); check the "
                f"signal's unit and scaling (a column map declares units)")
    else:
        bad = np.abs(x) > TORQUE_MAX
        what = ("Nm", f"(|torque| above {TORQUE_MAX:g} Nm); check the signal's unit, or the "
                f"reference torque of a torque in per cent")
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{name}: {label} {x[i]:.2f} {what[0]} at time {c.time[i]:.3f} s "
                         f"({c.source}) is implausible {what[1]}.")


# --------------------------------------------------------------------------------------
# long tables: one row per reading (time, signal, value)
# --------------------------------------------------------------------------------------
#: the columns of a long table
LONG_COLUMNS = ("time", "signal", "value")


def is_long_header(header: list[str]) -> bool:
    """Whether a table's header is the long form (time, signal, value)."""
    return set(LONG_COLUMNS) <= {h.strip().lower() for h in header}


def read_long_table(path: str, columns: dict, *, sha256: str, frame) -> Drive:
    """A long CSV/Parquet table as a :class:`Drive`: ``frame`` holds its columns time,
    signal, value; the column map's ``column`` entries are the names in ``signal``
    (and their units), its ``time`` entry the time unit."""
    from .logs import _numeric, _Where

    cols = {c.strip().lower(): c for c in frame.columns}
    where = _Where(path, True)
    t = _numeric(frame[cols["time"]], path, cols["time"], where) * columns["time"].factor
    v = _numeric(frame[cols["value"]], path, cols["value"], where)
    names = frame[cols["signal"]].astype("string").str.strip().fillna("").to_numpy()
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(f"{path}, column {cols['time']!r}, {where.row(int(bad[0]))}: the time "
                         f"stamp is empty; every row needs one.")
    chans = {}
    known = set()
    for sig in (*LOG_SIGNALS, "gear", "brake"):
        spec = columns.get(sig)
        if spec is None:
            continue
        known.add(spec.column)
        rows = names == spec.column
        if not rows.any():
            continue
        chans[sig] = Channel(sig, t[rows], v[rows] * spec.factor,
                             f"signal {spec.column!r} ({spec.unit})")
    others = sorted(set(names) - known)
    notes = [f"long table: {len(names)} readings of {len(set(names))} signals"]
    if others:
        notes.append(f"signals not used: {', '.join(others[:10])}"
                     f"{' ...' if len(others) > 10 else ''}")
    return Drive(path, sha256, chans, notes)


def read_drive(path: str, vehicle: Vehicle, columns: dict, recording=None) -> Drive:
    """Any recording as a :class:`Drive`: MDF4, a long table, or a wide CSV/Parquet log
    (whose columns share its time stamps; empty cells are no readings)."""
    from pathlib import Path

    from . import mdf
    from .atomic import note_input
    from .logs import _numeric, _open_table, _read_frame, _scan_csv, _sha256, _Where

    p = Path(path)
    name = str(path)
    if mdf.is_mdf(p) or (recording is not None and (recording.dbc or recording.j1939)):
        if not mdf.is_mdf(p):
            raise InputError(f"{name}: --dbc and --j1939 decode raw CAN frames of an MDF4 "
                             f"recording (.mf4); this file is not one")
        rec = recording
        return mdf.read_mdf(p, vehicle, columns, dbc=rec.dbc if rec else None,
                            j1939_profile=bool(rec and rec.j1939))
    is_csv, header, sep = _open_table(p, name)
    note_input(p)
    sha = _scan_csv(p, name, sep, len(header))[0] if is_csv else _sha256(p)
    if is_long_header(header):
        long_cols = [h for h in header if h.strip().lower() in LONG_COLUMNS]
        # the signal column names signals, which may be numbers (CAN ids)
        frame = _read_frame(p, name, is_csv, header, sep, long_cols, text=True)
        return read_long_table(name, columns, sha256=sha, frame=frame)
    wanted = {s: columns[s] for s in ("time", *LOG_SIGNALS, "gear", "brake")
              if s in columns and columns[s].column in header}
    if "time" not in wanted:
        raise InputError(f"{name}: no time column {columns['time'].column!r}")
    frame = _read_frame(p, name, is_csv, header, sep,
                        list(dict.fromkeys(c.column for c in wanted.values())))
    where = _Where(name, is_csv)
    t = _numeric(frame[wanted["time"].column], name, wanted["time"].column, where) \
        * wanted["time"].factor
    chans = {s: Channel(s, t, _numeric(frame[c.column], name, c.column, where) * c.factor,
                        f"column {c.column!r} ({c.unit})")
             for s, c in wanted.items() if s != "time"}
    return Drive(name, sha, chans, [])
