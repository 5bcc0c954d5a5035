"""Column maps of drive logs: which column of a log holds which signal, in what unit.

A column map comes from a ``--columns`` YAML file or a vehicle config's ``columns:``
block; signals it does not name keep their default column and SI unit. The checks
here concern the header: a signal's column must be present, appear once, and hold
no other signal.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any

import yaml

from .atomic import note_input
from .errors import ConfigError, InputError, shorten
from .vehicle import ColumnSpec, parse_columns
from .yamlio import load_yaml

#: signals that must be present in every log (``gear`` may come from ``--gear``)
REQUIRED = ("time", "engine_speed", "transmission_speed", "wheel_speed",
            "engine_torque", "friction_torque")
#: signals that are bridged over short gaps of empty cells
BRIDGED = REQUIRED[1:]
SPEEDS = ("engine_speed", "transmission_speed", "wheel_speed")
TORQUES = ("engine_torque", "friction_torque")


def read_column_map(path: str | os.PathLike[str],
                    extra_units: dict[str, dict[str, float]] | None = None,
                    places: bool = False) -> dict[str, ColumnSpec]:
    """Read a ``--columns`` YAML file: which log column holds which signal, in what unit.

    The file maps signal names to ``{column: NAME, unit: UNIT}`` (or just a
    column name, keeping the SI unit), either at the top level or under a
    ``columns:`` key (the same block as in a vehicle config)::

        engine_speed: {column: n_eng, unit: rpm}
        engine_torque: {column: M_eng, unit: kNm}
        time: {column: t_ms, unit: ms}

    Signals not named keep their default column name and SI unit.

    Parameters
    ----------
    path
        The YAML file.
    extra_units
        Units a plant adds per signal with their factor to SI (a torque input in A:
        :attr:`driveline_id.vehicle.Vehicle.extra_units`).
    places
        Accept a bench's channel names by place (``motor_speed``, ``load_speed``, ...;
        :data:`driveline_id.plant.PLACES`).

    Returns
    -------
    dict
        Every signal of :data:`driveline_id.vehicle.SIGNALS` -> ColumnSpec.

    Raises
    ------
    ConfigError
        If the file is missing, not YAML, or names an unknown signal or unit.
    """
    p = Path(path)
    source = f"column map {p}"
    if p.exists() and not p.is_file():
        raise ConfigError(f"{source}: not a regular file; a column map is a YAML file")
    note_input(p)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{source}: cannot read ({exc})") from None
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML ({exc})") from None
    if doc is None:
        raise ConfigError(f"{source}: file is empty; expected a mapping signal -> column")
    if isinstance(doc, dict) and set(doc) == {"columns"}:
        doc = doc["columns"]
    if isinstance(doc, dict) and places:
        from .plant import place_signals

        doc = place_signals(doc, source)
    return parse_columns(doc, source, prefix="columns", extra_units=extra_units)


def _complete_columns(columns: dict[str, Any], source: str) -> dict[str, ColumnSpec]:
    """Accept a map of ColumnSpec and/or raw YAML-style entries; fill in the defaults."""
    # a ColumnSpec with its own scale (a plant's torque input) is kept as it is
    raw = {sig: ({"column": v.column, "unit": v.unit}
                 if isinstance(v, ColumnSpec) and v.scale is None else v)
           for sig, v in columns.items()}
    return parse_columns(raw, source)


def _duplicate_header(name: str, header: list[str], wanted: list[str]) -> None:
    """A column the log is read from must appear once in the header."""
    for col in dict.fromkeys(wanted):
        where = [i + 1 for i, c in enumerate(header) if c == col]
        if len(where) > 1:
            raise InputError(
                f"{name}: the header has {len(where)} columns named {shorten(col)!r} (columns "
                f"{', '.join(map(str, where[:-1]))} and {where[-1]}); it is ambiguous which "
                f"one holds the signal. "
                f"Rename or delete the others."
            )


def _missing_columns_error(name: str, missing: list[tuple[str, ColumnSpec]],
                           found: list[str], used: set[str]) -> InputError:
    """The error for signals whose columns the header lacks, with the closest spare names."""
    parts = []
    # suggest only columns no other signal already reads
    spare = [c for c in found if c not in used]
    low = {c.lower(): c for c in spare}
    for sig, spec in missing:
        what = f"column {spec.column!r}" + (f" (signal {sig})" if spec.column != sig else "")
        close = ([low[spec.column.lower()]] if spec.column.lower() in low
                 else difflib.get_close_matches(spec.column, spare, n=1, cutoff=0.6))
        if close:
            what += f" (is it {shorten(close[0])!r}?)"
        parts.append(what)
    shown = (", ".join(repr(shorten(c)) for c in found[:30])
             + (", ..." if len(found) > 30 else ""))
    return InputError(
        f"{name}: missing {'; '.join(parts)}. Columns found: {shown or 'none'}. If the log "
        f"uses other names or units, map them in a column map (--columns FILE, e.g. a YAML "
        f"line 'engine_speed: {{column: n_eng, unit: rpm}}')."
    )


def _one_column_per_signal(cmap: dict[str, ColumnSpec], with_gear: bool, name: str,
                           source: str) -> None:
    """Two signals read from one column (a copy-paste slip in a column map) is an error."""
    signals = list(REQUIRED) + (["gear"] if with_gear else [])
    by_column: dict[str, str] = {}
    for sig in signals:
        col = cmap[sig].column
        if col in by_column:
            raise InputError(
                f"{name}: {source} reads signals {by_column[col]} and {sig} from the same "
                f"column {col!r}; each signal needs its own column. Fix the column map."
            )
        by_column[col] = sig
