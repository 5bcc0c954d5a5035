"""The parameter file (README, "drvid fit"): read, validate, write atomically.

Consumers (validate, diagnose, synth) need only ``schema``, ``model``,
``effects``, ``gear``, ``ratios`` and ``parameters`` (values; ``std``, ``unit``
and ``fixed`` optional), so a file can be written by hand, e.g. from the
thesis example set.

Physical ranges
---------------
Every value read is checked (:func:`check_parameter_values`): finite; inertias,
stiffnesses, shaft and clutch dampings, the clutch-spring angles and the sensor
lag alpha strictly positive (the model divides by them or is no driveline
without them: a sensor lag of 0 is the model without ``transmission_sensor_lag``);
viscous frictions, the backlash half width and the air-drag coefficient not
negative; none above the upper bound of the fit (1000 times the vehicle's
nominal value), and the strictly positive ones not below a thousandth of it
(no truck's inertia, stiffness or damping is a thousand times off its class).
The ratios i_t and i_f must be positive. A params file that breaks one is
refused naming the file and the parameter, before a controller or a
validation is computed from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .atomic import note_input
from .errors import ConfigError, DrvidError, ModelError, plain, shorten
from .yamlio import load_yaml
from .yamlio import write_yaml_atomic as write_yaml_atomic  # callers import it from here

#: parameters that must be > 0: inertias, stiffnesses, dampings, clutch angles, sensor lag
STRICTLY_POSITIVE = ("J1", "J2", "J3", "J_f", "k", "c", "k_d", "c_d", "k_c", "c_c", "k_c1",
                     "k_c2", "theta_c1", "theta_c2", "k_p", "c_p", "alpha")
#: parameters that must be >= 0: viscous frictions, backlash half width, air drag
NON_NEGATIVE = ("b1", "b2", "b3", "b_f", "alpha_b", "c_w")


def _kind(name: str) -> str:
    """What a parameter is, for the messages."""
    if name == "alpha_b":
        return "a backlash half width"
    if name == "c_w":
        return "a drag coefficient"
    if name.startswith("theta_c"):
        return "a clutch-spring angle"
    return {"J": "an inertia", "k": "a stiffness", "c": "a damping",
            "b": "a viscous friction"}.get(name[:1], "a parameter")

SCHEMA = "drvid.params/1"


@dataclass
class ParamsFile:
    """A parsed params file; ``values`` holds every model parameter, ``l`` included."""

    path: str
    model: str                       # base preset
    effects: list[str]
    gear: int
    ratios: dict[str, float]
    values: dict[str, float]
    std: dict[str, float] = field(default_factory=dict)
    fixed: dict[str, bool] = field(default_factory=dict)
    vehicle: str | None = None
    physical: dict[str, float] = field(default_factory=dict)
    initial_state: dict | None = None
    data: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)

    @property
    def model_name(self) -> str:
        """``base+effect+...`` as :func:`driveline_id.models.build_model` takes it."""
        return "+".join([self.model, *self.effects])

    @property
    def trials(self) -> list[dict]:
        return list(self.raw.get("trials", []) or [])


def _num(v: Any, where: str, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"params file {path}: {where} must be a number, got "
                          f"{shorten(repr(v))}")
    return float(v)


def read_params(path: str | Path) -> ParamsFile:
    """Read and validate a params file.

    Raises
    ------
    ConfigError
        Missing file, wrong schema, or a missing or mistyped required key (named).
    """
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"params file {p} not found (run `drvid fit LOG` first, or name "
                          f"the file)")
    if not p.is_file():
        raise ConfigError(f"params file {p}: not a regular file (a directory, device or FIFO); "
                          f"a params file is a YAML file")
    note_input(p)
    try:
        doc = load_yaml(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"params file {p}: not valid YAML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"params file {p}: cannot read ({exc})") from None
    return params_from_document(doc, p)


def params_from_document(doc: Any, path: str | Path) -> ParamsFile:
    """Validate a params document (the parsed YAML of a params file) like :func:`read_params`.

    ``path`` names the document in messages and becomes :attr:`ParamsFile.path` (logs
    named relative to it are found there). Serves documents that live in memory, e.g.
    the fit of :func:`driveline_id.api.fit` before it is written.

    Raises
    ------
    ConfigError
        Wrong schema, or a missing or mistyped required key (named).
    """
    p = Path(path)
    model, effects, gear = _model_and_gear(doc, p)
    ratios = _document_ratios(doc["ratios"], p)
    params = doc["parameters"]
    if not isinstance(params, dict) or not params:
        raise ConfigError(f"params file {p}: key 'parameters' must map names to values")
    values, std, fixed = _parameter_entries(params, doc.get("load"), str(p))
    physical = {}
    for name, entry in (doc.get("physical") or {}).items():
        v = entry_value(entry) if isinstance(entry, dict) else entry
        physical[name] = _num(v, f"physical.{name}", str(p))
    pf = ParamsFile(path=str(p), model=model, effects=list(effects), gear=gear, ratios=ratios,
                    values=values, std=std, fixed=fixed, vehicle=doc.get("vehicle"),
                    physical=physical, initial_state=doc.get("initial_state"),
                    data=doc.get("data") or {}, raw=doc)
    _check_against_model(pf, p)
    return pf


def _model_and_gear(doc: Any, p: Path) -> tuple[str, list, int]:
    """Check the schema and the required keys; return ``model``, ``effects`` and ``gear``."""
    if not isinstance(doc, dict):
        raise ConfigError(f"params file {p}: expected a mapping at the top level")
    schema = doc.get("schema")
    if schema != SCHEMA:
        raise ConfigError(f"params file {p}: unknown schema {schema!r}; expected {SCHEMA!r}")
    for key in ("model", "effects", "gear", "ratios", "parameters"):
        if key not in doc:
            raise ConfigError(f"params file {p}: missing required key {key!r}")
    model = doc["model"]
    if not isinstance(model, str):
        raise ConfigError(f"params file {p}: key 'model' must be a model name")
    effects = doc["effects"] or []
    if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
        raise ConfigError(f"params file {p}: key 'effects' must be a list of effect names")
    gear = doc["gear"]
    if isinstance(gear, bool) or not isinstance(gear, int) or gear < 1:
        raise ConfigError(f"params file {p}: key 'gear' must be a positive integer, got {gear!r}")
    return model, effects, gear


def _document_ratios(ratios: Any, p: Path) -> dict[str, float]:
    """``ratios: {i_t, i_f}`` as positive finite numbers."""
    if not isinstance(ratios, dict) or "i_t" not in ratios or "i_f" not in ratios:
        raise ConfigError(f"params file {p}: key 'ratios' must hold i_t and i_f")
    ratios = {k: _num(ratios[k], f"ratios.{k}", str(p)) for k in ("i_t", "i_f")}
    for k in ("i_t", "i_f"):
        if not (math.isfinite(ratios[k]) and ratios[k] > 0):
            raise ConfigError(f"params file {p}: ratios.{k} = {plain(ratios[k])} must be a "
                              f"positive finite gear ratio")
    return ratios


def _check_against_model(pf: ParamsFile, p: Path) -> None:
    """The parameter names must be those of the model (checked against the model library),
    their values in the physical ranges, the physical (split) values finite and >= 0."""
    from .models import build_model
    values, ratios = pf.values, pf.ratios
    try:
        m = build_model(pf.model_name, i_t=ratios["i_t"], i_f=ratios["i_f"],
                        vehicle=pf.vehicle if _vehicle_exists(pf.vehicle) else None)
    except ModelError as exc:
        raise ConfigError(f"params file {p}: {exc}") from None
    unknown = sorted(set(values) - set(m.param_names))
    if unknown:
        raise ConfigError(f"params file {p}: parameters.{unknown[0]} is not a parameter of "
                          f"{m.name} (it has {', '.join(m.param_names)})")
    missing = [n for n in m.param_names if n not in values and n != "l"]
    if missing:
        raise ConfigError(f"params file {p}: missing parameters.{missing[0]} for {m.name}")
    check_parameter_values(values, m, f"params file {p}", prefix="parameters.")
    for name, v in pf.physical.items():
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"params file {p}: physical.{name} = {plain(v)} must be a finite "
                              f"value >= 0")


def _parameter_entries(params: dict, load: Any, path: str
                       ) -> tuple[dict[str, float], dict[str, float], dict[str, bool]]:
    """Values, stds and fixed flags of a document's ``parameters:`` and ``load:``."""
    values, std, fixed = {}, {}, {}
    for name, entry in params.items():
        if isinstance(entry, dict):
            if "value" not in entry:
                raise ConfigError(f"params file {path}: parameters.{name} has no 'value'")
            values[name] = _num(entry_value(entry), f"parameters.{name}.value", path)
            if entry.get("std") is not None:
                std[name] = _num(entry["std"], f"parameters.{name}.std", path)
            if "fixed" in entry:
                fixed[name] = bool(entry["fixed"])
        else:
            values[name] = _num(entry, f"parameters.{name}", path)
    if load is not None and "l" not in values:
        if isinstance(load, dict):
            values["l"] = _num(entry_value(load), "load.value", path)
            if load.get("std") is not None:
                std["l"] = _num(load["std"], "load.std", path)
        else:
            values["l"] = _num(load, "load", path)
    return values, std, fixed


