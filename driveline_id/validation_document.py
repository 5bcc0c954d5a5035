"""The outcome of a validation as the ``drvid.validation/1`` document and as the text
table ``drvid validate`` prints."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from .models import OUTPUT_NAMES

if TYPE_CHECKING:
    from .prediction import Prediction
    from .resid import ChannelTests
    from .validate import LogValidation, ModelValidation, ValidationResult

SCHEMA = "drvid.validation/1"
CHANNEL_LABELS = {"engine_speed": "engine", "transmission_speed": "transmission",
                  "wheel_speed": "wheel"}


# --------------------------------------------------------------------------------------
# YAML document
# --------------------------------------------------------------------------------------
RESIDUALS_USED = ("one-step prediction errors of the model's Kalman predictor at the logging "
                  "instants (each reading at its time stamp minus its cog delay, the input "
                  "as logged; noise model fitted by maximum likelihood), each divided by its "
                  "predicted standard deviation")


def verdict_rule(level: float) -> str:
    """The residual tests' verdict rule, in words."""
    return (f"fail if p < {level:g}: Ljung-Box Q of the autocorrelation at lags 1..L "
            f"(chi-square, L dof); cross-correlation with the prewhitened u at lags -L..L, "
            f"Q = sum_k (sum_t e(t) a(t-k))^2 / sum_t e(t)^2 a(t-k)^2 (chi-square, 2L+1 dof)")


def _tests_dict(tests: dict[str, ChannelTests]) -> dict:
    return {ch: {"whiteness": t.whiteness.verdict, "independence": t.independence.verdict,
                 "autocorrelation": t.whiteness.as_dict(),
                 "cross_correlation": t.independence.as_dict()}
            for ch, t in tests.items()}


def _round(d: dict[str, float], nd: int = 4) -> dict[str, float]:
    return {k: float(f"{v:.{nd + 2}g}") if math.isfinite(v) else v for k, v in d.items()}


def _prediction_entry(pred: Prediction | None, fp: dict[str, float] | None) -> dict:
    if pred is None or fp is None:
        return {}
    return {"prediction": {"horizon_samples": pred.horizon,
                           "horizon_s": round(pred.horizon_s, 6),
                           "nrmse_fit_percent": _round(fp)}}


def _log_entry(lv: LogValidation) -> dict:
    ev = lv.evaluation
    return {
        "file": lv.data.path, "part": lv.data.part, "gear": lv.data.gear,
        **({"segment": [round(x, 3) for x in lv.data.segment]} if lv.data.segment else {}),
        "ratios": lv.ratios,
        "time_s": [round(float(ev.t[0]), 4), round(float(ev.t[-1]), 4)],
        "samples": ev.n,
        "nrmse_fit_percent": _round(lv.fit_percent),
        **_prediction_entry(lv.prediction, lv.prediction_fit_percent),
        "rms": _round(lv.rms),
        "cost": float(ev.cost),
        "cost_per_sample": float(ev.cost_per_sample),
        "residual_tests": _tests_dict(lv.tests),
        "load": {"value": float(ev.load), "unit": "Nm",
                 "source": "estimated on this data" if lv.load_estimated else "fitted"},
        "initial_state": {"names": list(ev.state_names), "values": [float(v) for v in ev.x0]},
        "settling_time_s": round(lv.settling.required_s, 3),
    }


def _model_entry(mv: ModelValidation, plots: dict[str, str] | None) -> dict:
    fp = mv.fit_percent
    ver = mv.verdicts
    entry = {
        "params_file": mv.params.path,
        "model": mv.model_name,
        "nrmse_fit_percent": _round(fp),
        **_prediction_entry(mv.logs[0].prediction, mv.prediction_fit_percent),
        "rms": _round(mv.rms),
        "cost_per_sample": float(mv.cost_per_sample),
        "residual_tests": ver if len(mv.logs) > 1 else _tests_dict(mv.logs[0].tests),
        "logs": [_log_entry(lv) for lv in mv.logs],
    }
    if plots:
        entry["plots"] = dict(plots)
    return entry


