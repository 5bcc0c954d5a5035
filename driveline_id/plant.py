"""Plant configs of any two-inertia driveline (``kind: bench``), besides trucks.

A truck config (:mod:`driveline_id.vehicle`, ``kind: truck``, the default) describes
the thesis's truck: road-load constants, gears, a physical split of every inertia.
A bench config describes a two-inertia driveline with nothing about roads: the
first inertia J1 (the motor side) and the second J2 (the load side), the shaft
(k, c) between them, one ratio i (1 for a direct coupling), viscous and
optionally Coulomb friction, the speed sensors, the speeds' plausible range
(signed: a bench may reverse) and the scale of the logged input (a motor current
in A times the torque constant in N m/A gives the torque in N m).

The bench is Model 1 with i_t = i and i_f = 1: x = (theta_1/i - theta_2,
theta_1 dot, theta_2 dot), the same right-hand side (2.25)-(2.26) as the truck's.
Internally it becomes a :class:`~driveline_id.vehicle.Vehicle` whose physical set
puts J1 in J_m, J2 in J_w, b1 in b_t1 and b2 in b_w, and whose road-load
constants are zero, so that the lumped map (4.5) gives back J1, J2, b1, b2. The
quantities a bench does not have (transmission and final-drive inertias, clutch,
propeller shaft, air drag) are zero; a model that needs one of them is refused
with a message naming it (:func:`driveline_id.models.library.check_needed`).

Channels are named by where the sensor sits (``place_signals``):

================== ===================== ==========================================
place              log signal            meaning
================== ===================== ==========================================
motor_speed        engine_speed          speed of the first inertia J1 [rad/s]
shaft_input_speed  transmission_speed    J1's speed after the ratio, theta_1 dot / i:
                                         the driving end of the shaft (optional)
load_speed         wheel_speed           speed of the second inertia J2 [rad/s]
torque             engine_torque         driving torque, or the current in the
                                         config's ``torque.unit``
================== ===================== ==========================================
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import ConfigError

#: channel names by place -> the log signal of the model's output order
PLACES = {
    "motor_speed": "engine_speed",
    "shaft_input_speed": "transmission_speed",
    "load_speed": "wheel_speed",
    "torque": "engine_torque",
}
#: signals a bench log may lack
BENCH_OPTIONAL = ("transmission_speed", "friction_torque")
#: plant keys: required (> 0), required (>= 0), optional with their default
_REQUIRED_POSITIVE = ("J1", "J2", "k")
_REQUIRED = ("c", "b1", "b2")
_OPTIONAL = {"alpha": 0.005, "alpha_b": 0.001, "F_c1": 0.0, "F_c2": 0.0}
#: plausible |speed| of a bench without ``speed_limit`` [rad/s] (about 9500 rpm)
DEFAULT_SPEED_LIMIT = 1000.0
_TOP = {"schema", "kind", "name", "description", "plant", "torque", "limits",
        "speed_limit", "model", "sensors", "columns"}


def place_signals(columns: dict, source: str) -> dict:
    """A column map with place names (``motor_speed``, ...) as log signal names.

    Raises
    ------
    ConfigError
        A place and its signal both named (two columns for one sensor).
    """
    out = dict(columns)
    for place, sig in PLACES.items():
        if place in out:
            if sig in out:
                raise ConfigError(f"{source}: columns.{place} and columns.{sig} name the same "
                                  f"signal; keep one")
            out[sig] = out.pop(place)
    return out


def _num(sec: dict, key: str, source: str, where: str) -> float:
    from .vehicle import _number

    return _number(sec[key], f"{where}.{key}", source)


def _plant_section(doc: dict, source: str) -> tuple[float, dict[str, float]]:
    sec = doc.get("plant")
    if not isinstance(sec, dict):
        raise ConfigError(f"vehicle config {source}: a bench needs the mapping 'plant' "
                          f"(ratio, J1, J2, k, c, b1, b2)")
    known = ("ratio", *_REQUIRED_POSITIVE, *_REQUIRED, *_OPTIONAL)
    bad = sorted(set(sec) - set(known))
    if bad:
        raise ConfigError(f"vehicle config {source}: unknown key plant.{bad[0]} "
                          f"(known: {', '.join(known)})")
    vals: dict[str, float] = {}
    for key in (*_REQUIRED_POSITIVE, *_REQUIRED):
        if key not in sec:
            raise ConfigError(f"vehicle config {source}: missing key plant.{key}")
        vals[key] = _num(sec, key, source, "plant")
        if vals[key] < 0 or (key in _REQUIRED_POSITIVE and vals[key] == 0):
            op = ">" if key in _REQUIRED_POSITIVE else ">="
            raise ConfigError(f"vehicle config {source}: key plant.{key} must be {op} 0, "
                              f"got {vals[key]:g}")
    for key, default in _OPTIONAL.items():
        vals[key] = _num(sec, key, source, "plant") if key in sec else default
        if vals[key] < 0:
            raise ConfigError(f"vehicle config {source}: key plant.{key} must be >= 0")
    ratio = _num(sec, "ratio", source, "plant") if "ratio" in sec else 1.0
    if ratio <= 0:
        raise ConfigError(f"vehicle config {source}: key plant.ratio must be > 0 (the motor "
                          f"speed over the load speed; 1 for a direct coupling)")
    return ratio, vals


def _physical(vals: dict[str, float]) -> dict[str, float]:
    """The truck-style physical set whose lumped Model 1 values (4.5) are the bench's."""
    from .vehicle import _PHYSICAL_KEYS

    ph = {k: 0.0 for k in _PHYSICAL_KEYS}
    ph.update(J_m=vals["J1"], J_w=vals["J2"], b_t1=vals["b1"], b_w=vals["b2"],
              k_d=vals["k"], c_d=vals["c"], alpha=vals["alpha"], alpha_b=vals["alpha_b"],
              F_c1=vals["F_c1"], F_c2=vals["F_c2"])
    return ph


