"""SAE J1939 decoding of raw CAN frames: the signals a driveline fit needs, without a DBC.

A J1939 message is identified by its parameter group number (PGN), carried in the
29-bit CAN identifier with the sender's source address (SA); each signal (a
suspect parameter number, SPN) sits at a fixed place in the data bytes with a
resolution and an offset, all public in SAE J1939-71. This module knows the SPNs
drvid uses:

==========  =====  ==========================================  =========================
message     PGN    SPN: signal                                 encoding
==========  =====  ==========================================  =========================
EEC1        61444  190 engine speed                             bytes 4-5, 0.125 rpm/bit
EEC1        61444  513 actual engine percent torque             byte 3, 1 %/bit, -125 %
EEC1        61444  4154 its fractional part (where sent)        byte 1 bits 5-8, 0.125 %/bit
EEC3        65247  514 nominal friction percent torque          byte 1, 1 %/bit, -125 %
EC1         65251  544 engine reference torque                  bytes 20-21, 1 Nm/bit
ETC1        61442  191 transmission output shaft speed          bytes 2-3, 0.125 rpm/bit
ETC2        61445  523 transmission current gear                byte 4, 1/bit, -125
CCVS1       65265  84 wheel-based vehicle speed                 bytes 2-3, 1/256 km/h/bit
CCVS1       65265  597 brake switch                             byte 4 bits 5-6, 1 = pressed
EBC2        65215  904 front axle speed                         bytes 1-2, 1/256 km/h/bit
==========  =====  ==========================================  =========================

EC1 is 39 bytes long and travels as a broadcast multi-packet message (transport
protocol BAM: a TP.CM announcement, PGN 60416, then TP.DT packets, PGN 60160,
seven bytes each), reassembled here per source address.

What is not data is counted and skipped, never decoded: frames whose length is
shorter than their message, error frames, 11-bit (non-J1939) identifiers, and
"not available" or "error" values (a one-byte field above 0xFA, a two-byte field
above 0xFAFF, a four-bit field above its range).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

RPM = 2.0 * np.pi / 60.0          # rad/s per rpm
KMH = 1.0 / 3.6                   # m/s per km/h

#: TP.CM (connection management) and TP.DT (data transfer) of the transport protocol
PGN_TP_CM = 60416
PGN_TP_DT = 60160
TP_BAM = 32                       # TP.CM control byte of a broadcast announce message
#: the most a BAM may carry (J1939-21: 255 packets of 7 bytes)
TP_MAX_BYTES = 1785


@dataclass(frozen=True)
class Spn:
    """Where one signal sits in its message and how it is scaled.

    ``start_byte`` counts from 1 as J1939-71 does; ``start_bit`` counts the bits
    of that byte from 0 (least significant); fields of 16 bits are little-endian.
    The physical value is ``raw * resolution + offset`` in ``unit``; a raw value
    above ``max_raw`` is "not available" or "error".
    """

    number: int
    name: str
    pgn: int
    start_byte: int
    bits: int
    resolution: float
    offset: float
    unit: str
    start_bit: int = 0

    @property
    def max_raw(self) -> int:
        # J1939-71: the top of a field's range signals error / not available
        # a two-bit state: 00 off, 01 on, 10 error, 11 not available
        return {2: 1, 4: 0xA, 8: 0xFA, 16: 0xFAFF}.get(self.bits, (1 << self.bits) - 2)

    @property
    def end_byte(self) -> int:
        return self.start_byte + (self.start_bit + self.bits - 1) // 8

    def raw(self, data: bytes) -> int:
        """The field's raw value from a message's data bytes."""
        b0 = self.start_byte - 1
        n = self.end_byte - self.start_byte + 1
        word = int.from_bytes(data[b0:b0 + n], "little")
        return (word >> self.start_bit) & ((1 << self.bits) - 1)


#: the signals drvid reads, by name
SPNS: dict[str, Spn] = {s.name: s for s in (
    Spn(190, "engine_speed", 61444, 4, 16, 0.125, 0.0, "rpm"),
    Spn(513, "actual_engine_percent_torque", 61444, 3, 8, 1.0, -125.0, "%"),
    Spn(4154, "actual_engine_percent_torque_fraction", 61444, 1, 4, 0.125, 0.0, "%",
        start_bit=4),
    Spn(514, "nominal_friction_percent_torque", 65247, 1, 8, 1.0, -125.0, "%"),
    Spn(544, "engine_reference_torque", 65251, 20, 16, 1.0, 0.0, "Nm"),
    Spn(191, "transmission_output_shaft_speed", 61442, 2, 16, 0.125, 0.0, "rpm"),
    Spn(523, "transmission_current_gear", 61445, 4, 8, 1.0, -125.0, ""),
    Spn(84, "wheel_based_vehicle_speed", 65265, 2, 16, 1.0 / 256.0, 0.0, "km/h"),
    Spn(597, "brake_switch", 65265, 4, 2, 1.0, 0.0, "", start_bit=4),
    Spn(904, "front_axle_speed", 65215, 1, 16, 1.0 / 256.0, 0.0, "km/h"),
)}
# SPN 4154 is a 4-bit field whose valid values are 0-7 (0-0.875 %)
_FRACTION_MAX_RAW = 7

#: the shortest valid message (single-frame messages are 8 bytes long; EC1's length has
#: grown between versions of J1939-71, so only the bytes used are required)
MESSAGE_BYTES = {65251: 21}

#: message names, for reports
MESSAGES = {61444: "EEC1", 65247: "EEC3", 65251: "EC1", 61442: "ETC1", 61445: "ETC2",
            65265: "CCVS1", 65215: "EBC2"}


def split_id(can_id: int) -> tuple[int, int, int]:
    """(PGN, source address, destination) of a 29-bit J1939 identifier.

    A PDU1 message (PDU format < 240) carries a destination address in its PDU
    specific byte, which is not part of the PGN; a PDU2 message is broadcast
    (destination 255) and the byte belongs to the PGN.
    """
    sa = can_id & 0xFF
    ps = (can_id >> 8) & 0xFF
    pf = (can_id >> 16) & 0xFF
    dp = (can_id >> 24) & 0x3            # extended data page and data page
    if pf < 240:
        return (dp << 16) | (pf << 8), sa, ps
    return (dp << 16) | (pf << 8) | ps, sa, 255


def make_id(pgn: int, sa: int, priority: int = 6, destination: int = 255) -> int:
    """The 29-bit identifier of message ``pgn`` from ``sa`` (the inverse of :func:`split_id`)."""
    pf = (pgn >> 8) & 0xFF
    ps = destination if pf < 240 else pgn & 0xFF
    return ((priority & 0x7) << 26) | (((pgn >> 16) & 0x3) << 24) | (pf << 16) | (ps << 8) | sa


@dataclass
class Series:
    """One decoded signal: its own instants, values and sender."""

    name: str
    unit: str
    time: np.ndarray
    value: np.ndarray
    source_address: int


@dataclass
class J1939Recording:
    """What a J1939 recording held: the decoded signals and what was skipped.

    Attributes
    ----------
    signals
        By SPN name (see :data:`SPNS`): the series of the sender that sent the most
        frames of it (a second ECU sending the same PGN is listed in ``others``).
    counts
        Frames seen, decoded, and skipped by reason ("error frame", "not J1939
        (11-bit identifier)", "wrong length", "not available").
    others
        SPN name -> source addresses of other senders, ignored.
    """

    signals: dict[str, Series] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    others: dict[str, list[int]] = field(default_factory=dict)

    def summary(self) -> list[str]:
        """One line per signal (name, message, sender, samples, rate) and the skips."""
        out = []
        for name, s in self.signals.items():
            spn = SPNS[name]
            rate = (len(s.time) - 1) / (s.time[-1] - s.time[0]) if len(s.time) > 1 and \
                s.time[-1] > s.time[0] else 0.0
            out.append(f"SPN {spn.number:<5d} {name:<40s} {MESSAGES.get(spn.pgn, spn.pgn)} "
                       f"from SA 0x{s.source_address:02X}: {len(s.time)} values, {rate:.1f} Hz")
        skipped = {k: v for k, v in self.counts.items() if k not in ("frames", "decoded")}
        if skipped:
            out.append("skipped: " + ", ".join(f"{v} {k}" for k, v in sorted(skipped.items())))
        return out


def decode(times: Iterable[float], ids: Iterable[int], data: Iterable[bytes],
           *, extended: Iterable[bool] | None = None,
           error: Iterable[bool] | None = None) -> J1939Recording:
    """Decode raw CAN frames into the J1939 signals of :data:`SPNS`.

    Parameters
    ----------
    times
        Reception instants [s].
    ids
        CAN identifiers (29-bit for J1939).
    data
        Each frame's data bytes, as many as its DLC says.
    extended
        Whether each identifier is extended (29-bit); default: identifiers above
        0x7FF are.
    error
        Whether each frame is an error frame (skipped); default none.
    """
    rec = J1939Recording()
    counts = rec.counts
    by_pgn: dict[int, list[Spn]] = defaultdict(list)
    for spn in SPNS.values():
        by_pgn[spn.pgn].append(spn)
    raw: dict[tuple[str, int], tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
    bam: dict[int, dict] = {}
    ids = list(ids)
    ext = list(extended) if extended is not None else [i > 0x7FF for i in ids]
    err = list(error) if error is not None else [False] * len(ids)
    for t, can_id, d, is_ext, is_err in zip(times, ids, data, ext, err, strict=True):
        counts["frames"] += 1
        if is_err:
            counts["error frames"] += 1
            continue
        if not is_ext:
            counts["not J1939 (11-bit identifier)"] += 1
            continue
        pgn, sa, _ = split_id(int(can_id))
        d = bytes(d)
        if pgn == PGN_TP_CM:
            _bam_announce(bam, sa, d, float(t), counts)
            continue
        if pgn == PGN_TP_DT:
            done = _bam_packet(bam, sa, d, counts)
            if done is not None:
                pgn, d = done
                t = bam.pop(sa)["t"]
            else:
                continue
        spns = by_pgn.get(pgn)
        if not spns:
            continue
        if len(d) < max(MESSAGE_BYTES.get(pgn, 8), max(s.end_byte for s in spns)):
            counts["wrong length"] += 1
            continue
        counts["decoded"] += 1
        for spn in spns:
            r = spn.raw(d)
            limit = _FRACTION_MAX_RAW if spn.number == 4154 else spn.max_raw
            if r > limit:
                counts["not available"] += 1
                continue
            ts, vs = raw[(spn.name, sa)]
            ts.append(float(t))
            vs.append(r * spn.resolution + spn.offset)
    for name in SPNS:
        senders = sorted(((len(v[0]), sa) for (n, sa), v in raw.items() if n == name),
                         reverse=True)
        if not senders:
            continue
        sa = senders[0][1]
        ts, vs = raw[(name, sa)]
        order = np.argsort(np.asarray(ts), kind="stable")
        rec.signals[name] = Series(name, SPNS[name].unit, np.asarray(ts)[order],
                                   np.asarray(vs)[order], sa)
        if len(senders) > 1:
            rec.others[name] = [s for _, s in senders[1:]]
    return rec


def _bam_announce(bam: dict, sa: int, d: bytes, t: float, counts: dict) -> None:
    """A TP.CM frame: a BAM starts a reassembly for its sender (others are ignored)."""
    if len(d) < 8 or d[0] != TP_BAM:
        return
    size = int.from_bytes(d[1:3], "little")
    packets = d[3]
    if size < 9 or size > TP_MAX_BYTES or packets != (size + 6) // 7:
        counts["wrong length"] += 1
        return
    if sa in bam:
        counts["incomplete multi-packet message"] += 1
    bam[sa] = {"size": size, "packets": packets, "pgn": int.from_bytes(d[5:8], "little"),
               "buf": bytearray(), "next": 1, "t": t}


def _bam_packet(bam: dict, sa: int, d: bytes, counts: dict) -> tuple[int, bytes] | None:
    """A TP.DT frame: the message it completes, if it is the last one."""
    st = bam.get(sa)
    if st is None:
        return None
    if len(d) < 8 or d[0] != st["next"]:
        counts["incomplete multi-packet message"] += 1
        del bam[sa]
        return None
    st["buf"] += d[1:8]
    st["next"] += 1
    if st["next"] > st["packets"]:
        return st["pgn"], bytes(st["buf"][:st["size"]])
    return None


# --------------------------------------------------------------------------------------
# encoding (the simulator's recordings and the tests)
# --------------------------------------------------------------------------------------
def encode(pgn: int, values: dict[str, float], length: int = 8) -> bytes:
    """The data bytes of message ``pgn`` carrying ``values`` (SPN name -> physical value);
    fields not given are "not available" (all ones), as J1939 prescribes."""
    buf = bytearray(b"\xff" * length)
    for name, v in values.items():
        spn = SPNS[name]
        if spn.pgn != pgn:
            raise ValueError(f"SPN {spn.number} ({name}) is not in PGN {pgn}")
        limit = _FRACTION_MAX_RAW if spn.number == 4154 else spn.max_raw
        r = int(np.clip(round((v - spn.offset) / spn.resolution), 0, limit))
        b0 = spn.start_byte - 1
        n = spn.end_byte - spn.start_byte + 1
        word = int.from_bytes(buf[b0:b0 + n], "little")
        mask = ((1 << spn.bits) - 1) << spn.start_bit
        word = (word & ~mask) | (r << spn.start_bit)
        buf[b0:b0 + n] = word.to_bytes(n, "little")
    return bytes(buf)


def bam_frames(pgn: int, payload: bytes, sa: int) -> list[tuple[int, bytes]]:
    """The TP.CM (BAM) and TP.DT frames (identifier, data) that broadcast ``payload``."""
    size = len(payload)
    packets = (size + 6) // 7
    cm = bytes([TP_BAM]) + size.to_bytes(2, "little") + bytes([packets, 0xFF]) + \
        pgn.to_bytes(3, "little")
    out = [(make_id(PGN_TP_CM, sa, priority=7), cm)]
    padded = payload + b"\xff" * (packets * 7 - size)
    for k in range(packets):
        out.append((make_id(PGN_TP_DT, sa, priority=7),
                    bytes([k + 1]) + padded[7 * k:7 * k + 7]))
    return out
