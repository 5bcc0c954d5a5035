"""A simulated drive recorded the way a truck's CAN logger records it: raw J1939 frames.

Every message is sent by its ECU at its own period, with a few tenths of a
millisecond of jitter and its own start, and carries its signals at the J1939-71
resolution (:mod:`driveline_id.j1939`). The speeds are the sensors' readings at
each message's instant (the cog-wheel model of :mod:`driveline_id.synthetic`),
the torques percentages of the reference torque, which EC1 broadcasts by the
transport protocol (BAM) every few seconds.

==========  ===  =========  ==================================================
message     SA   period     signals
==========  ===  =========  ==================================================
EEC1        00   20 ms      engine speed, actual percent torque (+ fraction)
EEC3        00   250 ms     nominal friction percent torque
EC1 (BAM)   00   5 s        engine reference torque
ETC1        03   10 ms      transmission output shaft speed
ETC2        03   100 ms     current gear
CCVS1       17   100 ms     wheel-based vehicle speed (wheel speed x r_w)
==========  ===  =========  ==================================================
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from . import j1939
from .atomic import atomic_write
from .synthetic import DriveSpec, simulate_drive
from .vehicle import Vehicle, load_vehicle

#: ECU source addresses (J1939-81 preferred addresses)
SA_ENGINE = 0x00
SA_TRANSMISSION = 0x03
SA_BODY = 0x17
#: default engine reference torque [Nm] (SPN 544)
DEFAULT_REFERENCE_TORQUE = 2400.0


@dataclass(frozen=True)
class Message:
    """One periodic message of the recording."""

    pgn: int
    sa: int
    period: float          # s
    priority: int = 6


SCHEDULE = (
    Message(61444, SA_ENGINE, 0.020, 3),        # EEC1
    Message(65247, SA_ENGINE, 0.250),           # EEC3
    Message(61442, SA_TRANSMISSION, 0.010, 3),  # ETC1
    Message(61445, SA_TRANSMISSION, 0.100),     # ETC2
    Message(65265, SA_BODY, 0.100),             # CCVS1
)
EC1_PERIOD = 5.0           # s
JITTER = 0.0005            # s, uniform +-


def _instants(period: float, duration: float, rng: np.random.Generator) -> np.ndarray:
    start = rng.uniform(0.0, period)
    n = int((duration - start) / period) + 1
    t = start + period * np.arange(max(n, 0)) + rng.uniform(-JITTER, JITTER, size=max(n, 0))
    return np.sort(t[(t >= 0.0) & (t <= duration)])


def record_j1939(spec: DriveSpec, vehicle: Vehicle | str | None = None,
                 reference_torque: float = DEFAULT_REFERENCE_TORQUE,
                 send_reference: bool = True) -> tuple[list[tuple[float, int, bytes]], dict]:
    """Simulate ``spec`` and record it as raw J1939 frames.

    Returns
    -------
    frames
        ``(time [s], 29-bit identifier, data bytes)`` in time order.
    truth
        The simulation's truth (as :func:`driveline_id.synthetic.synthesize`),
        with the recording's settings under ``synthetic.recording``.
    """
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    run = simulate_drive(spec, veh)
    duration = float(run.t_log[-1])
    rng = np.random.default_rng(np.random.SeedSequence([int(spec.seed), 1939]))
    frames: list[tuple[float, int, bytes]] = []
    r_w = veh.truck["r_w"]
    ref = float(reference_torque)
    for msg in SCHEDULE:
        t = _instants(msg.period, duration, rng)
        can_id = j1939.make_id(msg.pgn, msg.sa, msg.priority)
        if msg.pgn == 61444:
            rpm = run.logged("engine_speed", t) / j1939.RPM
            pct = np.round(run.engine_torque(t) / ref * 100.0 / 0.125) * 0.125
            whole = np.floor(pct)
            rows = [j1939.encode(61444, {"engine_speed": a, "actual_engine_percent_torque": b,
                                         "actual_engine_percent_torque_fraction": c})
                    for a, b, c in zip(rpm, whole, pct - whole, strict=True)]
        elif msg.pgn == 65247:
            pct = run.friction_torque(t) / ref * 100.0
            rows = [j1939.encode(65247, {"nominal_friction_percent_torque": v}) for v in pct]
        elif msg.pgn == 61442:
            rpm = run.logged("transmission_speed", t) / j1939.RPM
            rows = [j1939.encode(61442, {"transmission_output_shaft_speed": v}) for v in rpm]
        elif msg.pgn == 61445:
            rows = [j1939.encode(61445, {"transmission_current_gear": float(spec.gear)})] * t.size
        else:
            kmh = run.logged("wheel_speed", t) * r_w / j1939.KMH
            rows = [j1939.encode(65265, {"wheel_based_vehicle_speed": v}) for v in kmh]
        frames.extend((float(a), can_id, d) for a, d in zip(t, rows, strict=True))
    if send_reference:
        ec1 = j1939.encode(65251, {"engine_reference_torque": ref}, length=39)
        for t0 in np.arange(rng.uniform(0.0, 1.0), duration, EC1_PERIOD):
            for k, (can_id, d) in enumerate(j1939.bam_frames(65251, ec1, SA_ENGINE)):
                # J1939-21: 50-200 ms between the packets of a BAM
                frames.append((float(t0 + 0.05 * k), can_id, d))
    frames = [f for f in frames if f[0] <= duration]
    frames.sort(key=lambda f: f[0])
    truth = run.truth
    truth.setdefault("synthetic", {})["recording"] = {
        "format": "mf4, raw J1939 frames", "reference_torque_Nm": ref,
        "reference_sent": bool(send_reference),
        "messages": {j1939.MESSAGES[m.pgn]: f"{1000 * m.period:g} ms, SA 0x{m.sa:02X}"
                     for m in SCHEDULE},
    }
    return frames, truth


def write_can_mf4(path: str | os.PathLike[str], frames: list[tuple[float, int, bytes]]) -> None:
    """Write CAN frames as an ASAM MDF4 bus-logging file (a ``CAN_DataFrame`` group), atomically."""
    from asammdf import MDF, Signal

    dtype = np.dtype([("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"),
                      ("CAN_DataFrame.IDE", "<u1"), ("CAN_DataFrame.DLC", "<u1"),
                      ("CAN_DataFrame.DataLength", "<u1"),
                      ("CAN_DataFrame.DataBytes", "(8,)u1")])
    arr = np.zeros(len(frames), dtype=dtype)
    arr["CAN_DataFrame.BusChannel"] = 1
    arr["CAN_DataFrame.ID"] = [f[1] for f in frames]
    arr["CAN_DataFrame.IDE"] = 1
    n = np.array([len(f[2]) for f in frames], dtype=np.uint8)
    arr["CAN_DataFrame.DLC"] = n
    arr["CAN_DataFrame.DataLength"] = n
    payload = np.zeros((len(frames), 8), dtype=np.uint8)
    for k, f in enumerate(frames):
        payload[k, :len(f[2])] = np.frombuffer(f[2], dtype=np.uint8)
    arr["CAN_DataFrame.DataBytes"] = payload
    t = np.array([f[0] for f in frames], dtype=float)

    def write(tmp: str) -> None:
        mdf = MDF(version="4.10")
        mdf.append([Signal(arr, t, name="CAN_DataFrame")], acq_name="CAN1",
                   comment="J1939 bus, raw frames")
        _save(mdf, tmp)

    atomic_write(path, write)


def _save(mdf, tmp: str) -> None:
    """Save to ``tmp`` exactly (asammdf gives a name without .mf4 that suffix)."""
    named = tmp + ".mf4"
    try:
        mdf.save(named, overwrite=True)
    finally:
        mdf.close()
    os.replace(named, tmp)


def write_channels_mf4(path: str | os.PathLike[str],
                       channels: dict[str, tuple[np.ndarray, np.ndarray, str]]) -> None:
    """Write decoded signals (name -> (time, values, unit)), each on its own time base."""
    from asammdf import MDF, Signal

    def write(tmp: str) -> None:
        mdf = MDF(version="4.10")
        for name, (t, v, unit) in channels.items():
            mdf.append([Signal(np.asarray(v, float), np.asarray(t, float), name=name,
                               unit=unit)], acq_name=name)
        _save(mdf, tmp)

    atomic_write(path, write)
