"""J1939 decoding: identifiers, SPN placement and scaling, not-available values, BAM."""

from __future__ import annotations

import numpy as np
import pytest

from driveline_id import j1939 as j


def test_identifiers_split_into_pgn_and_source_address():
    # EEC1 from the engine (SA 0) at priority 3: the well-known 0x0CF00400
    assert j.make_id(61444, 0x00, priority=3) == 0x0CF00400
    assert j.split_id(0x0CF00400) == (61444, 0x00, 255)
    # CCVS1 from the body controller (SA 0x17)
    assert j.split_id(0x18FEF117) == (65265, 0x17, 255)
    # a PDU1 message: the PS byte is a destination, not part of the PGN (TP.CM to 0xFF)
    assert j.split_id(0x1CECFF00) == (60416, 0x00, 0xFF)
    assert j.split_id(0x18EA0021)[0] == 59904            # request, to SA 0 from 0x21


def test_spn_placement_and_scaling_follow_j1939_71():
    # EEC1: byte 3 torque 1 %/bit -125; bytes 4-5 speed 0.125 rpm/bit little-endian
    data = bytes([0xF0 | 0x3, 0x7D, 0x7D + 42, 0x80, 0x25, 0xFF, 0xFF, 0xFF])
    rec = j.decode([0.0], [0x0CF00400], [data])
    s = rec.signals
    assert s["engine_speed"].value[0] == pytest.approx(0x2580 * 0.125)       # 1200 rpm
    assert s["actual_engine_percent_torque"].value[0] == 42.0
    # the high nibble of byte 1 (0xF) is out of SPN 4154's range 0-7: not available
    assert "actual_engine_percent_torque_fraction" not in s
    assert rec.counts["not available"] == 1
    # CCVS1 wheel-based speed 1/256 km/h per bit in bytes 2-3
    v = j.encode(65265, {"wheel_based_vehicle_speed": 72.5})
    assert v[1:3] == int(72.5 * 256).to_bytes(2, "little")
    r = j.decode([1.0], [0x18FEF117], [v])
    assert r.signals["wheel_based_vehicle_speed"].value[0] == pytest.approx(72.5)
    assert r.signals["wheel_based_vehicle_speed"].source_address == 0x17


@pytest.mark.parametrize("name,pgn,value", [
    ("nominal_friction_percent_torque", 65247, 7.0),
    ("transmission_output_shaft_speed", 61442, 1834.625),
    ("transmission_current_gear", 61445, -1.0),
    ("front_axle_speed", 65215, 63.25),
    ("actual_engine_percent_torque_fraction", 61444, 0.625),
])
def test_encode_and_decode_are_inverse(name, pgn, value):
    rec = j.decode([0.5], [j.make_id(pgn, 0x03)], [j.encode(pgn, {name: value})])
    assert rec.signals[name].value[0] == pytest.approx(value)
    # every other field of the message was sent as "not available"
    others = [s for s in j.SPNS.values() if s.pgn == pgn and s.name != name]
    assert rec.counts["not available"] == len(others)


def test_not_available_error_frames_short_frames_and_11_bit_ids_are_counted_not_decoded():
    good = j.encode(61444, {"engine_speed": 800.0, "actual_engine_percent_torque": 10.0})
    na_speed = j.encode(61444, {"actual_engine_percent_torque": 10.0})     # speed 0xFFFF
    err_speed = bytearray(good)
    err_speed[3:5] = (0xFE00).to_bytes(2, "little")                      # error indicator
    ids = [0x0CF00400] * 5 + [0x123]
    data = [good, na_speed, bytes(err_speed), good[:6], good, good]
    rec = j.decode(np.arange(6) * 0.01, ids, data,
                   error=[False, False, False, False, True, False])
    assert list(rec.signals["engine_speed"].time) == [0.0]
    assert list(rec.signals["actual_engine_percent_torque"].time) == [0.0, 0.01, 0.02]
    c = rec.counts
    assert c["frames"] == 6 and c["error frames"] == 1 and c["wrong length"] == 1
    assert c["not J1939 (11-bit identifier)"] == 1
    assert c["not available"] >= 2
    text = "\n".join(rec.summary())
    assert "1 wrong length" in text and "1 error frames" in text


def test_reference_torque_arrives_by_bam_and_is_reassembled_per_sender():
    ec1 = j.encode(65251, {"engine_reference_torque": 2400.0}, length=39)
    frames = j.bam_frames(65251, ec1, 0x00)
    assert len(frames) == 1 + 6                                  # 39 bytes in 6 packets
    other = j.bam_frames(65251, j.encode(65251, {"engine_reference_torque": 1800.0},
                                         length=39), 0x01)
    # the two senders' packets interleave on the bus
    seq = [frames[0], other[0]] + [f for pair in zip(frames[1:], other[1:], strict=True)
                                   for f in pair]
    rec = j.decode(np.arange(len(seq)) * 0.05, [f[0] for f in seq], [f[1] for f in seq])
    ref = rec.signals["engine_reference_torque"]
    assert ref.value[0] in (2400.0, 1800.0)
    assert rec.others["engine_reference_torque"]
    # a lost packet: the message is dropped and counted, not decoded from a gap
    broken = frames[:3] + frames[4:]
    rec = j.decode(np.arange(len(broken)) * 0.05, [f[0] for f in broken],
                   [f[1] for f in broken])
    assert "engine_reference_torque" not in rec.signals
    assert rec.counts["incomplete multi-packet message"] == 1


def test_the_busiest_sender_of_a_signal_is_used_and_the_others_listed():
    d = j.encode(65265, {"wheel_based_vehicle_speed": 50.0})
    ids = [0x18FEF117] * 5 + [0x18FEF121] * 2
    rec = j.decode(np.arange(7) * 0.1, ids, [d] * 7)
    assert rec.signals["wheel_based_vehicle_speed"].source_address == 0x17
    assert rec.others["wheel_based_vehicle_speed"] == [0x21]
