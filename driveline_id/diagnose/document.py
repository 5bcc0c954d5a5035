"""The diagnosis as a document (``drvid.diagnosis/1``) and as a readable account."""

from __future__ import annotations

import numpy as np

from ..models import OUTPUT_NAMES
from ..sensors import sensor_lines
from ..yamlio import yaml_ready
from .options import SCHEMA
from .search import Diagnosis, Step
from .stages import Stage
from .statistics import MIN_WINDOWS, TEST_NAME

#: the account says that a model extrapolates when its validation cost is this many
#: times its estimation cost
EXTRAPOLATION_FACTOR = 3.0


def _r(v: float, n: int = 6) -> float:
    if v is None or not np.isfinite(v):
        return float("nan")
    return float(f"{v:.{n}g}")


def _finding_doc(f) -> dict:
    """One added effect: the evidence, the test and the gap before and after it."""
    c = f.candidate
    e = {
        "effect": f.effect,
        "alternatives": list(f.alternatives),
        "evidence": f.evidence,
        "test": _test_doc(c),
        "gap_before": _r(f.gap_before),
        "gap_after": _r(f.gap_after),
        "reduction_percent": round(f.reduction_percent, 2),
        "channel_reduction_percent": {k: round(v, 2) for k, v in
                                      c.channel_reduction_percent.items()},
        "parameters": f.parameters,
        "model_before": f.before.model_name,
        "model_after": f.after.model_name,
    }
    if f.alternatives_reason:
        e["alternatives_reason"] = f.alternatives_reason
    if f.alternatives_evidence:
        e["alternatives_evidence"] = f.alternatives_evidence
    return e


def _rejected_doc(c) -> dict:
    """A candidate of the last round not added: its reduction, p-value and why."""
    return {"effect": c.effect, "reduction_percent": round(c.reduction_percent, 2)
            if np.isfinite(c.reduction_percent) else None,
            "p_value": _r(c.p_value, 4) if np.isfinite(c.p_value) else None,
            "reason": c.reason}


def _candidate_doc(c) -> dict:
    """A candidate as tested in one step: gap, reductions and the test statistics."""
    return {"effect": c.effect, "model": c.model_name, "gap": _r(c.gap),
            "reduction_percent": round(c.reduction_percent, 2)
            if np.isfinite(c.reduction_percent) else None,
            "channel_reduction_percent": {
                k: round(v, 2) for k, v in c.channel_reduction_percent.items()},
            "statistic": _r(c.statistic), "p_value": _r(c.p_value, 4),
            "delta_bic": _r(c.delta_bic), "q": c.q, "windows": c.windows,
            "significant": c.significant, "reason": c.reason,
            "iterations": c.iterations, "wall_s": round(c.wall_s, 2)}


def _step_doc(s: Step) -> dict:
    """One round: the model's gap, where it disagrees (first log) and every candidate."""
    return {
        "step": s.step, "model": s.stage.model_name, "gap": _r(s.stage.gap),
        "fit_percent": {k: round(v, 2) for k, v in s.stage.fit_percent.items()},
        "channel_gap": {k: _r(v) for k, v in s.stage.channel_cost.items()},
        "flagged_windows_s": {ch: s.locations[0].channels[ch].flagged_windows
                              for ch in OUTPUT_NAMES} if s.locations else {},
        "conditions": {k: _cond_doc(c) for k, c in s.locations[0].conditions.items()}
        if s.locations else {},
        "candidates": [_candidate_doc(c) for c in s.candidates],
        "added": s.chosen.effect if s.chosen is not None else None,
    }


def _decision_doc(o) -> dict:
    """The significance test and the thresholds a finding had to pass."""
    return {
        "name": TEST_NAME,
        "description": "one-step predictions of the readings at the logging instants of "
                       "the validation parts (Kalman predictor of each model, noise "
                       "model fitted by maximum likelihood); the log-likelihood gain of "
                       "each reading summed per window, one-sided t-test of the window "
                       "sums over every fold and log; significant if p < alpha_level "
                       "and the validation gap (cost (3.2) per sample) shrinks by at "
                       "least min_reduction_percent, or shrinks and one channel's part "
                       "by at least min_channel_reduction_percent",
        "alpha_level": o.alpha_level, "window_s": o.window_s,
        "min_windows": MIN_WINDOWS,
        "min_reduction_percent": o.min_reduction_percent,
        "min_channel_reduction_percent": o.min_channel_reduction_percent,
        "indistinct_ratio": o.indistinct_ratio,
        "cross_validated": o.cross_validate,
    }


