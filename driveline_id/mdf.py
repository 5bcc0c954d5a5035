"""ASAM MDF4 recordings (``.mf4``): decoded channels, or raw CAN frames (J1939 or a DBC).

Three kinds of content, chosen by what the file holds and the options:

* **decoded channels**: one MDF channel per signal, found by the names of the
  column map (``columns: engine_speed: {column: EngSpeed, unit: rpm}``), each on
  its own time base;
* **raw CAN frames with a DBC** (``dbc``): bus-logging groups (``CAN_DataFrame``,
  ASAM MDF bus logging) decoded with :mod:`cantools`; the column map names the
  DBC signals. J1939 DBCs name messages by PGN: a frame matches a message with
  the same identifier, or, for 29-bit identifiers, the same PGN from any sender;
* **raw J1939** (``j1939``): decoded with the public SPN definitions of
  :mod:`driveline_id.j1939`, no DBC needed. Percent torques become Nm with the
  engine's reference torque (EC1, SPN 544, when the recording has it, else the
  vehicle config's ``engine.reference_torque``); the wheel speed comes from the
  wheel-based vehicle speed (CCVS1, SPN 84) and the wheel radius r_w.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any

import numpy as np

from . import j1939
from .atomic import note_input
from .drive import Channel, Drive
from .errors import InputError
from .logs import MDF_SUFFIXES, _check_file, _sha256
from .vehicle import ColumnSpec, Vehicle

MDF_MAGIC = b"MDF     "
#: the most CAN frames read from one recording (about 3 h of a 1000-frame/s J1939 bus)
MAX_FRAMES = 10_000_000
#: signals a J1939 recording provides, and from which SPN
J1939_SOURCES = {
    "engine_speed": "EEC1 SPN 190",
    "transmission_speed": "ETC1 SPN 191",
    "wheel_speed": "CCVS1 SPN 84 / r_w",
    "engine_torque": "EEC1 SPN 513 (+4154) x SPN 544",
    "friction_torque": "EEC3 SPN 514 x SPN 544",
    "gear": "ETC2 SPN 523",
    "brake": "CCVS1 SPN 597",
}


def is_mdf(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an MDF file (by its identification block, or its suffix)."""
    p = Path(path)
    if p.suffix.lower() in MDF_SUFFIXES:
        return True
    # only a regular file is opened: reading a FIFO or a device could block
    if not p.is_file():
        return False
    try:
        with open(p, "rb") as fh:
            return fh.read(8) == MDF_MAGIC
    except OSError:
        return False


def read_mdf(path: str | os.PathLike[str], vehicle: Vehicle,
             columns: dict[str, ColumnSpec], *, dbc: str | None = None,
             j1939_profile: bool = False) -> Drive:
    """Read an MDF4 file into a :class:`~driveline_id.drive.Drive`.

    Raises
    ------
    InputError
        For a file that is not a readable MDF4, a raw CAN recording without
        ``dbc`` or ``j1939_profile``, a DBC that lacks a needed signal, a J1939
        recording without reference torque (and none in the config), or a
        decoded recording that lacks a channel.
    """
    name = str(path)
    p = Path(path)
    _check_file(p, name)           # a regular, readable file within the size limit
    note_input(p)
    mdf = _open(p, name)
    try:
        frames = _can_frames(mdf, name)
        sha = _sha256(p)
        if frames is None:
            if dbc or j1939_profile:
                raise InputError(
                    f"{name}: the recording has no raw CAN frames (no CAN_DataFrame group) to "
                    f"decode with {'--dbc' if dbc else '--j1939'}; its channels are read by "
                    f"name without that option.")
            return _decoded_channels(mdf, name, sha, columns)
        if dbc:
            return _dbc_drive(frames, name, sha, dbc, columns)
        if j1939_profile:
            return _j1939_drive(frames, name, sha, vehicle)
        raise InputError(
            f"{name}: the recording holds raw CAN frames ({len(frames[0])} frames); decode "
            f"them as J1939 with --j1939, or with a DBC file (--dbc FILE).")
    finally:
        mdf.close()


def _open(p: Path, name: str) -> Any:
    import gc
    import sys

    from asammdf import MDF

    error = None
    hook = sys.unraisablehook
    # a damaged file leaves a half-built reader whose destructor complains on stderr
    sys.unraisablehook = lambda *_: None
    try:
        try:
            with open(p, "rb") as fh:
                head = fh.read(64)
            if head[:8] != MDF_MAGIC:
                raise ValueError("no MDF identification block at the start")
            return MDF(str(p))
        except Exception as exc:     # asammdf raises many kinds on a damaged file
            error = f"{type(exc).__name__}: {str(exc)[:200]}"
        gc.collect()
    finally:
        sys.unraisablehook = hook
    raise InputError(f"{name}: not a readable MDF4 file ({error}); check that the recording "
                     f"was closed properly by the logger, or export it again.")


