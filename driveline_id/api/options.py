"""Fit settings from command-line style options: one resolution for ``drvid fit``,
``drvid fit-batch`` and scripts that take the same options."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import UsageError
from ..models import build_model
from ..models.gears import SPLIT_NAMES
from ..params import check_parameter_values, read_params
from ..pipeline import Settings, command_line_rates, default_model, parse_assignments
from ..vehicle import load_vehicle

#: parameters that mean the same in Model 1 and in the clutch models 2 and 3 (J1, J2,
#: b1, b2 are other inertias and frictions there): the only ones --init carries across
SHARED_ACROSS_FAMILIES = ("alpha", "alpha_b", "c_w")


@dataclass
class ResolvedOptions:
    """Fit settings and what the user should be told about them."""

    settings: Settings
    notes: list[str] = field(default_factory=list)   # warnings naming the --init file
    init_gear: int | None = None                      # the gear of the --init fit


def start_values_from(path: str, target, gear: int | None
                      ) -> tuple[dict[str, float], list[str], int]:
    """Starting values from an ``--init`` params file, only those of the ``target`` model.

    Returns the values, warnings (another model, another gear) that name the
    file, and the file's gear.
    """
    pf = read_params(path)
    source = build_model(pf.model_name, i_t=pf.ratios["i_t"], i_f=pf.ratios["i_f"])
    same_family = source.structure["clutch"] == target.structure["clutch"]
    usable = set(target.param_names) if same_family else set(SHARED_ACROSS_FAMILIES)
    values = {k: v for k, v in pf.values.items() if k != "l" and k in usable}
    dropped = sorted(k for k in pf.values if k != "l" and k not in values)
    notes = []
    if pf.model_name != target.name or dropped:
        used = ", ".join(sorted(values)) or "none"
        notes.append(f"--init {path} is a fit of {pf.model_name}, not of {target.name}: "
                     f"starting values taken for {used}"
                     + (f"; ignored {', '.join(dropped)}" if dropped else ""))
    if gear is not None and pf.gear != gear:
        notes.append(f"--init {path} is a fit in gear {pf.gear}, not gear {gear}: the "
                     f"gear-dependent values (J1, b1) start from gear {pf.gear}'s")
    return values, notes, pf.gear


def resolve_fit_options(*, model: str | None, gear: int | None, vehicle: str | None,
                        fix: Sequence[str] = (), init: str | None = None,
                        rate_hz: float | None = None, filter_hz: float | None = None,
                        no_cog: bool = False, **fields: Any) -> ResolvedOptions:
    """The :class:`~driveline_id.pipeline.Settings` of a fit given as options.

    ``model`` defaults to the vehicle config's; ``fix`` holds ``NAME=VALUE`` texts
    (checked against the model: a name it lacks or an impossible value is a
    :class:`UsageError`); ``init`` a params file whose values of this model start
    the fit; ``rate_hz``/``filter_hz`` None for the plant's defaults; ``fields``
    any other field of ``Settings`` (``split``, ``substeps``, ``free``, ...).
    """
    veh = load_vehicle(vehicle)
    model = model or default_model(veh)
    target = build_model(model, gear=gear or 1, vehicle=veh)
    rate_hz, filter_hz, auto_filter = command_line_rates(veh, rate_hz, filter_hz)
    fixed = parse_assignments(fix, "--fix")
    unknown = [n for n in fixed if n not in target.param_names and n not in SPLIT_NAMES]
    if unknown:
        raise UsageError(f"--fix {unknown[0]}: {target.name} has no parameter {unknown[0]!r} "
                         f"(it has {', '.join(target.param_names)})")
    check_parameter_values(fixed, target, "--fix", error=UsageError)
    start, notes, init_gear = start_values_from(init, target, gear) if init else ({}, [], None)
    settings = Settings(model=model, gear=gear, vehicle=vehicle, rate_hz=rate_hz,
                        filter_hz=filter_hz, auto_filter=auto_filter, fix=fixed, init=start,
                        cog_correction=not no_cog, **fields)
    return ResolvedOptions(settings, notes, init_gear)
