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


class _Signals:
    """What the ECUs measure, as functions of the recording's time [s]."""

    def __init__(self, pieces: list[tuple[float, float, object]]) -> None:
        self.pieces = pieces                  # (start, end, source), in time order

    def _eval(self, what: str, t: np.ndarray) -> np.ndarray:
        out = np.full(t.shape, np.nan)
        for a, b, src in self.pieces:
            sel = (t >= a) & (t < b) if b != self.pieces[-1][1] else (t >= a) & (t <= b)
            if sel.any():
                out[sel] = getattr(src, what)(t[sel] - a)
        return out

    def __getattr__(self, what: str):
        return lambda t: self._eval(what, np.asarray(t, dtype=float))


class _RunSource:
    """A simulated stretch in one gear (times relative to its start)."""

    def __init__(self, run, gear: int) -> None:
        self.run, self.gear_value = run, gear

    def engine_speed(self, t):
        return self.run.logged("engine_speed", t)

    def transmission_speed(self, t):
        return self.run.logged("transmission_speed", t)

    def wheel_speed(self, t):
        return self.run.logged("wheel_speed", t)

    def engine_torque(self, t):
        return self.run.engine_torque(t)

    def friction_torque(self, t):
        return self.run.friction_torque(t)

    def gear(self, t):
        return np.full(t.shape, float(self.gear_value))

    def brake(self, t):
        return np.zeros(np.shape(t))


class _OpenClutch:
    """Idle or a gear shift: the clutch is open, the engine runs on its own, the
    speeds move smoothly from where one stretch ends to where the next starts."""

    def __init__(self, duration: float, engine: tuple[float, float], wheel: tuple[float, float],
                 i_f: float, friction: tuple[float, ...], rng: np.random.Generator,
                 gear: float = 0.0) -> None:
        self.T, self.e, self.w, self.i_f = duration, engine, wheel, i_f
        self.friction, self.rng, self.gear_value = friction, rng, gear

    def _blend(self, ends: tuple[float, float], t):
        s = np.clip(t / self.T, 0.0, 1.0)
        return ends[0] + (ends[1] - ends[0]) * 0.5 * (1.0 - np.cos(np.pi * s))

    def engine_speed(self, t):
        return self._blend(self.e, t) + self.rng.normal(0.0, 0.3, np.shape(t))

    def wheel_speed(self, t):
        return np.maximum(self._blend(self.w, t) + self.rng.normal(0.0, 0.005, np.shape(t)),
                          0.0)

    def transmission_speed(self, t):
        return np.maximum(self._blend(self.w, t) * self.i_f
                          + self.rng.normal(0.0, 0.04, np.shape(t)), 0.0)

    def engine_torque(self, t):
        # fuel to hold the engine (idle) or none (a shift): the friction it overcomes
        return self.friction_torque(t) if self.gear_value == 0 and self.e[0] == self.e[1] \
            else np.zeros(np.shape(t))

    def friction_torque(self, t):
        w = self._blend(self.e, t)
        return sum(c * w ** k for k, c in enumerate(self.friction))

    def gear(self, t):
        return np.full(np.shape(t), self.gear_value)

    def brake(self, t):
        # the driver holds the truck on the brake while it idles
        return np.full(np.shape(t), 1.0 if self.gear_value == 0 and self.w[1] == 0 else 0.0)


def _frames(sig: _Signals, duration: float, rng: np.random.Generator, ref: float,
            r_w: float, send_reference: bool) -> list[tuple[float, int, bytes]]:
    """The J1939 frames of :data:`SCHEDULE` (and EC1 by BAM) that carry ``sig``."""
    frames: list[tuple[float, int, bytes]] = []
    for msg in SCHEDULE:
        t = _instants(msg.period, duration, rng)
        can_id = j1939.make_id(msg.pgn, msg.sa, msg.priority)
        if msg.pgn == 61444:
            rpm = sig.engine_speed(t) / j1939.RPM
            pct = np.round(sig.engine_torque(t) / ref * 100.0 / 0.125) * 0.125
            whole = np.floor(pct)
            rows = [j1939.encode(61444, {"engine_speed": a, "actual_engine_percent_torque": b,
                                         "actual_engine_percent_torque_fraction": c})
                    for a, b, c in zip(rpm, whole, pct - whole, strict=True)]
        elif msg.pgn == 65247:
            pct = sig.friction_torque(t) / ref * 100.0
            rows = [j1939.encode(65247, {"nominal_friction_percent_torque": v}) for v in pct]
        elif msg.pgn == 61442:
            rpm = sig.transmission_speed(t) / j1939.RPM
            rows = [j1939.encode(61442, {"transmission_output_shaft_speed": v}) for v in rpm]
        elif msg.pgn == 61445:
            rows = [j1939.encode(61445, {"transmission_current_gear": g}) for g in sig.gear(t)]
        else:
            kmh = sig.wheel_speed(t) * r_w / j1939.KMH
            brake = sig.brake(t)
            rows = [j1939.encode(65265, {"wheel_based_vehicle_speed": v, "brake_switch": b})
                    for v, b in zip(kmh, brake, strict=True)]
        frames.extend((float(a), can_id, d) for a, d in zip(t, rows, strict=True))
    if send_reference:
        ec1 = j1939.encode(65251, {"engine_reference_torque": ref}, length=39)
        for t0 in np.arange(rng.uniform(0.0, 1.0), duration, EC1_PERIOD):
            for k, (can_id, d) in enumerate(j1939.bam_frames(65251, ec1, SA_ENGINE)):
                # J1939-21: 50-200 ms between the packets of a BAM
                frames.append((float(t0 + 0.05 * k), can_id, d))
    frames = [f for f in frames if f[0] <= duration]
    frames.sort(key=lambda f: f[0])
    return frames


