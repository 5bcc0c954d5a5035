"""Vehicle configuration: truck data, gear ratios, physical parameters, column map.

A vehicle config is a YAML file (``configs/scania_144l530.yaml`` is the default
vehicle of docs/log-format.md). Loading validates every key: an unknown, missing
or mistyped key is a :class:`~driveline_id.errors.ConfigError` naming the key
and the file. A config with ``kind: bench`` describes any two-inertia driveline
instead of a truck (:mod:`driveline_id.plant`); both load into a :class:`Vehicle`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .yamlio import load_yaml

DEFAULT_VEHICLE = "scania_144l530"

_TRUCK_KEYS = ("r_w", "m", "A_a", "c_w", "rho_a", "c_r1", "c_r2", "g")
_PHYSICAL_KEYS = (
    "J_m", "J_t1", "J_t2", "J_f", "J_w",
    "b_t1", "b_t2", "b_f", "b_w",
    "k_d", "c_d", "k_p", "c_p",
    "k_c", "c_c", "k_c1", "k_c2", "theta_c1", "theta_c2",
    "alpha", "alpha_b",
)
_LIMIT_KEYS = ("u_min", "u_max")
SIGNALS = (
    "time", "engine_speed", "transmission_speed", "wheel_speed",
    "engine_torque", "friction_torque", "gear", "brake",
)
#: units accepted per signal kind, with the factor to SI (rad/s, Nm, s)
SPEED_UNITS = {"rad/s": 1.0, "rpm": 2.0 * math.pi / 60.0}
TORQUE_UNITS = {"Nm": 1.0, "kNm": 1000.0}
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
UNITS = {
    "time": TIME_UNITS,
    "engine_speed": SPEED_UNITS,
    "transmission_speed": SPEED_UNITS,
    "wheel_speed": SPEED_UNITS,
    "engine_torque": TORQUE_UNITS,
    "friction_torque": TORQUE_UNITS,
    "gear": {"-": 1.0},
    "brake": {"-": 1.0},       # brake switch or pedal: > 0.5 means braking
}


@dataclass(frozen=True)
class ColumnSpec:
    """Where one signal is found in a log: its column name and unit."""

    column: str
    unit: str
    #: factor to SI of a unit only this plant knows (a torque input in A times the
    #: torque scale in N m/A); None: the unit tables
    scale: float | None = None

    @property
    def factor(self) -> float:
        """Factor that converts the logged value to SI (rad/s, Nm, s)."""
        if self.scale is not None:
            return self.scale
        for table in (SPEED_UNITS, TORQUE_UNITS, TIME_UNITS, {"-": 1.0}):
            if self.unit in table:
                return table[self.unit]
        raise KeyError(self.unit)


@dataclass(frozen=True)
class Vehicle:
    """A truck: constants of the road load, gear ratios, physical parameter set."""

    name: str
    source: str
    truck: dict[str, float]
    i_t: tuple[float, ...]
    i_f: float
    physical: dict[str, float]
    limits: dict[str, float]
    columns: dict[str, ColumnSpec] = field(default_factory=dict)
    description: str = ""
    sensor_cogs: dict[str, int] = field(default_factory=dict)
    #: engine reference torque [Nm] (J1939 SPN 544) for logs that give torque in per cent
    #: and do not send it themselves; None: unknown
    reference_torque: float | None = None
    #: engine friction map M_fr:m = f0 + f1 omega_m + ... [Nm, Nm s/rad, ...] for logs
    #: without a friction torque; None: unknown
    friction_map: tuple[float, ...] | None = None
    #: engine speeds the engine runs at [rad/s] (idle to the governor's end), for the
    #: operating points of the controller designs; None: unknown
    engine_speed_range: tuple[float, float] | None = None
    #: ``truck`` (road load, gears, the thesis's truck quantities) or ``bench`` (any
    #: two-inertia driveline: inertias, shaft, one ratio, sensors; nothing about roads)
    kind: str = "truck"
    #: N m per unit of the logged input (a motor current in A: the torque constant), and
    #: that unit; 1 and "Nm" for a torque logged in N m
    torque_scale: float = 1.0
    torque_input_unit: str = "Nm"
    #: plausible range [rad/s] of every speed (signed); None: a truck's (logs.SPEED_MAX,
    #: logs.SPEED_MIN)
    speed_limits: tuple[float, float] | None = None
    #: signals a log may lack (their columns absent): a speed becomes NaN (no term in
    #: (3.2)), the friction torque 0
    optional_signals: tuple[str, ...] = ()
    #: the model ``drvid fit`` fits unless told; None: the pipeline's default
    default_model: str | None = None

    @property
    def extra_units(self) -> dict[str, dict[str, float]]:
        """Units of the torque input beyond N m: ``{signal: {unit: factor to N m}}``."""
        if self.torque_input_unit in TORQUE_UNITS:
            return {}
        return {"engine_torque": {self.torque_input_unit: self.torque_scale}}

    @property
    def is_truck(self) -> bool:
        """Whether the plant is a truck (road load and road slope mean something)."""
        return self.kind == "truck"

    def engine_speed_warning(self, engine_speed: float, what: str) -> str | None:
        """A sentence when ``engine_speed`` [rad/s] is outside the engine's range."""
        if self.engine_speed_range is None:
            return None
        lo, hi = self.engine_speed_range
        if lo <= engine_speed <= hi:
            return None
        rpm = engine_speed * 60.0 / (2.0 * math.pi)
        side = "below idle" if engine_speed < lo else "above the engine's range"
        return (f"{what}: engine speed {engine_speed:.1f} rad/s ({rpm:.0f} rpm) is {side} "
                f"({lo:g}-{hi:g} rad/s, vehicle config engine.speed_range); the design holds "
                f"for an operating point the truck cannot run at")

    @property
    def gears(self) -> range:
        """The gears this vehicle has, 1-based."""
        return range(1, len(self.i_t) + 1)

    def check_gear(self, gear: int) -> int:
        """Return ``gear`` as int, or raise ConfigError if the vehicle lacks it."""
        g = int(gear)
        if g != gear or g not in self.gears:
            raise ConfigError(
                f"gear {gear} does not exist for vehicle {self.name!r} "
                f"(gears 1-{len(self.i_t)})"
            )
        return g

    def transmission_ratio(self, gear: int) -> float:
        """Transmission ratio i_t of ``gear`` (1-based)."""
        return float(self.i_t[self.check_gear(gear) - 1])

    def lumped_ratio(self, gear: int) -> float:
        """Lumped conversion ratio i = i_t i_f of ``gear`` (4.5)."""
        return self.transmission_ratio(gear) * self.i_f

    def ratios(self, gear: int) -> dict[str, float]:
        """``{'i_t': ..., 'i_f': ...}`` for ``gear``, as in the params YAML."""
        return {"i_t": self.transmission_ratio(gear), "i_f": self.i_f}

    # --- road load (4.2): l = r_w m (c_r1 + g sin(alpha)) -------------------------
    def load_from_slope(self, slope_percent: float) -> float:
        """Load l [Nm] on the wheel for a road slope in percent (100 tan(alpha))."""
        t = self.truck
        angle = math.atan(slope_percent / 100.0)
        return t["r_w"] * t["m"] * (t["c_r1"] + t["g"] * math.sin(angle))

    def slope_from_load(self, load: float) -> float:
        """Road slope in percent (100 tan(alpha)) that a load l [Nm] implies.

        Loads beyond a vertical road are clipped to +-90 degrees.

        Raises
        ------
        ConfigError
            For a plant that is no truck (a bench has no road).
        """
        if not self.is_truck:
            raise ConfigError(f"vehicle config {self.source}: a {self.kind} has no road slope; "
                              f"its load l is a torque on the second inertia")
        t = self.truck
        s = (load / (t["r_w"] * t["m"]) - t["c_r1"]) / t["g"]
        s = min(1.0, max(-1.0, s))
        return 100.0 * math.tan(math.asin(s)) if abs(s) < 1.0 else math.copysign(math.inf, s)

    def slope_std_from_load_std(self, load: float, load_std: float) -> float:
        """Standard deviation of the slope [percentage points] from that of the load."""
        h = max(1.0, abs(load)) * 1e-6
        slope_rate = (self.slope_from_load(load + h) - self.slope_from_load(load - h)) / (2 * h)
        return abs(slope_rate) * load_std

    @property
    def quadratic_drag_coefficient(self) -> float:
        """0.5 c_w A_a rho_a r_w^3 [Nm s^2/rad^2], the wheel torque per speed^2 (2.52)."""
        t = self.truck
        return 0.5 * t["c_w"] * t["A_a"] * t["rho_a"] * t["r_w"] ** 3