def _decoded_channels(mdf: Any, name: str, sha: str,
                      columns: dict[str, ColumnSpec]) -> Drive:
    have = list(mdf.channels_db)
    chans = {}
    for sig in (*j1939_signals(), "time"):
        if sig == "time":
            continue
        spec = columns.get(sig)
        if spec is None:
            continue
        if spec.column not in mdf.channels_db:
            if sig in ("gear", "brake"):     # optional signals
                continue
            close = difflib.get_close_matches(spec.column, have, n=3, cutoff=0.5)
            hint = f" (similar: {', '.join(close)})" if close else ""
            raise InputError(
                f"{name}: no channel {spec.column!r} for {sig.replace('_', ' ')}{hint}; map "
                f"the recording's channel name in a column map (--columns FILE). Channels: "
                f"{', '.join(have[:30])}{' ...' if len(have) > 30 else ''}.")
        s = mdf.get(spec.column)
        values = np.asarray(s.samples, dtype=float) * spec.factor
        chans[sig] = Channel(sig, np.asarray(s.timestamps, float), values,
                             f"channel {spec.column!r} ({spec.unit})")
    return Drive(name, sha, chans, [f"decoded MDF4 channels: {len(chans)} signals"])


def j1939_signals() -> tuple[str, ...]:
    return tuple(J1939_SOURCES)


# --------------------------------------------------------------------------------------
# raw CAN
# --------------------------------------------------------------------------------------
def _can_frames(mdf: Any, name: str) -> tuple | None:
    """(times, ids, extended, data, error) of all CAN frames, or None without bus logging."""
    db = mdf.channels_db
    if "CAN_DataFrame.ID" not in db:
        return None
    ts, ids, ext, data = [], [], [], []
    for group, _ in db["CAN_DataFrame.ID"]:
        sid = mdf.get("CAN_DataFrame.ID", group=group)
        t = np.asarray(sid.timestamps, float)
        raw_id = np.asarray(sid.samples).astype(np.int64)
        if "CAN_DataFrame.IDE" in db:
            ide = np.asarray(mdf.get("CAN_DataFrame.IDE", group=group).samples).astype(bool)
        else:
            ide = raw_id > 0x7FF
        # loggers that flag an extended identifier in bit 31
        ide = ide | (raw_id & 0x80000000 != 0)
        raw_id = raw_id & 0x1FFFFFFF
        payload = np.asarray(mdf.get("CAN_DataFrame.DataBytes", group=group).samples)
        if "CAN_DataFrame.DataLength" in db:
            n = np.asarray(mdf.get("CAN_DataFrame.DataLength", group=group).samples).astype(int)
        elif "CAN_DataFrame.DLC" in db:
            n = np.asarray(mdf.get("CAN_DataFrame.DLC", group=group).samples).astype(int)
        else:
            n = np.full(t.size, payload.shape[1] if payload.ndim == 2 else 8)
        ts.append(t)
        ids.append(raw_id)
        ext.append(ide)
        data.extend(bytes(row[:k]) for row, k in zip(payload, n, strict=True))
        if sum(a.size for a in ts) > MAX_FRAMES:
            raise InputError(f"{name}: more than {MAX_FRAMES} CAN frames; cut the recording "
                             f"into shorter files.")
    t = np.concatenate(ts)
    err_t = []
    if "CAN_ErrorFrame.ID" in db or "CAN_ErrorFrame" in db:
        key = "CAN_ErrorFrame.ID" if "CAN_ErrorFrame.ID" in db else "CAN_ErrorFrame"
        for group, _ in db[key]:
            err_t.append(np.asarray(mdf.get(key, group=group).timestamps, float))
    n_err = int(sum(a.size for a in err_t))
    ids_all = np.concatenate(ids)
    ext_all = np.concatenate(ext)
    order = np.argsort(t, kind="stable")
    data = [data[k] for k in order]
    return t[order], ids_all[order], ext_all[order], data, n_err