def diagnosis_document(diag: Diagnosis, sources: dict | None = None) -> dict:
    """The ``drvid.diagnosis/1`` YAML form (docs/file-formats.md) as a dict."""
    o = diag.options
    doc = {
        "schema": SCHEMA,
        "start_model": diag.start_model,
        "final_model": diag.final_model,
        "final_params_model": diag.final.model_name,
        "findings": [_finding_doc(f) for f in diag.findings],
        "rejected": [_rejected_doc(c) for c in diag.rejected],
        "complete": not diag.untested,
        "gap": {"start": _r(diag.start.gap), "final": _r(diag.final.gap),
                "reduction_percent": round(100 * (1 - diag.final.gap / diag.start.gap), 2)
                if diag.start.gap > 0 else 0.0,
                "unit": "validation cost (3.2) per sample"},
        "test": _decision_doc(o),
        "sensors": diag.sensors,
        "held_parameters": diag.held,
        "folds": [_fold_doc(diag.start, k) for k in range(len(diag.start.folds))],
        "locate": {"window_s": o.window_s, "flag_factor": o.flag_factor},
        "steps": [_step_doc(s) for s in diag.steps],
        "wall_s": round(diag.wall_s, 1),
    }
    if sources:
        doc["data"] = sources
    return yaml_ready(doc)


def _cond_doc(c: dict) -> dict:
    out = {}
    for k, v in c.items():
        if k in ("mask", "window", "what", "name"):
            continue
        if isinstance(v, float):
            v = _r(v, 4)
        out[k] = v
    return out


def account(diag: Diagnosis) -> str:
    """A readable account: where the disagreement is, which effect explains it, how
    much the gap shrank, what is left."""
    lines = []
    s0 = diag.steps[0]
    st = s0.stage
    lines.append(f"start model {diag.start_model}: validation gap {st.gap:.4g} per sample "
                 f"(cost (3.2)), fit % " + _fp(st.fit_percent))
    if diag.sensors:
        free = "cog_wheel_averaging" in diag.start.model_name
        lines.append("sensor timing (estimated first; " +
                     ("the cogs these data determine free in every model of the search):"
                      if free else "held in the search):"))
        lines += ["  " + x for x in sensor_lines(diag.sensors)]
    for h in diag.held.values():
        lines.append(f"held: {h['reason']} ({h['cause']})")
    lines += _extrapolation_lines(diag.start)
    lines.append("where the disagreement is:")
    lines += ["  " + x for x in _where(s0, diag.options.flag_factor)]
    if not diag.findings:
        lines.append("no significant missing effect was found "
                     f"(predictive-gain test p < {diag.options.alpha_level:g} and a gap "
                     f"reduction of at least "
                     f"{diag.options.min_reduction_percent:g} % (or "
                     f"{diag.options.min_channel_reduction_percent:g} % on one channel) "
                     f"required).")
    untested = diag.untested
    if untested:
        lines.append(f"incomplete: {', '.join(untested)} not tested within the time budget "
                     f"of {diag.options.time_budget_s:g} s")
    for f in diag.findings:
        lines.append("")
        alt = (f" or {' or '.join(f.alternatives)}" if f.alternatives else "")
        lines.append(f"step {f.step}: {f.effect}{alt} explains it "
                     f"(t = {f.candidate.statistic:.3g} over {f.candidate.windows} windows, "
                     f"p = {f.candidate.p_value:.2g})")
        if f.alternatives_reason:
            lines.append(f"  note: {f.alternatives_reason}")
        for k, v in f.alternatives_evidence.items():
            if isinstance(v, str):
                lines.append(f"  {k.replace('_', ' ')}: {v}")
        ev = f.evidence
        lines.append(f"  showed in {ev['channel']}"
                     + (f", windows {_fmt_windows(ev['windows_s'])}" if ev["windows_s"] else ""))
        if ev.get("condition"):
            lines.append(f"  condition: {ev['condition']}")
        lines.append(f"  gap {f.gap_before:.4g} -> {f.gap_after:.4g} per sample "
                     f"({f.reduction_percent:.1f} % smaller); fit % " + _fp(f.after.fit_percent))
        for n, p in f.parameters.items():
            fx = " (fixed)" if p.get("fixed") else f" +- {p['std']:.3g}"
            lines.append(f"  {n} = {p['value']:.4g}{fx} {p['unit']}")
    lines.append("")
    lines.append(_table(diag))
    lines.append("")
    last = diag.steps[-1]
    lines.append(f"what is left with {diag.final_model}: gap {diag.final.gap:.4g} per sample, "
                 f"fit % " + _fp(diag.final.fit_percent))
    lines += ["  " + x for x in _where(last, diag.options.flag_factor, only_standing_out=True)]
    rej = diag.rejected
    if rej:
        lines.append("not added:")
        for c in rej:
            red = (f"{c.reduction_percent:5.1f} %" if np.isfinite(c.reduction_percent)
                   else "   -   ")
            lines.append(f"  {c.effect:<28} {red}  {c.reason}")
            if c.effect == "quadratic_air_drag" and c.stage is not None:
                lines += ["    " + x for x in _drag_lines(c.stage)]
    return "\n".join(lines)