def log_beside(path: str, params_path: str) -> str:
    """A log a params file names (``data.files``): as written if it exists or is absolute,
    else relative to the params file's folder."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return str(p)
    alt = Path(params_path).parent / p
    return str(alt) if alt.exists() else str(p)


#: significant digits of a standard deviation written to a file
STD_DIGITS = 2


def round_std(std: float) -> float:
    """A standard deviation to :data:`STD_DIGITS` significant digits."""
    if not (math.isfinite(std) and std > 0):
        return float(std)
    return float(f"{std:.{STD_DIGITS}g}")


def round_to_std(value: float, std: float) -> float:
    """``value`` to the digit of its (rounded) std's last significant digit: what the
    data support (a std of 409 keeps tens, 0.0047 keeps ten-thousandths)."""
    s = round_std(std)
    if not (math.isfinite(value) and math.isfinite(s) and s > 0):
        return float(value)
    decimals = STD_DIGITS - 1 - math.floor(math.log10(s))
    return float(round(value, decimals))


def value_entry(value: float, std: float | None, **fields) -> dict:
    """A parameter's file entry: ``value`` rounded to what its std supports, ``std`` to
    two digits, other fields, and ``value_full`` (the full precision) when they differ."""
    v = float(value)
    if std is None or not (math.isfinite(std) and std > 0):
        e = {"value": v, **({"std": float(std)} if std is not None else {})}
        return {**e, **fields}
    r = round_to_std(v, std)
    e = {"value": r, "std": round_std(float(std)), **fields}
    if r != v:
        e["value_full"] = v
    return e


def entry_value(entry: dict) -> object:
    """The value of a file entry: ``value_full`` while ``value`` is still its rounding (a
    hand-edited ``value`` wins)."""
    v, full = entry.get("value"), entry.get("value_full")
    if full is None or not isinstance(full, (int, float)) or not isinstance(v, (int, float)):
        return v
    std = entry.get("std")
    if isinstance(std, (int, float)) and round_to_std(float(full), float(std)) == float(v):
        return full
    return v


def check_parameter_values(values: dict[str, float], model, source: str, *,
                           prefix: str = "", error: type[DrvidError] = ConfigError,
                           upper: bool = True) -> None:
    """Refuse parameter values outside their physical range (see the module docstring).

    Parameters
    ----------
    values
        Parameter name -> value (the load ``l`` only needs to be finite).
    model
        The :class:`~driveline_id.models.DrivelineModel` they belong to (its
        parameter bounds).
    source
        Where the values come from, e.g. ``params file p.yaml`` or ``--fix``.
    prefix
        Put before each name in the message (``parameters.``).
    error
        The exception class raised (ConfigError for files, UsageError for options).
    upper
        Also check the range of the vehicle's nominal values: at most 1000 times
        (the fit's upper bound), and for the strictly positive parameters at
        least a thousandth.

    Raises
    ------
    DrvidError
        Of class ``error``, naming the source, the parameter and the rule.
    """
    for name, v in values.items():
        what = f"{source}: {prefix}{name} = {plain(v)}"
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise error(f"{what} is not a finite number; give a physical value")
        kind = _kind(name)
        if name == "alpha" and v <= 0:
            raise error(f"{what}: the sensor time constant must be > 0 s (a lag of 0 is the "
                        f"model without transmission_sensor_lag)")
        if name in STRICTLY_POSITIVE and v <= 0:
            raise error(f"{what}: {kind} must be > 0")
        if name in NON_NEGATIVE and v < 0:
            raise error(f"{what}: {kind} must be >= 0")
        if upper and name != "l" and name in getattr(model, "param_names", ()):
            spec = model.spec(name)
            if v > spec.upper:
                raise error(f"{what} is implausible: above {plain(spec.upper)} {spec.unit}, "
                            f"1000 times the vehicle's nominal value")
            low = spec.default * 1e-3
            if name in STRICTLY_POSITIVE and spec.default > 0 and v < low:
                raise error(f"{what} is implausible: below {plain(low)} {spec.unit}, a "
                            f"thousandth of the vehicle's nominal value {plain(spec.default)}")
    t1, t2 = values.get("theta_c1"), values.get("theta_c2")
    if t1 is not None and t2 is not None and math.isfinite(t1) and math.isfinite(t2) \
            and t2 <= t1:
        raise error(f"{source}: {prefix}theta_c2 = {plain(t2)} must be above {prefix}theta_c1 "
                    f"= {plain(t1)} (the end stop lies beyond the soft stage)")


def _vehicle_exists(v: str | None) -> bool:
    if not v:
        return False
    from .vehicle import load_vehicle
    try:
        load_vehicle(v)
    except ConfigError:
        return False
    return True
