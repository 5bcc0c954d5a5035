"""Validation plots (PNG, matplotlib Agg) and a self-contained HTML page.

Plots per params file (``TAG`` is the params file's name without suffix, e.g.
``params``; with several logs ``TAG_LOGSTEM``):

=============================  ===============================================================
``TAG_speeds.png``             drive-shaft torsion and the measured (solid) and simulated
                               (dashed) engine, transmission and wheel speed (thesis fig.
                               3.9, 3.11)
``TAG_transmission_zoom.png``  a few seconds of the transmission speed, measured and
                               simulated (fig. 3.12); the window where the measured speed
                               varies most
``TAG_torsion.png``            the estimated torsions: drive shaft and, for Models 2 and 3,
                               clutch (fig. 3.13, 3.14)
``TAG_residuals.png``          residuals y - y_hat of each speed over time
``TAG_correlation.png``        autocorrelation of each residual (lags 0..L) and its
                               cross-correlation with u (lags -L..L), with the 99 % bounds
``TAG_prediction.png``         with ``--horizon K``: measured speeds, the simulation and the
                               K-step-ahead prediction, each with its fit %
``comparison_transmission_zoom.png``  with several params files: the transmission-speed
                               window with every model's output (fig. 3.12)
``comparison_speeds.png``      with several params files: every model's simulated engine,
                               transmission and wheel speed over the whole data, its fit % in
                               the legend (``comparison_LOGSTEM_speeds.png`` with several logs)
``comparison_prediction.png``  the same for the K-step-ahead predictions (``--horizon K``)
=============================  ===============================================================

Everything is rendered into memory first (:func:`render_figures`), so that a
failure leaves no partial output; :func:`write_plots` and :func:`write_html`
then write the files atomically.
"""

from __future__ import annotations