def _drag_lines(stage: Stage) -> list[str]:
    """Why a quadratic air drag could not be found, with the numbers: its fitted
    coefficient, and how far a drag of the vehicle's c_w departs from the straight line
    that the linear drag and the load make of it over each fitted part's speed range."""
    m = stage.model
    veh = m.vehicle
    k_cfg = 0.5 * veh.truck["c_w"] * veh.truck["A_a"] * veh.truck["rho_a"] * veh.truck["r_w"] ** 3
    out = []
    for f in stage.folds:
        cw = f.fit.values[0].get("c_w", float("nan"))
        sd = f.fit.std[0].get("c_w", float("nan"))
        w = np.concatenate([d.y[:, 2] for d in f.fitted])
        lo, hi = float(np.min(w)), float(np.max(w))
        # the least-squares line through k w^2 over [lo, hi] departs from it by k W^2 / 6
        # at the ends
        dev = k_cfg * (hi - lo) ** 2 / 6.0
        lstd = f.fit.load_std[0] if f.fit.load_std else float("nan")
        out.append(f"{f.name}: c_w = {cw:.3g} +- {sd:.2g} from wheel speeds {lo:.3g}-{hi:.3g} "
                   f"rad/s; over that range a drag of c_w {veh.truck['c_w']:g} departs from "
                   f"a linear drag and a constant load by at most {dev:.0f} Nm at the wheel "
                   f"(the load alone is known to +- {lstd:.0f} Nm)")
    return out


def _test_doc(c) -> dict:
    return {"name": c.test, "statistic": _r(c.statistic), "p_value": _r(c.p_value, 4),
            "windows": c.windows, "readings": c.readings, "q": c.q,
            "loglik_gain": _r(c.loglik_gain), "delta_bic": _r(c.delta_bic)}


def _part_ranges(datasets) -> dict:
    """Wheel speed and input ranges of some data parts."""
    w = np.concatenate([d.y[:, 2] for d in datasets])
    u = np.concatenate([d.u for d in datasets])
    t = [[round(float(d.t[0]), 2), round(float(d.t[-1]), 2)] for d in datasets]
    return {"time_s": t, "wheel_speed_rad_s": [round(float(w.min()), 3), round(float(w.max()), 3)],
            "u_Nm": [round(float(u.min()), 1), round(float(u.max()), 1)]}


def _fold_doc(stage: Stage, k: int) -> dict:
    f = stage.folds[k]
    return {"name": f.name, "model": stage.model_name,
            "estimation_cost_per_sample": _r(f.estimation_cost_per_sample),
            "validation_cost_per_sample": _r(f.validation_cost_per_sample),
            "fitted": _part_ranges(f.fitted), "validated": _part_ranges(f.validated)}