def _recording_note(ref: float, send_reference: bool) -> dict:
    return {"format": "mf4, raw J1939 frames", "reference_torque_Nm": ref,
            "reference_sent": bool(send_reference),
            "messages": {j1939.MESSAGES[m.pgn]: f"{1000 * m.period:g} ms, SA 0x{m.sa:02X}"
                         for m in SCHEDULE}}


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
    sig = _Signals([(0.0, duration, _RunSource(run, spec.gear))])
    frames = _frames(sig, duration, rng, float(reference_torque), veh.truck["r_w"],
                     send_reference)
    truth = run.truth
    truth.setdefault("synthetic", {})["recording"] = _recording_note(float(reference_torque),
                                                                    send_reference)
    return frames, truth


#: a whole drive: idle, then stretches in these gears joined by shifts
DRIVE_GEARS = (2, 3, 4, 5, 6, 5)
IDLE_SPEED = 63.0          # rad/s, 600 rpm
SHIFT_SECONDS = 1.5
IDLE_SECONDS = 8.0
LAUNCH_SECONDS = 4.0


def record_whole_drive(gears: tuple[int, ...] = DRIVE_GEARS, seed: int = 0,
                       stretch: float = 40.0, model: str = "model1",
                       values: dict | None = None, vehicle: Vehicle | str | None = None,
                       reference_torque: float = DEFAULT_REFERENCE_TORQUE
                       ) -> tuple[list[tuple[float, int, bytes]], dict]:
    """A whole test drive as raw J1939 frames: idle, a launch, stretches in ``gears``
    (each a simulated drive of ``stretch`` seconds), shifts with the clutch open.

    The launch (clutch slipping: engine and wheel speeds not in the gear's ratio) and
    the shifts (the current gear 0, neutral, while the speeds move to the next
    stretch's) join the stretches; only the stretches follow the driveline model.
    The truth lists each stretch (``segments``: start, end, gear, its lumped
    parameters) besides the physical set.
    """
    veh = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1939, 2]))
    spec0 = DriveSpec(model=model)
    pieces: list[tuple[float, float, object]] = []
    segs = []
    t = 0.0
    runs = []
    for k, g in enumerate(gears):
        spec = DriveSpec(model=model, gear=g, duration=stretch, seed=int(seed) * 100 + k,
                         values=values)
        runs.append((g, simulate_drive(spec, veh)))
    i_f = veh.i_f
    # idle: standing, neutral; launch: gear engaged, clutch slipping to the first stretch
    g0, r0 = runs[0]
    w0 = float(r0.shafts["wheel_speed"][0])
    e0 = float(r0.shafts["engine_speed"][0])
    pieces.append((t, t + IDLE_SECONDS, _OpenClutch(IDLE_SECONDS, (IDLE_SPEED, IDLE_SPEED),
                                                     (0.0, 0.0), i_f, spec0.friction, rng)))
    t += IDLE_SECONDS
    pieces.append((t, t + LAUNCH_SECONDS, _OpenClutch(LAUNCH_SECONDS, (IDLE_SPEED * 1.4, e0),
                                                       (0.0, w0), i_f, spec0.friction, rng,
                                                       gear=float(g0))))
    t += LAUNCH_SECONDS
    for k, (g, run) in enumerate(runs):
        d = float(run.t_log[-1])
        pieces.append((t, t + d, _RunSource(run, g)))
        segs.append({"gear": g, "start": round(t, 3), "end": round(t + d, 3),
                     "parameters": {n: v["value"] for n, v in run.truth["parameters"].items()},
                     "load": run.truth["load"]["value"]})
        t += d
        if k + 1 < len(runs):
            nxt = runs[k + 1][1]
            e = (float(run.shafts["engine_speed"][-1]), float(nxt.shafts["engine_speed"][0]))
            w = (float(run.shafts["wheel_speed"][-1]), float(nxt.shafts["wheel_speed"][0]))
            pieces.append((t, t + SHIFT_SECONDS, _OpenClutch(SHIFT_SECONDS, e, w, i_f,
                                                              spec0.friction, rng)))
            t += SHIFT_SECONDS
    frames = _frames(_Signals(pieces), t, rng, float(reference_torque), veh.truck["r_w"], True)
    truth = dict(runs[0][1].truth)
    truth["segments"] = segs
    truth["synthetic"] = {**truth.get("synthetic", {}), "seed": int(seed),
                          "drive": {"gears": list(gears), "stretch_s": stretch,
                                    "idle_s": IDLE_SECONDS, "launch_s": LAUNCH_SECONDS,
                                    "shift_s": SHIFT_SECONDS},
                          "recording": _recording_note(float(reference_torque), True)}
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
