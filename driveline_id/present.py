"""Tables of drvid's output files, for people and for scripts (``drvid show``).

Each file kind becomes one table (column names, rows of plain values), printed as
aligned text, CSV, JSON (a list of objects) or Markdown:

* params (``drvid.params/1``): parameter, value, std, relative std, unit, note
  (fixed, the row's flags), then the gear-independent physical set;
* validation (``drvid.validation/1``): per speed, fit %, RMS, whiteness and
  independence with their p-values;
* diagnosis (``drvid.diagnosis/1``): every candidate effect, found or not, with its
  gap reduction, p-value and reason;
* controller (``drvid.controller/1`` and ``/2``): gains, margins and closed-loop poles;
  for ``/2`` also the sampled controller's gains and margins.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any

import yaml

from .errors import InputError
from .yamlio import load_yaml

FORMATS = ("text", "csv", "json", "markdown")


def _params(doc: dict) -> tuple[list[str], list[list[Any]]]:
    rows = []
    for name, e in (doc.get("parameters") or {}).items():
        e = e if isinstance(e, dict) else {"value": e}
        v, s = e.get("value"), e.get("std")
        rel = (100.0 * s / abs(v) if isinstance(v, (int, float)) and v and
               isinstance(s, (int, float)) and not e.get("fixed") else None)
        note = "fixed" if e.get("fixed") else e.get("flag", "")
        rows.append([name, v, None if e.get("fixed") else s,
                     None if rel is None else round(rel, 1), e.get("unit", ""), note])
    for name, e in (doc.get("physical") or {}).items():
        v, s = e.get("value"), e.get("std")
        rel = 100.0 * s / abs(v) if v and isinstance(s, (int, float)) else None
        note = "gear-independent" + (f"; {e['flag']}" if e.get("flag") else "")
        rows.append([name, v, s, None if rel is None else round(rel, 1), e.get("unit", ""),
                     note])
    return ["parameter", "value", "std", "rel_std_percent", "unit", "note"], rows


def _validation(doc: dict) -> tuple[list[str], list[list[Any]]]:
    rows = []
    tests = doc.get("residual_tests") or {}
    for ch, fp in (doc.get("nrmse_fit_percent") or {}).items():
        t = tests.get(ch, {})
        rows.append([ch, fp, (doc.get("rms") or {}).get(ch),
                     t.get("whiteness"), (t.get("autocorrelation") or {}).get("p_value"),
                     t.get("independence"), (t.get("cross_correlation") or {}).get("p_value")])
    return ["speed", "fit_percent", "rms_rad_s", "whiteness", "whiteness_p", "independence",
            "independence_p"], rows


def _diagnosis(doc: dict) -> tuple[list[str], list[list[Any]]]:
    rows = []
    for f in doc.get("findings") or []:
        test = f.get("test") or {}
        rows.append([f.get("effect"), "found", f.get("reduction_percent"),
                     test.get("p_value"), ", ".join(f.get("alternatives") or []) or ""])
    for r in doc.get("rejected") or []:
        rows.append([r.get("effect"), "not added", r.get("reduction_percent"),
                     r.get("p_value"), r.get("reason", "")])
    return ["effect", "status", "gap_reduction_percent", "p_value", "note"], rows


def _complex_text(p: Any) -> str:
    """A pole written as ``[re, im]`` as ``re + im i``."""
    if isinstance(p, (list, tuple)) and len(p) == 2:
        re, im = float(p[0]), float(p[1])
        return f"{re:.6g}" if im == 0 else f"{re:.6g} {'+' if im > 0 else '-'} {abs(im):.6g}i"
    return str(p)


def _controller(doc: dict) -> tuple[list[str], list[list[Any]]]:
    rows = []
    for name, v in (doc.get("gains") or {}).items():
        rows.append(["gain", name, v if not isinstance(v, list) else ", ".join(map(_fmt, v))])
    for name, v in (doc.get("margins") or {}).items():
        rows.append(["margin", name, v])
    for p in doc.get("closed_loop_poles") or []:
        rows.append(["closed-loop pole", "1/s", _complex_text(p)])
    d = doc.get("discrete") or {}
    if d:
        rows.append(["sampled", "Ts_s", d.get("Ts")])
        for name, v in (d.get("gains") or {}).items():
            rows.append(["sampled gain", name,
                         v if not isinstance(v, list) else ", ".join(map(_fmt, v))])
        loop = d.get("loop") or {}
        for part in ("sampled", "sampled_with_lag"):
            for name, v in (loop.get(part) or {}).items():
                rows.append([f"{part.replace('_', ' ')} margin", name, v])
        for name, v in (loop.get("lost_by_sampling") or {}).items():
            rows.append(["lost by sampling", name, v])
    for w in doc.get("warnings") or []:
        rows.append(["warning", "", w])
    return ["what", "name", "value"], rows


_KINDS = {"drvid.params/1": _params, "drvid.validation/1": _validation,
          "drvid.diagnosis/1": _diagnosis, "drvid.controller/1": _controller,
          "drvid.controller/2": _controller}


def table(path: str) -> tuple[str, list[str], list[list[Any]]]:
    """(schema, columns, rows) of the drvid output file ``path``.

    Raises
    ------
    InputError
        A file that is not there, not YAML, or not one of drvid's output files.
    """
    try:
        with open(path, encoding="utf-8") as fh:
            doc = load_yaml(fh.read())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: not a readable YAML file ({str(exc)[:200]})") from None
    schema = doc.get("schema") if isinstance(doc, dict) else None
    if schema not in _KINDS:
        raise InputError(f"{path}: schema {schema!r} is not one drvid shows (known: "
                         f"{', '.join(_KINDS)})")
    cols, rows = _KINDS[schema](doc)
    return schema, cols, rows


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.6g}"
    if isinstance(v, dict):
        return str(v.get("value", v))
    return str(v)


def render(columns: list[str], rows: list[list[Any]], fmt: str = "text") -> str:
    """The table as ``text`` (aligned), ``csv``, ``json`` or ``markdown``."""
    if fmt == "json":
        return json.dumps([dict(zip(columns, r, strict=True)) for r in rows], indent=1,
                          default=str, allow_nan=True)
    cells = [[_fmt(v) for v in r] for r in rows]
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        w.writerows(cells)
        return buf.getvalue().rstrip("\n")
    if fmt == "markdown":
        out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in cells]
        return "\n".join(out)
    widths = [max([len(c)] + [len(r[k]) for r in cells]) for k, c in enumerate(columns)]
    line = [" ".join(c.ljust(widths[k]) for k, c in enumerate(columns)).rstrip()]
    line.append(" ".join("-" * w for w in widths))
    line += [" ".join(c.ljust(widths[k]) for k, c in enumerate(r)).rstrip() for r in cells]
    return "\n".join(line)