def validation_document(result: ValidationResult,
                        plots: dict[str, dict[str, str]] | None = None,
                        extra_plots: dict[str, str] | None = None) -> dict:
    """The ``drvid.validation/1`` document (docs/file-formats.md) as a dict.

    One params file: its figures at the top level. Several: a ``models:`` list
    with one entry per params file, in the order given.
    """
    plots = plots or {}
    d0 = result.data[0].prepared
    doc: dict = {"schema": SCHEMA}
    data = {
        "files": [d.path for d in result.data],
        "part": result.part,
        "resample_hz": d0.rate_hz, "filter_hz": d0.filter_hz,
    }
    settings = {
        "residuals": RESIDUALS_USED,
        "samples": [lv.test_samples for lv in result.models[0].logs],
        "lags": result.lags, "level": result.level,
        "whiteness": "Ljung-Box test of the autocorrelation, lags 1..L",
        "independence": "cross-correlation with the prewhitened u, lags -L..L",
        "rule": verdict_rule(result.level),
        "noise_model": [lv.readings.noise.as_dict() for lv in result.models[0].logs
                        if lv.readings is not None and lv.readings.noise is not None],
    }
    entries = [_model_entry(mv, plots.get(mv.label)) for mv in result.models]
    if len(entries) == 1:
        e = entries[0]
        doc["params_file"] = e.pop("params_file")
        doc["model"] = e.pop("model")
        doc["data"] = data
        doc.update(e)
    else:
        doc["data"] = data
        doc["models"] = entries
    doc["residual_test_settings"] = settings
    if extra_plots:
        doc["comparison_plots"] = dict(extra_plots)
    if result.warnings:
        doc["warnings"] = list(result.warnings)
    return doc


# --------------------------------------------------------------------------------------
# text table
# --------------------------------------------------------------------------------------
def format_table(result: ValidationResult) -> str:
    """Figures of every model side by side: one column per params file."""
    ms = result.models
    labels = [mv.label for mv in ms]
    w = max(12, *(len(s) for s in labels), *(len(mv.model_name) for mv in ms)) + 2
    head = 24 + (len(f"{result.horizon}-step ") if result.horizon else 0)
    lines = []
    for d in result.data:
        p = d.prepared
        what = "validation part" if d.part == "validation" else "whole log"
        lines.append(f"data: {d.path} ({what}, {p.t[0]:.2f}-{p.t[-1]:.2f} s, gear {d.gear}, "
                     f"{len(p)} samples at {p.rate_hz:g} Hz)")
    n_tested = [min((v for v in lv.test_samples.values() if v), default=0) for lv in ms[0].logs]
    lines.append(f"residual tests on one-step prediction errors at the logging instants "
                 f"(N = {', '.join(map(str, n_tested))}"
                 f" readings per speed), lags up to {result.lags}, level {result.level:g}")
    lines.append("")

    def row(name: str, cells: Sequence[str]) -> str:
        return f"{name:<{head}}" + "".join(f"{c:>{w}}" for c in cells)

    lines.append(row("", labels))
    lines.append(row("model", [mv.model_name for mv in ms]))
    lines.append("-" * (head + w * len(ms)))
    for ch in OUTPUT_NAMES:
        lines.append(row(f"fit % {CHANNEL_LABELS[ch]}", [f"{mv.fit_percent[ch]:.1f}"
                                                          for mv in ms]))
    if result.horizon:
        for ch in OUTPUT_NAMES:
            lines.append(row(f"{result.horizon}-step fit % {CHANNEL_LABELS[ch]}",
                             [f"{mv.prediction_fit_percent[ch]:.1f}" for mv in ms]))
    for ch in OUTPUT_NAMES:
        lines.append(row(f"RMS {CHANNEL_LABELS[ch]} [rad/s]", [f"{mv.rms[ch]:.4g}"
                                                                for mv in ms]))
    lines.append(row("cost (3.2) / sample", [f"{mv.cost_per_sample:.4g}" for mv in ms]))
    for kind in ("whiteness", "independence"):
        for ch in OUTPUT_NAMES:
            cells = []
            for mv in ms:
                v = mv.verdicts[ch][kind]
                if len(mv.logs) == 1 and v != "n/a":
                    t = getattr(mv.logs[0].tests[ch], kind)
                    v = f"{v} (p = {t.p_value:.2g})"
                cells.append(v)
            lines.append(row(f"{kind} {CHANNEL_LABELS[ch]}", cells))
    loads = []
    for mv in ms:
        loads.append(", ".join(f"{lv.evaluation.load:.0f}" for lv in mv.logs)
                     + (" (est.)" if mv.logs[0].load_estimated else " (fitted)"))
    lines.append(row("load [Nm]", loads))
    lines.append("")
    if result.horizon:
        lv0 = ms[0].logs[0]
        lines.append(f"{result.horizon}-step fit %: predictions {lv0.prediction.horizon_s:g} s "
                     f"ahead from the model's Kalman filter of the measured speeds (fit %: "
                     f"simulation from the initial state alone)")
    lines.append(f"verdicts: {verdict_rule(result.level)}")
    return "\n".join(lines)
