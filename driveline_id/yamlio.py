"""YAML in and out: one reader, one way to make documents YAML-ready, one atomic writer.

Every YAML file drvid reads (configs, column maps, params, validation, diagnosis and
controller files) goes through :func:`load_yaml`, the C parser of PyYAML where it is
installed (about ten times faster than the Python one, the same documents and the
same error marks), and every file it writes through :func:`write_yaml_atomic`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from .atomic import atomic_write_text

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str | bytes) -> Any:
    """The document of ``text`` (safe: plain types only).

    Raises
    ------
    yaml.YAMLError
        Malformed YAML, with the line and column of the problem.
    """
    return yaml.load(text, Loader=_LOADER)  # noqa: S506 - a safe loader


def yaml_ready(obj: Any, digits: int | None = None) -> Any:
    """Plain Python types for YAML: numpy scalars and arrays, tuples, complex as [re, im].

    ``digits`` rounds finite floats to that many significant digits (for files a
    person reads, such as ``drvid inspect --out``); None keeps them exact.
    """
    if isinstance(obj, dict):
        return {str(k): yaml_ready(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [yaml_ready(v, digits) for v in obj]
    if hasattr(obj, "tolist"):
        return yaml_ready(obj.tolist(), digits)
    if isinstance(obj, float):
        if not math.isfinite(obj):
            return float("inf") if obj > 0 else float("-inf") if obj < 0 else float("nan")
        return float(f"{obj:.{digits}g}") if digits else obj
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, complex):
        return [yaml_ready(obj.real, digits), yaml_ready(obj.imag, digits)]
    try:
        return yaml_ready(float(obj), digits)
    except (TypeError, ValueError):
        return str(obj)


def dump_yaml(doc: Any, header: str | None = None) -> str:
    """``doc`` as YAML text (key order kept), ``header`` as comment lines above it."""
    text = yaml.safe_dump(yaml_ready(doc), sort_keys=False, default_flow_style=None, width=100)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    return text


def write_yaml_atomic(path: str | Path, doc: dict, header: str | None = None) -> None:
    """Write ``doc`` as YAML via a temporary file in the same folder, then rename."""
    atomic_write_text(path, dump_yaml(doc, header), make_dirs=True)
