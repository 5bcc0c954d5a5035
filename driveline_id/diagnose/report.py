"""The diagnosis report: plots and an HTML page."""

from __future__ import annotations

import numpy as np

from ..atomic import atomic_write_text
from ..models import OUTPUT_NAMES
from ..plotting import embedded_png, html_document
from .document import account, diagnosis_document
from .search import Diagnosis, Step
from .stages import Stage


def write_report(diag: Diagnosis, out_dir: str, title: str = "drvid diagnose") -> list[str]:
    """Plots (PNG) and ``index.html`` in ``out_dir``: the gap per step, and per
    finding the measured signal with the model before and after, and the residual
    before and after with the flagged windows shaded. Returns the files written."""
    from pathlib import Path

    from ..plotting import pyplot

    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[str] = [_plot_gap(plt, diag, out)]
    figs = _plot_findings(plt, diag, out)
    files += [str(out / name) for name, _ in figs]
    page = _page(diag, out, figs, title)
    f = out / "index.html"
    atomic_write_text(f, page)
    files.append(str(f))
    _remove_stale(out, files)
    return files


def _plot_gap(plt, diag: Diagnosis, out) -> str:
    """``gap.png``: the validation gap (cost (3.2) per sample) per step, split by channel."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    labels = [f"{s.step - 1}: " + _short(s.stage.model_name) for s in diag.steps]
    bottom = np.zeros(len(diag.steps))
    for ch in OUTPUT_NAMES:
        v = np.array([s.stage.channel_cost[ch] for s in diag.steps])
        ax.bar(range(len(v)), v, bottom=bottom, label=ch.replace("_", " "))
        bottom += v
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=15, ha="right", fontsize=8)
    ax.set_ylabel("validation cost (3.2) / sample")
    ax.set_title("validation gap per step")
    ax.legend(fontsize=8)
    fig.tight_layout()
    f = out / "gap.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return str(f)


def _plot_findings(plt, diag: Diagnosis, out) -> list[tuple[str, str]]:
    """Per finding the channel it showed in before and after; without findings every
    channel of the start model. Returns (file name, caption) of each plot."""
    figs = []
    if diag.findings:
        for fnd in diag.findings:
            ch = fnd.evidence["channel"]
            name = f"step{fnd.step}_{fnd.effect}.png"
            step = diag.steps[fnd.step - 1]
            _plot_before_after(plt, step, fnd.before, fnd.after, ch, out / name,
                               f"step {fnd.step}: {fnd.effect} ({ch.replace('_', ' ')})",
                               fnd.evidence.get("windows_s", []))
            figs.append((name, f"step {fnd.step}: {fnd.effect}"))
    else:
        step = diag.steps[0]
        for ch in OUTPUT_NAMES:
            name = f"residual_{ch}.png"
            _plot_before_after(plt, step, step.stage, None, ch, out / name,
                               f"{step.stage.model_name}: {ch.replace('_', ' ')}", [])
            figs.append((name, f"{ch.replace('_', ' ')}: no significant missing effect"))
    return figs


def _table_rows(doc: dict) -> tuple[str, str]:
    """HTML rows of the steps table and of the candidates table."""
    import html

    rows = "".join(
        f"<tr><td>{s['step'] - 1}</td><td>{html.escape(s['model'])}</td><td>{s['gap']:.4g}</td>"
        f"<td>{s['fit_percent']['engine_speed']:.1f}</td>"
        f"<td>{s['fit_percent']['transmission_speed']:.1f}</td>"
        f"<td>{s['fit_percent']['wheel_speed']:.1f}</td>"
        f"<td>{html.escape(str(s['added'] or ''))}</td></tr>" for s in doc["steps"])
    cands = ""
    for s in doc["steps"]:
        for c in s["candidates"]:
            red = "" if c["reduction_percent"] is None else f"{c['reduction_percent']:.1f}"
            pv = "" if c["p_value"] is None or not np.isfinite(c["p_value"]) \
                else f"{c['p_value']:.2g}"
            cands += (f"<tr><td>{s['step']}</td><td>{html.escape(c['effect'])}</td><td>{red}</td>"
                      f"<td>{pv}</td><td>{'yes' if c['significant'] else ''}</td>"
                      f"<td>{html.escape(c['reason'])}</td></tr>")
    return rows, cands


def _page(diag: Diagnosis, out, figs: list[tuple[str, str]], title: str) -> str:
    """The report page: steps, candidates, plots and the account."""
    import html

    rows, cands = _table_rows(diagnosis_document(diag))
    # the page is self-contained: every plot embedded (the PNGs stay next to it)
    imgs = "".join(f"<h3>{html.escape(t)}</h3>{_embedded(out / n, t)}" for n, t in figs)
    body = f"""<p>start model <b>{html.escape(diag.start_model)}</b>, final model