def _j1939_drive(frames: tuple, name: str, sha: str, vehicle: Vehicle) -> Drive:
    t, ids, ext, data, n_err = frames
    rec = j1939.decode(t, ids, data, extended=ext)
    if n_err:
        rec.counts["error frames"] += n_err
    s = rec.signals
    used = ("engine_speed", "transmission_output_shaft_speed", "wheel_based_vehicle_speed",
            "actual_engine_percent_torque", "nominal_friction_percent_torque")
    if not any(k in s for k in used):
        raise InputError(
            f"{name}: none of the J1939 messages drvid reads (EEC1, EEC3, ETC1, CCVS1) is in "
            f"the recording's {rec.counts['frames']} frames; " + "; ".join(rec.summary()[-1:])
            + ". Check the bus channel, or decode with a DBC (--dbc FILE).")
    ref_note = ""
    if "engine_reference_torque" in s:
        ref = float(np.median(s["engine_reference_torque"].value))
        ref_note = (f"reference torque {ref:g} Nm from EC1 (SPN 544, SA "
                    f"0x{s['engine_reference_torque'].source_address:02X})")
    elif vehicle.reference_torque or not ({"actual_engine_percent_torque",
                                            "nominal_friction_percent_torque"} & set(s)):
        ref = float(vehicle.reference_torque or 0.0)
        ref_note = (f"reference torque {ref:g} Nm from the vehicle config "
                    f"(engine.reference_torque; the recording has no EC1)" if ref else "")
    else:
        raise InputError(
            f"{name}: the J1939 recording has no engine reference torque (EC1, SPN 544, sent "
            f"by transport protocol BAM) and the vehicle config {vehicle.name!r} states none; "
            f"percent torques cannot be turned into Nm. Add 'engine: {{reference_torque: NM}}' "
            f"to the vehicle config (--vehicle FILE).")
    chans: dict[str, Channel] = {}

    def add(sig: str, spn: str, factor: float) -> None:
        if spn in s:
            chans[sig] = Channel(sig, s[spn].time, s[spn].value * factor,
                                 f"{J1939_SOURCES[sig]}, SA 0x{s[spn].source_address:02X}")

    add("engine_speed", "engine_speed", j1939.RPM)
    add("transmission_speed", "transmission_output_shaft_speed", j1939.RPM)
    add("wheel_speed", "wheel_based_vehicle_speed", j1939.KMH / vehicle.truck["r_w"])
    add("gear", "transmission_current_gear", 1.0)
    add("brake", "brake_switch", 1.0)
    add("friction_torque", "nominal_friction_percent_torque", ref / 100.0)
    if "actual_engine_percent_torque" in s:
        tq = s["actual_engine_percent_torque"]
        pct = tq.value.copy()
        frac = s.get("actual_engine_percent_torque_fraction")
        if frac is not None and frac.source_address == tq.source_address:
            # the fractional part travels in the same frame: same instants
            k = np.searchsorted(frac.time, tq.time)
            hit = (k < frac.time.size) & (frac.time[np.minimum(k, frac.time.size - 1)]
                                           == tq.time)
            pct[hit] += frac.value[k[hit]]
        chans["engine_torque"] = Channel("engine_torque", tq.time, pct * ref / 100.0,
                                         f"{J1939_SOURCES['engine_torque']}, SA "
                                         f"0x{tq.source_address:02X}")
    notes = ["raw J1939 frames decoded with the public SPN definitions", ref_note,
             *rec.summary()]
    if rec.others:
        notes.append("other senders ignored: " + ", ".join(
            f"{k} from SA " + "/".join(f"0x{a:02X}" for a in v) for k, v in rec.others.items()))
    return Drive(name, sha, chans, notes)


def _dbc_drive(frames: tuple, name: str, sha: str, dbc: str,
               columns: dict[str, ColumnSpec]) -> Drive:
    import cantools

    try:
        db = cantools.database.load_file(dbc, strict=False)
    except FileNotFoundError:
        raise InputError(f"{dbc}: no such DBC file") from None
    except Exception as exc:
        raise InputError(f"{dbc}: not a readable DBC file ({str(exc)[:200]})") from None
    by_signal = {sig.name: msg for msg in db.messages for sig in msg.signals}
    wanted = {}
    for sig in j1939_signals():
        spec = columns.get(sig)
        if spec is None:
            continue
        if spec.column not in by_signal:
            if sig in ("gear", "brake"):     # optional signals
                continue
            close = difflib.get_close_matches(spec.column, list(by_signal), n=3, cutoff=0.5)
            hint = f" (similar: {', '.join(close)})" if close else ""
            raise InputError(
                f"{dbc}: the DBC defines no signal {spec.column!r} for "
                f"{sig.replace('_', ' ')}{hint}; name the DBC's signal in a column map "
                f"(--columns FILE, '{sig}: {{column: NAME, unit: UNIT}}').")
        wanted[sig] = (spec, by_signal[spec.column])
    t, ids, ext, data, n_err = frames
    exact = {m.frame_id: m for m in db.messages}
    by_pgn = {j1939.split_id(m.frame_id)[0]: m for m in db.messages if m.is_extended_frame}
    per_msg: dict[int, list[int]] = {}
    for k, (i, e) in enumerate(zip(ids, ext, strict=True)):
        m = exact.get(int(i)) or (by_pgn.get(j1939.split_id(int(i))[0]) if e else None)
        if m is not None:
            per_msg.setdefault(m.frame_id, []).append(k)
    chans = {}
    skipped = 0
    for sig, (spec, msg) in wanted.items():
        rows = per_msg.get(msg.frame_id, [])
        tt, vv = [], []
        for k in rows:
            d = data[k]
            if len(d) < msg.length:
                skipped += 1
                continue
            try:
                v = msg.decode(d, decode_choices=False)[spec.column]
            except Exception:
                skipped += 1
                continue
            tt.append(t[k])
            vv.append(float(v))
        chans[sig] = Channel(sig, np.asarray(tt), np.asarray(vv) * spec.factor,
                             f"DBC signal {spec.column!r} in {msg.name} ({spec.unit})")
    notes = [f"raw CAN frames decoded with {dbc}",
             *(f"{s}: {len(c)} values" for s, c in chans.items())]
    if skipped or n_err:
        notes.append(f"skipped: {skipped} frames that did not decode, {n_err} error frames")
    return Drive(name, sha, chans, notes)