def _resolve(name_or_path: str | Path | None) -> tuple[str, str]:
    """Return (text, source) of a vehicle config given a name or a path."""
    if name_or_path is None:
        name_or_path = DEFAULT_VEHICLE
    p = Path(str(name_or_path))
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ConfigError(f"vehicle config {p}: file not found")
        return p.read_text(encoding="utf-8"), str(p)
    ref = resources.files("driveline_id.configs").joinpath(f"{name_or_path}.yaml")
    if not ref.is_file():
        known = ", ".join(available_vehicles()) or "none"
        raise ConfigError(
            f"vehicle {name_or_path!r}: no such config file and no bundled vehicle of that "
            f"name (bundled: {known})"
        )
    return ref.read_text(encoding="utf-8"), str(name_or_path)


def available_vehicles() -> list[str]:
    """Names of the vehicle configs bundled with drvid."""
    root = resources.files("driveline_id.configs")
    out = []
    for item in root.iterdir():
        if item.name.endswith(".yaml"):
            text = item.read_text(encoding="utf-8")
            if "drvid.vehicle/1" in text:
                out.append(item.name[:-5])
    return sorted(out)


def _number(value: Any, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"vehicle config {source}: key {key!r} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"vehicle config {source}: key {key!r} must be finite, got {value!r}")
    return v


def _section(doc: dict, key: str, source: str) -> dict:
    if key not in doc:
        raise ConfigError(f"vehicle config {source}: missing key {key!r}")
    sec = doc[key]
    if not isinstance(sec, dict):
        raise ConfigError(f"vehicle config {source}: key {key!r} must be a mapping")
    return sec


def _numbers(doc: dict, key: str, keys: tuple[str, ...], source: str,
             positive: bool = True) -> dict[str, float]:
    sec = _section(doc, key, source)
    unknown = sorted(set(sec) - set(keys))
    if unknown:
        raise ConfigError(
            f"vehicle config {source}: unknown key {key}.{unknown[0]} "
            f"(known: {', '.join(keys)})"
        )
    out = {}
    for k in keys:
        if k not in sec:
            raise ConfigError(f"vehicle config {source}: missing key {key}.{k}")
        v = _number(sec[k], f"{key}.{k}", source)
        if positive and v < 0:
            raise ConfigError(f"vehicle config {source}: key {key}.{k} must be >= 0, got {v}")
        out[k] = v
    return out


def parse_columns(sec: Any, source: str, prefix: str = "columns",
                  extra_units: dict[str, dict[str, float]] | None = None
                  ) -> dict[str, ColumnSpec]:
    """Validate a column map ``{signal: {column: NAME, unit: UNIT}}``.

    Signals not named keep their default column name and SI unit. ``extra_units``
    adds units per signal with their factor to SI (a plant's torque input in A).
    A :class:`ColumnSpec` entry is taken as it is (already validated).
    """
    if not isinstance(sec, dict):
        raise ConfigError(f"{source}: key {prefix!r} must be a mapping of signal -> column")
    out: dict[str, ColumnSpec] = {}
    for sig, spec in sec.items():
        if isinstance(spec, ColumnSpec):
            out[sig] = spec
            continue
        if sig not in SIGNALS:
            raise ConfigError(
                f"{source}: unknown signal {prefix}.{sig} (known: {', '.join(SIGNALS)})"
            )
        if isinstance(spec, str):
            spec = {"column": spec}
        if not isinstance(spec, dict):
            raise ConfigError(f"{source}: {prefix}.{sig} must be a mapping with column and unit")
        bad = sorted(set(spec) - {"column", "unit"})
        if bad:
            raise ConfigError(f"{source}: unknown key {prefix}.{sig}.{bad[0]} "
                              f"(known: column, unit)")
        col = spec.get("column", sig)
        if not isinstance(col, str) or not col:
            raise ConfigError(f"{source}: {prefix}.{sig}.column must be a column name")
        units = {**UNITS[sig], **(extra_units or {}).get(sig, {})}
        default_unit = next(iter(units))
        unit = spec.get("unit", default_unit)
        if unit not in units:
            raise ConfigError(
                f"{source}: {prefix}.{sig}.unit {unit!r} is not a unit for {sig} "
                f"(use one of: {', '.join(units)})"
            )
        scale = None if unit in UNITS[sig] else float(units[unit])
        out[sig] = ColumnSpec(col, unit, scale)
    for sig in SIGNALS:
        out.setdefault(sig, ColumnSpec(sig, next(iter(UNITS[sig]))))
    return out


def load_vehicle(name_or_path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle config by bundled name or file path.

    Parameters
    ----------
    name_or_path
        A bundled vehicle name (``"scania_144l530"``, the default) or a YAML path.

    Raises
    ------
    ConfigError
        If the file is missing or a key is unknown, missing or mistyped.
    """
    text, source = _resolve(name_or_path)
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"vehicle config {source}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"vehicle config {source}: expected a mapping at the top level")
    kind = doc.get("kind", "truck")
    if kind == "bench":
        from .plant import parse_bench

        return parse_bench(doc, source)
    if kind != "truck":
        raise ConfigError(f"vehicle config {source}: key 'kind' must be 'truck' or 'bench', "
                          f"got {kind!r}")
    name = _truck_name(doc, source)
    truck = _numbers(doc, "truck", _TRUCK_KEYS, source)
    for k in ("r_w", "m", "g"):
        if truck[k] <= 0:
            raise ConfigError(f"vehicle config {source}: key truck.{k} must be > 0")
    i_t, i_f = _gear_ratios(doc, source)
    physical = _numbers(doc, "physical", _PHYSICAL_KEYS, source)
    limits = _numbers(doc, "limits", _LIMIT_KEYS, source, positive=False)
    if limits["u_min"] >= limits["u_max"]:
        raise ConfigError(f"vehicle config {source}: limits.u_min must be below limits.u_max")
    columns = parse_columns(doc.get("columns", {}), f"vehicle config {source}")
    desc = doc.get("description", "")
    cogs = _sensor_cogs(doc.get("sensors") or {}, source)
    ref, fmap, rng = _engine_data(doc, source)
    return Vehicle(name=name, source=source, truck=truck, i_t=i_t, i_f=i_f, physical=physical,
                   limits=limits, columns=columns, description=str(desc), sensor_cogs=cogs,
                   reference_torque=ref, friction_map=fmap, engine_speed_range=rng)


def _truck_name(doc: dict, source: str) -> str:
    """Check a truck config's top-level keys and schema; return its ``name``."""
    known_top = {"schema", "name", "description", "truck", "ratios", "physical", "limits",
                 "columns", "sensors", "engine", "kind"}
    unknown = sorted(set(doc) - known_top)
    if unknown:
        raise ConfigError(
            f"vehicle config {source}: unknown key {unknown[0]!r} "
            f"(known: {', '.join(sorted(known_top))})"
        )
    if doc.get("schema") != "drvid.vehicle/1":
        raise ConfigError(
            f"vehicle config {source}: key 'schema' must be 'drvid.vehicle/1', "
            f"got {doc.get('schema')!r}"
        )
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"vehicle config {source}: missing key 'name' (a string)")
    return name


def _gear_ratios(doc: dict, source: str) -> tuple[tuple[float, ...], float]:
    """``ratios: {i_t: [...], i_f: ...}`` -> (transmission ratio per gear, final drive ratio)."""
    ratios = _section(doc, "ratios", source)
    bad = sorted(set(ratios) - {"i_t", "i_f"})
    if bad:
        raise ConfigError(f"vehicle config {source}: unknown key ratios.{bad[0]} (known: i_t, i_f)")
    if "i_t" not in ratios:
        raise ConfigError(f"vehicle config {source}: missing key ratios.i_t")
    if "i_f" not in ratios:
        raise ConfigError(f"vehicle config {source}: missing key ratios.i_f")
    if not isinstance(ratios["i_t"], list) or not ratios["i_t"]:
        raise ConfigError(f"vehicle config {source}: key ratios.i_t must be a list of numbers")
    i_t = tuple(_number(v, f"ratios.i_t[{n}]", source) for n, v in enumerate(ratios["i_t"]))
    i_f = _number(ratios["i_f"], "ratios.i_f", source)
    if min(i_t) <= 0 or i_f <= 0:
        raise ConfigError(f"vehicle config {source}: gear ratios must be > 0")
    return i_t, i_f


def _engine_data(doc: dict, source: str
                 ) -> tuple[float | None, tuple[float, ...] | None, tuple[float, ...] | None]:
    """The optional ``engine:`` section -> (reference torque [Nm], friction map, speed range).

    Each is None when the config does not give it.
    """
    engine = _section(doc, "engine", source) if doc.get("engine") is not None else {}
    bad = sorted(set(engine) - {"reference_torque", "friction", "speed_range"})
    if bad:
        raise ConfigError(f"vehicle config {source}: unknown key engine.{bad[0]} "
                          f"(known: reference_torque, friction, speed_range)")
    rng = engine.get("speed_range")
    if rng is not None:
        if not (isinstance(rng, list) and len(rng) == 2):
            raise ConfigError(f"vehicle config {source}: key engine.speed_range must be "
                              f"[LOW, HIGH] in rad/s")
        rng = tuple(_number(v, f"engine.speed_range[{k}]", source) for k, v in enumerate(rng))
        if not 0 <= rng[0] < rng[1]:
            raise ConfigError(f"vehicle config {source}: engine.speed_range must rise from "
                              f">= 0, got {list(rng)}")
    fmap = engine.get("friction")
    if fmap is not None:
        if not isinstance(fmap, list) or not fmap:
            raise ConfigError(f"vehicle config {source}: key engine.friction must be a list "
                              f"of coefficients [f0, f1, ...] of M_fr = f0 + f1 omega_m + ...")
        fmap = tuple(_number(v, f"engine.friction[{k}]", source) for k, v in enumerate(fmap))
    ref = engine.get("reference_torque")
    if ref is not None:
        ref = _number(ref, "engine.reference_torque", source)
        if ref <= 0:
            raise ConfigError(f"vehicle config {source}: key engine.reference_torque must be "
                              f"> 0 (Nm)")
    return ref, fmap, rng


def _sensor_cogs(sec: Any, source: str) -> dict[str, int]:
    """``sensors: {engine_speed: {cogs: 120}, ...}`` -> {signal: cogs}."""
    if not isinstance(sec, dict):
        raise ConfigError(f"vehicle config {source}: key 'sensors' must be a mapping")
    known = ("engine_speed", "transmission_speed", "wheel_speed")
    out = {}
    for sig, spec in sec.items():
        if sig not in known:
            raise ConfigError(f"vehicle config {source}: unknown key sensors.{sig} "
                              f"(known: {', '.join(known)})")
        if not isinstance(spec, dict) or set(spec) - {"cogs"}:
            raise ConfigError(f"vehicle config {source}: sensors.{sig} must be {{cogs: N}}")
        n = spec.get("cogs")
        if n is None:
            continue
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"vehicle config {source}: key sensors.{sig}.cogs must be a "
                              f"positive integer, got {n!r}")
        out[sig] = n
    return out