def _torque(doc: dict, source: str) -> tuple[float, str]:
    sec = doc.get("torque") or {}
    if not isinstance(sec, dict) or set(sec) - {"unit", "scale"}:
        raise ConfigError(f"vehicle config {source}: key 'torque' must be {{unit: UNIT, "
                          f"scale: N m per UNIT}}, e.g. {{unit: A, scale: 0.8}}")
    unit = sec.get("unit", "Nm")
    if not isinstance(unit, str) or not unit.strip():
        raise ConfigError(f"vehicle config {source}: key torque.unit must be a unit name")
    if unit in ("Nm", "N m"):
        return 1.0, "Nm"
    if "scale" not in sec:
        raise ConfigError(f"vehicle config {source}: torque.unit is {unit!r} but torque.scale "
                          f"(N m per {unit}, e.g. a motor's torque constant) is missing; "
                          f"without it the inertias would come out per unit of the scale")
    scale = _num(sec, "scale", source, "torque")
    if scale <= 0:
        raise ConfigError(f"vehicle config {source}: key torque.scale must be > 0 "
                          f"(N m per {unit})")
    return scale, unit


def parse_bench(doc: dict, source: str) -> Any:
    """A :class:`~driveline_id.vehicle.Vehicle` from a ``kind: bench`` config document.

    Raises
    ------
    ConfigError
        An unknown, missing or out-of-range key, named with the file.
    """
    from .models.library import parse_model_name
    from .vehicle import Vehicle, _numbers, _sensor_cogs, parse_columns

    bad = sorted(set(doc) - _TOP)
    if bad:
        raise ConfigError(f"vehicle config {source}: unknown key {bad[0]!r} for a bench "
                          f"(known: {', '.join(sorted(_TOP))})")
    if doc.get("schema") != "drvid.vehicle/1":
        raise ConfigError(f"vehicle config {source}: key 'schema' must be 'drvid.vehicle/1', "
                          f"got {doc.get('schema')!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"vehicle config {source}: missing key 'name' (a string)")
    ratio, vals = _plant_section(doc, source)
    scale, unit = _torque(doc, source)
    limits = _numbers(doc, "limits", ("u_min", "u_max"), source, positive=False)
    if limits["u_min"] >= limits["u_max"]:
        raise ConfigError(f"vehicle config {source}: limits.u_min must be below limits.u_max")
    vmax = doc.get("speed_limit", DEFAULT_SPEED_LIMIT)
    vmax = _num({"speed_limit": vmax}, "speed_limit", source, "bench")
    if vmax <= 0:
        raise ConfigError(f"vehicle config {source}: key speed_limit must be > 0 (rad/s)")
    model = doc.get("model", "model1")
    try:
        parse_model_name(model)
    except Exception as exc:      # ModelError: the config names the model
        raise ConfigError(f"vehicle config {source}: key model: {exc}") from None
    extra = {} if unit == "Nm" else {"engine_torque": {unit: scale}}
    cols = place_signals(doc.get("columns") or {}, f"vehicle config {source}")
    columns = parse_columns(cols, f"vehicle config {source}", extra_units=extra)
    truck = {"r_w": 1.0, "m": 0.0, "A_a": 0.0, "c_w": 0.0, "rho_a": 0.0, "c_r1": 0.0,
             "c_r2": 0.0, "g": 9.81}
    return Vehicle(name=name, source=source, truck=truck, i_t=(ratio,), i_f=1.0,
                   physical=_physical(vals), limits=limits, columns=columns,
                   description=str(doc.get("description", "")),
                   sensor_cogs=_sensor_cogs(doc.get("sensors") or {}, source), kind="bench",
                   torque_scale=scale, torque_input_unit=unit, speed_limits=(-vmax, vmax),
                   optional_signals=BENCH_OPTIONAL, default_model=model)


#: the shaft-input speed is taken for a load speed when it is this much closer to it
MISMAPPED_FACTOR = 2.0


def channel_warning(path: str, y: np.ndarray, vehicle: Any) -> str | None:
    """A sentence when a bench log's shaft-input speed looks like its load speed.

    In Model 1 the shaft-input (``transmission_speed``) channel is J1's speed after
    the ratio, theta_1 dot / i; the load speed differs from it by the shaft's torsion
    rate. A channel :data:`MISMAPPED_FACTOR` times closer (RMS) to the load speed
    than to the motor speed / i is probably the load speed mapped to the wrong place.
    ``y`` (N, 3) [rad/s]: motor, shaft-input, load speed. None when it looks right,
    the channel is absent, or the plant is a truck (its ratios tell the places).
    """
    if vehicle.is_truck or not np.isfinite(y[:, 1]).any():
        return None
    ok = np.all(np.isfinite(y), axis=1)
    i = vehicle.i_t[0]
    to_motor = float(np.sqrt(np.mean((y[ok, 1] - y[ok, 0] / i) ** 2)))
    to_load = float(np.sqrt(np.mean((y[ok, 1] - y[ok, 2]) ** 2)))
    if to_load * MISMAPPED_FACTOR >= to_motor:
        return None
    return (f"{path}: the shaft-input speed (transmission_speed) follows the load speed "
            f"(RMS difference {to_load:.3g} rad/s) more closely than the motor speed / ratio "
            f"({to_motor:.3g} rad/s); in Model 1 it is the motor side of the shaft, theta_1 "
            f"dot / i: map a load-side speed as load_speed, not shaft_input_speed")


def config_template(kind: str) -> str:
    """The commented text of a new config of ``kind`` (``truck`` or ``bench``)."""
    from importlib import resources

    names = {"truck": "scania_144l530.yaml", "bench": "bench_two_mass.yaml"}
    if kind not in names:
        raise ConfigError(f"unknown config kind {kind!r}; use truck or bench")
    text = resources.files("driveline_id.configs").joinpath(names[kind]).read_text("utf-8")
    head = ("# drvid plant config (drvid init-config --kind " + kind + "): edit the values "
            "and the column\n# names to your " + ("truck" if kind == "truck" else "driveline")
            + "; docs/file-formats.md describes every key.\n")
    return head + text