<b>{html.escape(diag.final_model)}</b>; validation gap {diag.start.gap:.4g} &rarr;
{diag.final.gap:.4g} per sample (cost (3.2)).</p>
<h2>Steps</h2><table><tr><th>step</th><th>model</th><th>gap</th><th>fit % engine</th>
<th>fit % transmission</th><th>fit % wheel</th><th>effect added next</th></tr>{rows}</table>
{_embedded(out / "gap.png", "gap per step")}
<h2>Candidates</h2><table><tr><th>step</th><th>effect</th><th>gap reduction %</th>
<th>p</th><th>significant</th><th>reason</th></tr>{cands}</table>
<h2>Plots</h2>{imgs}
<h2>Account</h2><pre>{html.escape(account(diag))}</pre>"""
    return html_document(title, body)


def _embedded(path, alt: str) -> str:
    return embedded_png(path.read_bytes(), alt)


def _remove_stale(out, written: list[str]) -> None:
    """PNGs an earlier diagnosis wrote into ``out`` that this one did not."""
    keep = {str(p) for p in written}
    for pattern in ("step*_*.png", "residual_*.png"):
        for p in out.glob(pattern):
            if str(p) not in keep and p.is_file() and not p.is_symlink():
                p.unlink()


def _short(name: str) -> str:
    return name.replace("model1+", "m1+").replace("transmission_sensor_lag", "lag") \
        .replace("drive_shaft_backlash", "backlash").replace("quadratic_air_drag", "drag") \
        .replace("propeller_shaft_flexibility", "propeller")


def _plot_before_after(plt, step: Step, before: Stage, after: Stage | None, channel: str,
                       path, title: str, highlight: list) -> None:
    """Measured, before and after (top); residuals with flagged windows shaded (bottom),
    for the first log."""
    c = OUTPUT_NAMES.index(channel)
    e0 = before.evaluations[0]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    a1.plot(e0.t, e0.y[:, c], color="k", lw=1.0, label="measured")
    a1.plot(e0.t, e0.y_hat[:, c], color="tab:red", lw=1.0, ls="--",
            label=f"before: {_short(before.model_name)}")
    a2.plot(e0.t, e0.y[:, c] - e0.y_hat[:, c], color="tab:red", lw=0.9, label="before")
    if after is not None:
        e1 = after.evaluations[0]
        a1.plot(e1.t, e1.y_hat[:, c], color="tab:blue", lw=1.0,
                label=f"after: {_short(after.model_name)}")
        a2.plot(e1.t, e1.y[:, c] - e1.y_hat[:, c], color="tab:blue", lw=0.9, label="after")
    if step.locations:
        cw = step.locations[0].channels[channel]
        for (a, b), fl in zip(cw.edges, cw.flagged, strict=True):
            if fl:
                a2.axvspan(a, b, color="orange", alpha=0.25, lw=0)
    for a, b in highlight:
        a1.axvspan(a, b, color="orange", alpha=0.15, lw=0)
    a1.set_ylabel(f"{channel.replace('_', ' ')} [rad/s]")
    a2.set_ylabel("residual [rad/s]")
    a2.set_xlabel("time [s] (validation part; shaded: flagged windows)")
    a1.legend(fontsize=8, loc="best")
    a2.legend(fontsize=8, loc="best")
    a1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