def _extrapolation_lines(stage: Stage) -> list[str]:
    """Folds whose validation cost is several times their estimation cost, with each
    part's operating range: the model extrapolates there."""
    out = []
    for k in range(len(stage.folds)):
        d = _fold_doc(stage, k)
        e, v = d["estimation_cost_per_sample"], d["validation_cost_per_sample"]
        if e > 0 and v > EXTRAPOLATION_FACTOR * e:
            fr, vr = d["fitted"], d["validated"]
            out.append(
                f"{d['name']}: validation cost {v:.4g} per sample is {v / e:.1f}x the "
                f"estimation cost {e:.4g}: the model extrapolates badly. Fitted on wheel "
                f"speeds {fr['wheel_speed_rad_s'][0]:.3g}-{fr['wheel_speed_rad_s'][1]:.3g} "
                f"rad/s, u {fr['u_Nm'][0]:.0f}-{fr['u_Nm'][1]:.0f} Nm; validated on "
                f"{vr['wheel_speed_rad_s'][0]:.3g}-{vr['wheel_speed_rad_s'][1]:.3g} rad/s, "
                f"u {vr['u_Nm'][0]:.0f}-{vr['u_Nm'][1]:.0f} Nm")
    return out


def _fp(fp: dict) -> str:
    return ", ".join(f"{k.split('_')[0]} {v:.1f}" for k, v in fp.items())


def _fmt_windows(w: list, n: int = 6) -> str:
    s = ", ".join(f"{a:g}-{b:g} s" for a, b in w[:n])
    return s + (f" (+{len(w) - n} more)" if len(w) > n else "")


def _stands_out(c: dict) -> bool:
    """A condition worth printing in the summary of what is left."""
    if c.get("name") == "phase_lag":
        return abs(c.get("correlation", 0.0)) >= 0.5
    if c.get("name") == "high_speed":
        return abs(c.get("correlation", 0.0)) >= 0.5
    if c.get("name") == "second_resonance":
        return bool(c.get("separate"))
    r = c.get("energy_ratio", float("nan"))
    return bool(np.isfinite(r) and r >= 2.0)


def _where(step: Step, flag_factor: float, only_standing_out: bool = False) -> list[str]:
    out = []
    for loc in step.locations:
        head = f"{loc.log}: " if len(step.locations) > 1 else ""
        share = ", ".join(f"{k.split('_')[0]} {100 * v:.0f} %"
                          for k, v in loc.channel_share.items())
        out.append(f"{head}share of the gap per channel: {share}")
        ch = loc.main_channel()
        fw = loc.channels[ch].flagged_windows
        out.append(f"{head}{ch}: {len(fw)} flagged windows (> "
                   f"{flag_factor:g}x the median window energy)"
                   + (f": {_fmt_windows(fw)}" if fw else ""))
        shown = 0
        for key in ("phase_lag", "drive_shaft_torque_zero", "clutch_torque_low", "high_speed",
                    "second_resonance"):
            c = loc.conditions.get(key)
            if c is None or (only_standing_out and not _stands_out(c)):
                continue
            out.append(f"{head}- {c['text']}")
            shown += 1
        if only_standing_out and not shown:
            out.append(f"{head}- no operating condition stands out")
    return out


def _table(diag: Diagnosis) -> str:
    rows = [f"{'step':<5} {'model':<58} {'gap':>10} {'change':>8}  fit % (engine, trans, wheel)"]
    prev = None
    for s in diag.steps:
        g = s.stage.gap
        ch = f"{100 * (g / prev - 1):+7.1f}%" if prev else " " * 8
        fp = s.stage.fit_percent
        rows.append(f"{s.step - 1:<5} {s.stage.model_name:<58} {g:10.4g} {ch}  "
                    f"{fp['engine_speed']:5.1f} {fp['transmission_speed']:5.1f} "
                    f"{fp['wheel_speed']:5.1f}")
        prev = g
    return "\n".join(rows)