import html
import io
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import atomic_write
from .errors import InputError
from .models import OUTPUT_NAMES
from .plotting import embedded_png, html_document
from .validate import (
    CHANNEL_LABELS,
    RESIDUALS_USED,
    LogValidation,
    ModelValidation,
    ValidationResult,
    format_table,
    verdict_rule,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: default length of the transmission-speed enlargement [s]
ZOOM_SECONDS = 5.0
#: plot kinds per (params file, log), in the order they appear in the HTML page
KINDS = ("speeds", "transmission_zoom", "torsion", "residuals", "correlation")
COMPARISON = "comparison_transmission_zoom"
#: with several params files, per log: every model's simulation (and, with a horizon,
#: its K-step prediction) over the whole data, every speed
OVERLAYS = ("comparison_speeds", "comparison_prediction")
_TORSION_LABELS = {"clutch_torsion": "clutch torsion theta_m - theta_t i_t",
                   "drive_shaft_torsion": "drive-shaft torsion",
                   "propeller_torsion": "propeller-shaft torsion"}


def _plt():
    from .plotting import pyplot

    return pyplot()


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    _plt().close(fig)
    return buf.getvalue()


def plot_tags(result: ValidationResult) -> list[tuple[ModelValidation, LogValidation, str]]:
    """(model, log, TAG) for every plot set; see the module docstring for TAG."""
    out = []
    many = len(result.data) > 1
    for mv in result.models:
        for lv in mv.logs:
            tag = mv.label + (f"_{lv.data.tag}" if many else "")
            out.append((mv, lv, tag))
    return out


def zoom_window(t: np.ndarray, y: np.ndarray, seconds: float) -> tuple[float, float]:
    """The ``seconds`` long window where ``y`` varies most about its linear trend there
    (the oscillations of fig. 3.12 rather than a slow ramp)."""
    t = np.asarray(t)
    if t[-1] - t[0] <= seconds:
        return float(t[0]), float(t[-1])
    dt = float(t[1] - t[0])
    n = max(2, int(round(seconds / dt)))
    step = max(1, n // 10)
    best, k_best = -1.0, 0
    x = np.linspace(-1.0, 1.0, n)
    for k in range(0, len(t) - n, step):
        seg = y[k:k + n]
        s = float(np.std(seg - np.polyval(np.polyfit(x, seg, 1), x)))
        if s > best:
            best, k_best = s, k
    return float(t[k_best]), float(t[min(len(t) - 1, k_best + n)])


def _title(mv: ModelValidation, lv: LogValidation) -> str:
    fp = lv.fit_percent
    return (f"{mv.model_name} ({mv.label}) on {Path(lv.data.label).name} "
            f"[{'validation part' if lv.data.part == 'validation' else 'whole log'}]; fit %: "
            + ", ".join(f"{CHANNEL_LABELS[c]} {fp[c]:.1f}" for c in OUTPUT_NAMES))


def _speeds(mv: ModelValidation, lv: LogValidation) -> Figure:
    plt = _plt()
    ev = lv.evaluation
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    k = ev.state_names.index("drive_shaft_torsion") if "drive_shaft_torsion" in \
        ev.state_names else None
    if k is not None:
        axes[0].plot(ev.t, ev.states[:, k], "k-", lw=1)
    axes[0].set_ylabel("drive-shaft\ntorsion [rad]")
    for j, ch in enumerate(OUTPUT_NAMES):
        ax = axes[j + 1]
        ax.plot(ev.t, ev.y[:, j], "-", color="0.2", lw=1, label="measured")
        ax.plot(ev.t, ev.y_hat[:, j], "--", color="tab:red", lw=1, label="model")
        ax.set_ylabel(f"{CHANNEL_LABELS[ch]}\nspeed [rad/s]")
        ax.text(0.01, 0.92, f"fit {lv.fit_percent[ch]:.1f} %, RMS {lv.rms[ch]:.3g} rad/s",
                transform=ax.transAxes, va="top", fontsize=8)
    axes[1].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(_title(mv, lv), fontsize=9)
    fig.tight_layout()
    return fig


def _zoom(series: list[tuple[str, np.ndarray, str]], t: np.ndarray, y: np.ndarray,
          window: tuple[float, float], title: str) -> Figure:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 4))
    sel = (t >= window[0]) & (t <= window[1])
    ax.plot(t[sel], y[sel], "-", color="0.1", lw=1.5, label="measured")
    for label, yh, style in series:
        ax.plot(t[sel], yh[sel], style, lw=1.2, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("transmission speed [rad/s]")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


_STYLES = ("--", "-.", ":", (0, (5, 1, 1, 1)), (0, (3, 1)))


def _overlay(t: np.ndarray, y: np.ndarray, series: list[tuple[str, np.ndarray, np.ndarray]],
             title: str) -> Figure:
    """Every speed over the whole data: measured, and each ``(label, y_hat, fit %)``."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for j, ch in enumerate(OUTPUT_NAMES):
        ax = axes[j]
        ax.plot(t, y[:, j], "-", color="0.15", lw=1.2, label="measured")
        for i, (label, yh, fp) in enumerate(series):
            n = min(len(t), len(yh))
            ax.plot(t[:n], yh[:n, j], linestyle=_STYLES[i % len(_STYLES)], lw=1.0,
                    label=f"{label}: fit {fp[ch]:.1f} %")
        ax.set_ylabel(f"{CHANNEL_LABELS[ch]}\nspeed [rad/s]")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def _prediction_plot(mv: ModelValidation, lv: LogValidation) -> Figure:
    ev = lv.evaluation
    k = lv.prediction.horizon
    return _overlay(ev.t, ev.y, [("simulation", ev.y_hat, lv.fit_percent),
                                 (f"{k}-step prediction", lv.prediction.y_hat,
                                  lv.prediction_fit_percent)],
                    f"{mv.model_name} ({mv.label}) on {Path(lv.data.label).name}: simulation "
                    f"and {k}-step-ahead prediction ({lv.prediction.horizon_s:g} s ahead)")


def _comparisons(result: ValidationResult) -> Iterator[tuple[str, Figure]]:
    """The overlays of every model on every log (:data:`OVERLAYS`)."""
    many = len(result.data) > 1
    for j, d in enumerate(result.data):
        ev0 = result.models[0].logs[j].evaluation
        tag = f"_{d.tag}" if many else ""
        part = "validation part" if d.part == "validation" else "whole log"
        where = f"{Path(d.label).name} [{part}]"
        sims = [(f"{mv.model_name} ({mv.label})", mv.logs[j].evaluation.y_hat,
                 mv.logs[j].fit_percent) for mv in result.models]
        yield f"comparison{tag}_speeds.png", _overlay(
            ev0.t, ev0.y, sims, f"simulations of every model on {where}")
        if result.horizon:
            preds = [(f"{mv.model_name} ({mv.label})", mv.logs[j].prediction.y_hat,
                      mv.logs[j].prediction_fit_percent) for mv in result.models]
            step = result.models[0].logs[j].prediction.horizon_s
            yield f"comparison{tag}_prediction.png", _overlay(
                ev0.t, ev0.y, preds, f"{result.horizon}-step-ahead predictions "
                                     f"({step:g} s ahead) of every model on {where}")


def _torsion(mv: ModelValidation, lv: LogValidation) -> Figure:
    plt = _plt()
    ev = lv.evaluation
    names = [n for n in ("clutch_torsion", "propeller_torsion", "drive_shaft_torsion")
             if n in ev.state_names]
    fig, axes = plt.subplots(max(1, len(names)), 1, figsize=(10, 2.6 * max(1, len(names))),
                             sharex=True, squeeze=False)
    for ax, n in zip(axes[:, 0], names, strict=False):
        ax.plot(ev.t, ev.states[:, ev.state_names.index(n)], "k-", lw=1)
        ax.set_ylabel(f"{_TORSION_LABELS.get(n, n)}\n[rad]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"estimated torsions, {mv.model_name} ({mv.label})", fontsize=9)
    fig.tight_layout()
    return fig


def _residuals(mv: ModelValidation, lv: LogValidation) -> Figure:
    plt = _plt()
    ev = lv.evaluation
    e = ev.y - ev.y_hat
    rd = lv.readings
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for j, ch in enumerate(OUTPUT_NAMES):
        ax = axes[j]
        if rd is not None:
            sim = rd.extra.get("simulation")
            if sim is not None:
                ts, es, _ = sim.channel(j, normalised=False)
                ax.plot(ts, es, ".", color="0.6", ms=2, label="simulation, logged instants")
            tp, ep, _ = rd.channel(j, normalised=False)
            ax.plot(tp, ep, ".", color="tab:orange", ms=2, label="one-step prediction")
        ax.plot(ev.t, e[:, j], "-", color="tab:blue", lw=0.8, label="simulation, 100 Hz grid")
        r = lv.rms[ch]
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.axhline(r, color="tab:red", lw=0.6, ls=":")
        ax.axhline(-r, color="tab:red", lw=0.6, ls=":")
        ax.set_ylabel(f"{CHANNEL_LABELS[ch]}\ny - y_hat [rad/s]")
    axes[0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"residuals (dotted: +- RMS of the grid residual), {mv.model_name} "
                 f"({mv.label})", fontsize=9)
    fig.tight_layout()
    return fig


def _correlation(mv: ModelValidation, lv: LogValidation) -> Figure:
    plt = _plt()
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex="col")
    for j, ch in enumerate(OUTPUT_NAMES):
        t = lv.tests[ch]
        w, x = t.whiteness, t.independence
        ax = axes[j, 0]
        if w.n == 0:
            for a in axes[j]:
                a.text(0.5, 0.5, f"{CHANNEL_LABELS[ch]}: not in the log", ha="center",
                       va="center", transform=a.transAxes, fontsize=9)
            continue
        lags = np.concatenate(([0], w.lags))
        vals = np.concatenate(([1.0], w.values))
        ax.axhspan(-w.bound, w.bound, color="tab:blue", alpha=0.15)
        ax.stem(lags, vals, basefmt=" ")
        ax.set_ylim(min(-2 * w.bound, float(np.min(vals)) - 0.05), 1.05)
        ax.set_ylabel(f"{CHANNEL_LABELS[ch]}", fontsize=9)
        ax.set_title(f"autocorrelation of e: {w.verdict} (Ljung-Box p = {w.p_value:.2g})",
                     fontsize=8)
        ax = axes[j, 1]
        ax.axhspan(-x.bound, x.bound, color="tab:blue", alpha=0.15)
        ax.stem(x.lags, x.values, basefmt=" ")
        lim = max(2 * x.bound, float(np.max(np.abs(x.values))) + 0.05)
        ax.set_ylim(-lim, lim)
        ax.set_title(f"cross-correlation e, prewhitened u: {x.verdict} (p = {x.p_value:.2g})",
                     fontsize=8)
    axes[-1, 0].set_xlabel("lag [readings]")
    axes[-1, 1].set_xlabel("lag [readings] (> 0: e after u)")
    n = min((v for v in lv.test_samples.values() if v), default=0)
    fig.suptitle(f"residual tests, {mv.model_name} ({mv.label}): one-step prediction errors "
                 f"at the logging instants, N = {n}; shaded: 95 % bound 1.96/sqrt(N)",
                 fontsize=9)
    fig.tight_layout()
    return fig


def validation_figures(result: ValidationResult, zoom_seconds: float = ZOOM_SECONDS
                       ) -> Iterator[tuple[str, Figure]]:
    """Every plot as a matplotlib Figure with its file name (see the module docstring),
    one at a time, so that a caller can close each before the next is drawn.

    Raises
    ------
    InputError
        ``zoom_seconds`` not positive.
    """
    if not zoom_seconds > 0:
        raise InputError(f"--zoom must be positive, got {zoom_seconds} s")
    for mv, lv, tag in plot_tags(result):
        ev = lv.evaluation
        win = zoom_window(ev.t, ev.y[:, 1], zoom_seconds)
        yield f"{tag}_speeds.png", _speeds(mv, lv)
        yield f"{tag}_transmission_zoom.png", _zoom(
            [(f"{mv.model_name} ({mv.label})", ev.y_hat[:, 1], "--")], ev.t, ev.y[:, 1], win,
            f"transmission speed, {win[0]:.1f}-{win[1]:.1f} s; fit "
            f"{lv.fit_percent['transmission_speed']:.1f} % over the whole part")
        yield f"{tag}_torsion.png", _torsion(mv, lv)
        yield f"{tag}_residuals.png", _residuals(mv, lv)
        yield f"{tag}_correlation.png", _correlation(mv, lv)
        if lv.prediction is not None:
            yield f"{tag}_prediction.png", _prediction_plot(mv, lv)
    if len(result.models) > 1:
        yield from _comparisons(result)
        lv0 = result.models[0].logs[0]
        ev0 = lv0.evaluation
        win = zoom_window(ev0.t, ev0.y[:, 1], zoom_seconds)
        series = []
        for i, mv in enumerate(result.models):
            ev = mv.logs[0].evaluation
            n = min(len(ev.t), len(ev0.t))
            yh = np.full(len(ev0.t), np.nan)
            yh[:n] = ev.y_hat[:n, 1]
            series.append((f"{mv.model_name} ({mv.label})", yh, _STYLES[i % len(_STYLES)]))
        yield f"{COMPARISON}.png", _zoom(series, ev0.t, ev0.y[:, 1], win,
                                         f"transmission speed, {win[0]:.1f}-{win[1]:.1f} s, "
                                         f"{Path(lv0.data.path).name}")


def render_figures(result: ValidationResult, zoom_seconds: float = ZOOM_SECONDS
                   ) -> dict[str, bytes]:
    """Every plot as PNG bytes, keyed by file name (see the module docstring)."""
    return {name: _png(fig) for name, fig in validation_figures(result, zoom_seconds)}


def write_plots(plot_dir: str | os.PathLike[str], figures: dict[str, bytes]) -> list[str]:
    """Write the PNGs into ``plot_dir``; returns the paths written.

    PNGs that an earlier validation wrote there (named ``*_KIND.png`` for the kinds of
    :data:`KINDS`, or the comparison plot) and this one does not are removed, so that
    the folder shows one run; other files are left alone.
    """
    out = []
    for name, data in figures.items():
        p = Path(plot_dir) / name
        atomic_write(p, lambda tmp, data=data: Path(tmp).write_bytes(data), make_dirs=True)
        out.append(str(p))
    folder = Path(plot_dir)
    if folder.is_dir():
        for p in folder.glob("*.png"):
            ours = p.name.startswith("comparison") or any(p.name.endswith(f"_{k}.png")
                                                          for k in (*KINDS, "prediction"))
            if ours and p.name not in figures and p.is_file() and not p.is_symlink():
                p.unlink()
    return out


def html_page(result: ValidationResult, figures: dict[str, bytes]) -> str:
    """One self-contained page: the figures table and every plot, embedded as base64 PNG."""
    esc = html.escape
    ms = result.models
    parts = ["<ul>"]
    for d in result.data:
        p = d.prepared
        what = "validation part" if d.part == "validation" else "whole log"
        parts.append(f"<li>{esc(d.path)}: {what}, "
                     f"{p.t[0]:.2f}-{p.t[-1]:.2f} s, gear {d.gear}, {len(p)} samples at "
                     f"{p.rate_hz:g} Hz</li>")
    parts.append("</ul>")
    head = "".join(f"<th>{esc(mv.label)}<br><small>{esc(mv.model_name)}</small></th>"
                   for mv in ms)
    rows = [f"<tr><th></th>{head}</tr>"]
    for ch in OUTPUT_NAMES:
        rows.append(f"<tr><td>fit % {CHANNEL_LABELS[ch]}</td>"
                    + "".join(f"<td>{mv.fit_percent[ch]:.1f}</td>" for mv in ms) + "</tr>")
    for ch in OUTPUT_NAMES:
        rows.append(f"<tr><td>RMS {CHANNEL_LABELS[ch]} [rad/s]</td>"
                    + "".join(f"<td>{mv.rms[ch]:.4g}</td>" for mv in ms) + "</tr>")
    rows.append("<tr><td>cost (3.2) per sample</td>"
                + "".join(f"<td>{mv.cost_per_sample:.4g}</td>" for mv in ms) + "</tr>")
    for kind in ("whiteness", "independence"):
        for ch in OUTPUT_NAMES:
            cells = []
            for mv in ms:
                v = mv.verdicts[ch][kind]
                cells.append(f"<td class='{v}'>{v}</td>")
            rows.append(f"<tr><td>{kind} {CHANNEL_LABELS[ch]}</td>{''.join(cells)}</tr>")
    parts.append("<h2>Figures</h2><table>" + "".join(rows) + "</table>")
    parts.append(f"<p>Residual tests on the {esc(RESIDUALS_USED)}; lags up to "
                 f"{result.lags}; {esc(verdict_rule(result.level))}.</p>")
    parts.append("<details><summary>as text</summary><pre>" + esc(format_table(result))
                 + "</pre></details>")

    def img(name: str) -> str:
        data = figures.get(name)
        return "" if data is None else embedded_png(data, name, caption=name)

    comps = sorted(n for n in figures if n.startswith("comparison") and n != f"{COMPARISON}.png")
    if comps or f"{COMPARISON}.png" in figures:
        parts.append("<h2>All models</h2>" + "".join(img(n) for n in comps)
                     + img(f"{COMPARISON}.png"))
    for mv, lv, tag in plot_tags(result):
        parts.append(f"<h2>{esc(mv.model_name)} ({esc(mv.label)}) on "
                     f"{esc(Path(lv.data.path).name)}</h2>")
        for kind in (*KINDS, "prediction"):
            parts.append(img(f"{tag}_{kind}.png"))
    return html_document("drvid validation", "\n".join(parts))


def write_html(path: str | os.PathLike[str], result: ValidationResult,
               figures: dict[str, bytes]) -> None:
    text = html_page(result, figures)
    atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"),
                 make_dirs=True)


def plot_files(result: ValidationResult, plot_dir: str | os.PathLike[str]
               ) -> tuple[dict[str, dict[str, str | list[str]]], dict[str, str]]:
    """The plot paths for the validation document: per params file label, kind -> path
    (a list, one per log, with several logs); and the comparison plot, if any."""
    per: dict[str, dict[str, str | list[str]]] = {}
    many = len(result.data) > 1
    for mv, _lv, tag in plot_tags(result):
        d = per.setdefault(mv.label, {})
        kinds = (*KINDS, "prediction") if result.horizon else KINDS
        for kind in kinds:
            p = str(Path(plot_dir) / f"{tag}_{kind}.png")
            if many:
                d.setdefault(kind, []).append(p)  # type: ignore[union-attr]
            else:
                d[kind] = p
    comp: dict[str, str | list[str]] = {}
    if len(result.models) > 1:
        comp["transmission_zoom"] = str(Path(plot_dir) / f"{COMPARISON}.png")
        for kind in ("speeds", "prediction") if result.horizon else ("speeds",):
            names = [str(Path(plot_dir) / (f"comparison_{d.tag}_{kind}.png" if many
                                           else f"comparison_{kind}.png"))
                     for d in result.data]
            comp[kind] = names if many else names[0]
    return per, comp
