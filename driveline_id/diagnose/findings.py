"""What a step of the search found: the effect added, where it showed, and what the
data cannot tell it from.

A *finding* is the best significant candidate of a step (:func:`choose`). Its
evidence names the channel whose part of the validation cost (3.2) fell most, the
flagged windows the effect cleared and the operating condition on that channel
(:mod:`.locate`); candidates within ``indistinct_ratio`` of its gap reduction are
listed as alternatives, with what separates a drive-shaft backlash (2.53) from a
soft clutch stage (fig. 3.15) when both explain about the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..models import OUTPUT_NAMES
from .locate import Location, _condition_on, _window_index, ev_dt
from .options import EFFECT_CONDITION, EFFECT_PARAMETERS, PROPELLER_NOTE, DiagnoseOptions
from .stages import Stage
from .statistics import Candidate


@dataclass
class Finding:
    """An effect added in one step."""

    step: int
    effect: str
    alternatives: list[str]
    alternatives_reason: str
    evidence: dict
    candidate: Candidate
    before: Stage
    after: Stage
    parameters: dict
    #: what separates the effect from its alternatives, and the test that would
    alternatives_evidence: dict = field(default_factory=dict)

    @property
    def gap_before(self) -> float:
        return self.before.gap

    @property
    def gap_after(self) -> float:
        return self.after.gap

    @property
    def reduction_percent(self) -> float:
        return 100.0 * (1.0 - self.gap_after / self.gap_before) if self.gap_before > 0 else 0.0


@dataclass
class Step:
    """One round of the loop: the model, where it disagrees, every candidate tested."""

    step: int
    stage: Stage
    locations: list[Location]
    candidates: list[Candidate]
    chosen: Candidate | None = None


def _effect_parameters(effect: str, st: Stage) -> dict:
    m = st.model
    out = {}
    for n in EFFECT_PARAMETERS[effect]:
        if n in m.param_names:
            out[n] = {"value": float(st.values[n]), "std": float(st.fit.std[0].get(n, 0.0)),
                      "unit": m.spec(n).unit}
            if n in st.fit.fixed_names:
                out[n]["fixed"] = True
    return out


def _evidence(cand: Candidate, before: Step, opts: DiagnoseOptions) -> dict:
    """Where the added effect showed: channel with the largest cost drop (or, when the
    total fell less than ``min_reduction_percent``, the channel whose part fell most),
    the windows it cleared, the operating condition."""
    effect, after = cand.effect, cand.stage
    cb, ca_ = before.stage.channel_cost, after.channel_cost
    if cand.reduction_percent >= opts.min_reduction_percent:
        channel = max(OUTPUT_NAMES, key=lambda c: cb[c] - ca_[c])
    else:
        channel = max(OUTPUT_NAMES, key=lambda c: cand.channel_reduction_percent[c])
    # the log where the gap shrank most
    best_d, best_drop = 0, -np.inf
    for d, (e0, e1) in enumerate(zip(before.stage.evaluations, after.evaluations, strict=True)):
        drop = e0.cost - e1.cost
        if drop > best_drop:
            best_d, best_drop = d, drop
    loc = before.locations[best_d]
    ev1 = after.evaluations[best_d]
    cw = loc.channels[channel]
    c = OUTPUT_NAMES.index(channel)
    r1 = ev1.y - ev1.y_hat
    idx = _window_index(ev1.t, cw.edges)
    e1 = np.array([float(np.sum(r1[i, c] ** 2)) * ev_dt(ev1) for i in idx])
    drop = cw.energy - e1
    cleared = cw.flagged & (e1 < 0.5 * cw.energy)
    if not np.any(cleared):
        order = np.argsort(-drop)[:3]
        cleared = np.zeros_like(cw.flagged)
        cleared[order[drop[order] > 0]] = True
    windows = [[round(float(a), 2), round(float(b), 2)]
               for (a, b), f in zip(cw.edges, cleared, strict=True) if f]
    cond = loc.conditions.get(EFFECT_CONDITION.get(effect, ""), {})
    if "mask" in cond:
        text = _condition_on(cond, channel, loc.residual, loc.channels)["text"]
    else:
        text = cond.get("text", "")
    if effect == "transmission_sensor_lag":
        text = "phase lag vs engine speed: " + text
    ev = {"channel": channel, "windows_s": windows, "condition": text}
    if len(before.stage.evaluations) > 1:
        ev["log"] = loc.log
    ev["channel_gap_before"] = round(cb[channel], 6)
    ev["channel_gap_after"] = round(ca_[channel], 6)
    return ev


#: candidates that make a soft zone near zero torque, in the drive shaft or in the clutch
SOFT_ZONE = ("drive_shaft_backlash", "clutch_nonlinearity", "clutch_flexibility")


def _separating_evidence(best: Candidate, others: Sequence[Candidate], step: Step) -> dict:
    """What tells a drive-shaft backlash from a soft clutch stage when both explain about
    the same: where the misfit sits (drive-shaft torque near zero vs clutch torque in
    the soft stage), which channel each candidate improves, and the manoeuvre that
    separates them."""
    names = {best.effect, *(c.effect for c in others)}
    if "drive_shaft_backlash" not in names or not names & {"clutch_nonlinearity",
                                                          "clutch_flexibility"}:
        return {}
    loc = step.locations[0] if step.locations else None
    out: dict = {"channel_reduction_percent": {
        c.effect: {k: round(v, 1) for k, v in c.channel_reduction_percent.items()}
        for c in (best, *others) if c.effect in SOFT_ZONE}}
    if loc is not None:
        for key, where in (("drive_shaft_torque_zero", "drive shaft"),
                           ("clutch_torque_low", "clutch")):
            cond = loc.conditions.get(key)
            if cond is not None:
                out[f"misfit_at_low_{where.replace(' ', '_')}_torque"] = cond.get("text", "")
    out["manoeuvre"] = (
        "a slow torque reversal (pedal from drive to coast over 2-3 s) at constant speed in "
        "two gears: a drive-shaft play shows as a jump of the wheel speed against the "
        "transmission speed when the drive-shaft torque crosses zero, at the same wheel "
        "torque in both gears; a soft clutch stage as engine-transmission slip when the "
        "clutch torque is small, at the same engine torque in both gears (the drive-shaft "
        "torque for a given clutch torque grows with the ratio)")
    return out


def _choose(step: Step, current: Stage, opts: DiagnoseOptions) -> Finding | None:
    """The best significant candidate of a step as a finding, with the alternatives the
    data cannot tell from it; None if no candidate is significant."""
    sig = sorted((c for c in step.candidates if c.significant),
                 key=lambda c: -c.reduction_percent)
    if not sig:
        return None
    best = sig[0]
    step.chosen = best
    close = [c for c in sig[1:]
             if c.reduction_percent > opts.indistinct_ratio * best.reduction_percent]
    alts = [c.effect for c in close]
    reason = ""
    if alts:
        reason = ("the data cannot tell these apart: gap reductions "
                  + ", ".join(f"{c.effect} {c.reduction_percent:.1f} %"
                              for c in sig if c.effect in [best.effect, *alts])
                  + f" (within {100 * (1 - opts.indistinct_ratio):.0f} % of each other)")
    if best.effect == "propeller_shaft_flexibility":
        reason = (reason + "; " if reason else "") + PROPELLER_NOTE.replace(
            "the drive-shaft k and c of the current model absorb it",
            "a different drive-shaft k, c may explain the same data")
    assert best.stage is not None
    return Finding(step.step, best.effect, alts, reason, _evidence(best, step, opts), best,
                   current, best.stage, _effect_parameters(best.effect, best.stage),
                   _separating_evidence(best, close, step))



def drop_added_alternatives(findings: Sequence[Finding]) -> None:
    """Take off each finding's alternatives those a later step added: they were separate
    effects, not the same one told apart badly."""
    added = {f.effect for f in findings}
    for f in findings:
        if any(a in added for a in f.alternatives):
            f.alternatives = [a for a in f.alternatives if a not in added]
            if not f.alternatives:
                f.alternatives_reason = ""
                f.alternatives_evidence = {}
