"""The parameter file (DESIGN section 4): read, validate, write atomically.

Consumers (validate, diagnose, synth) need only ``schema``, ``model``,
``effects``, ``gear``, ``ratios`` and ``parameters`` (values; ``std``, ``unit``
and ``fixed`` optional), so a file can be written by hand, e.g. from the
thesis example set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .atomic import atomic_write_text
from .errors import ConfigError, ModelError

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
        raise ConfigError(f"params file {path}: {where} must be a number, got {v!r}")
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
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"params file {p}: not valid YAML ({exc})") from None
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
    ratios = doc["ratios"]
    if not isinstance(ratios, dict) or "i_t" not in ratios or "i_f" not in ratios:
        raise ConfigError(f"params file {p}: key 'ratios' must hold i_t and i_f")
    ratios = {k: _num(ratios[k], f"ratios.{k}", str(p)) for k in ("i_t", "i_f")}
    params = doc["parameters"]
    if not isinstance(params, dict) or not params:
        raise ConfigError(f"params file {p}: key 'parameters' must map names to values")
    values, std, fixed = {}, {}, {}
    for name, entry in params.items():
        if isinstance(entry, dict):
            if "value" not in entry:
                raise ConfigError(f"params file {p}: parameters.{name} has no 'value'")
            values[name] = _num(entry["value"], f"parameters.{name}.value", str(p))
            if entry.get("std") is not None:
                std[name] = _num(entry["std"], f"parameters.{name}.std", str(p))
            if "fixed" in entry:
                fixed[name] = bool(entry["fixed"])
        else:
            values[name] = _num(entry, f"parameters.{name}", str(p))
    load = doc.get("load")
    if load is not None and "l" not in values:
        if isinstance(load, dict):
            values["l"] = _num(load.get("value"), "load.value", str(p))
            if load.get("std") is not None:
                std["l"] = _num(load["std"], "load.std", str(p))
        else:
            values["l"] = _num(load, "load", str(p))
    physical = {}
    for name, entry in (doc.get("physical") or {}).items():
        v = entry.get("value") if isinstance(entry, dict) else entry
        physical[name] = _num(v, f"physical.{name}", str(p))
    pf = ParamsFile(path=str(p), model=model, effects=list(effects), gear=gear, ratios=ratios,
                    values=values, std=std, fixed=fixed, vehicle=doc.get("vehicle"),
                    physical=physical, initial_state=doc.get("initial_state"),
                    data=doc.get("data") or {}, raw=doc)
    # the names must be those of the model (checked against the model library)
    from .models import build_model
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
    return pf


def _vehicle_exists(v: str | None) -> bool:
    if not v:
        return False
    from .vehicle import load_vehicle
    try:
        load_vehicle(v)
    except ConfigError:
        return False
    return True


def _clean(obj: Any) -> Any:
    """Plain Python types for YAML (numpy scalars, tuples, inf/nan)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else (float("inf") if obj > 0 else
                                                float("-inf") if obj < 0 else float("nan"))
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, (complex,)):
        return [obj.real, obj.imag]
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


def write_yaml_atomic(path: str | Path, doc: dict, header: str | None = None) -> None:
    """Write ``doc`` as YAML via a temporary file in the same folder, then rename."""
    text = yaml.safe_dump(_clean(doc), sort_keys=False, default_flow_style=None, width=100)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    atomic_write_text(path, text, make_dirs=True)
