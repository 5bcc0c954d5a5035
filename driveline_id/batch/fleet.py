"""Fleet statistics: spread per vehicle and gear, robust outliers, the summary plot."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..atomic import atomic_write
from ..errors import InputError
from ..params import write_yaml_atomic
from .summary import parameter_names

#: robust outlier rule: |x - median| > OUTLIER_Z * MAD_SCALE * MAD
OUTLIER_Z = 3.5
MAD_SCALE = 1.4826
#: fleet statistics need at least this many fits for outlier flags (with fewer the
#: MAD is the distance to a neighbour and flags half of any spread)
MIN_FOR_OUTLIERS = 5
#: the rule in words, for tables and plots
RULE = (f"|x - median| > {OUTLIER_Z} * sqrt(({MAD_SCALE} MAD)^2 + std^2), "
        f"groups of at least {MIN_FOR_OUTLIERS} fits")


@dataclass
class FleetStats:
    """Parameter spread per vehicle and gear, and the outliers."""

    table: pd.DataFrame           # one row per (vehicle, gear, parameter)
    outliers: pd.DataFrame        # one row per (fit, parameter) flagged
    counts: pd.DataFrame          # logs ok / failed per (vehicle, gear)
    fits: pd.DataFrame            # the fits that enter the statistics, with a "label"
    failed: pd.DataFrame          # file, error of the logs that failed
    by: list[str]
    params: list[str]


def robust_outliers(x: np.ndarray, z: float = OUTLIER_Z, std: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Flags and robust z-scores of the values ``x``.

    The score is ``(x - median) / (1.4826 MAD)`` (the modified z-score), and a
    value is flagged when ``|score| > z``. With the standard deviations ``std``
    of the estimates, the scale is ``sqrt((1.4826 MAD)^2 + std^2)``: a log whose
    own estimate is uncertain is not flagged for a deviation its uncertainty
    explains (with precise estimates this is the plain MAD rule). Nothing is
    flagged with fewer than :data:`MIN_FOR_OUTLIERS` values or a MAD of
    (numerically) zero, e.g. a fixed parameter.
    """
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    score = np.full(x.shape, np.nan)
    flag = np.zeros(x.shape, dtype=bool)
    if ok.sum() < MIN_FOR_OUTLIERS:
        return flag, score
    med = np.median(x[ok])
    mad = np.median(np.abs(x[ok] - med))
    if not mad > 1e-12 * max(abs(med), 1e-300):
        return flag, score
    scale = np.full(x.shape, MAD_SCALE * mad)
    if std is not None:
        s = np.nan_to_num(np.asarray(std, dtype=float), nan=0.0, posinf=np.inf)
        scale = np.hypot(scale, s)
    score[ok] = (x[ok] - med) / scale[ok]
    flag[ok] = np.abs(score[ok]) > z
    return flag, score


def _fits(good: pd.DataFrame, kcols: list[str]) -> pd.DataFrame:
    """One row per fit: a joint fit of a group is one estimate, not one per log.

    The label names the log, or the group and its logs.
    """
    if "params_file" not in good.columns or good.empty:
        return good.assign(label=good["file"].astype(str).map(lambda f: Path(f).name))
    pf = good["params_file"].astype("string").fillna(good["file"].astype("string"))
    keys = [pf] + [good[c] for c in kcols]
    parts = []
    for _, g in good.groupby(keys, sort=False):
        r = g.iloc[[0]].copy()
        names = [Path(str(f)).name for f in g["file"]]
        grp = g["group"].iloc[0] if "group" in g.columns else None
        if len(g) > 1 or not (grp is None or pd.isna(grp)):
            r["label"] = f"group {grp}: {', '.join(names)}" if not (
                grp is None or pd.isna(grp)) else ", ".join(names)
        else:
            r["label"] = names[0]
        parts.append(r)
    return pd.concat(parts, ignore_index=True)


def fleet_statistics(df: pd.DataFrame, by: Sequence[str] = ("vehicle", "gear"),
                     z: float = OUTLIER_Z) -> FleetStats:
    """Median, quartiles, IQR, min, max and robust outliers of each parameter.

    Only logs with status ``ok`` enter the statistics, one value per fit (a
    group fitted jointly counts once); ``counts`` has the failed logs too.
    ``by`` names the summary columns that form the groups.
    """
    by = list(by)
    for c in by:
        if c not in df.columns:
            raise InputError(f"summary has no column {c!r} to group by (columns: "
                             f"{', '.join(map(str, df.columns))})")
    params = parameter_names(df)
    key = df[by].astype("string").fillna("-")
    df = df.assign(**{f"_k_{c}": key[c] for c in by})
    kcols = [f"_k_{c}" for c in by]
    ok = df["status"] == "ok"
    counts = (df.assign(ok=ok, failed=~ok)[ok]
              .groupby(kcols, sort=True)[["ok", "failed"]].sum().astype(int).reset_index()
              .rename(columns=dict(zip(kcols, by, strict=True))))
    failed = df.loc[~ok, ["file", "error"]].reset_index(drop=True)
    fits = _fits(df[ok], kcols)
    stats, outl = [], []
    for keys, g in fits.groupby(kcols, sort=True):
        keys = keys if isinstance(keys, tuple) else (keys,)
        kd = dict(zip(by, keys, strict=True))
        labels = g["label"].astype(str).to_numpy()
        for n in params:
            x = g[n].to_numpy(dtype=float)
            fin = np.isfinite(x)
            if not fin.any():
                continue
            xs = x[fin]
            q25, med, q75 = np.percentile(xs, [25, 50, 75])
            sd = g[f"{n}_std"].to_numpy(dtype=float) if f"{n}_std" in g.columns else None
            flag, score = robust_outliers(x, z, sd)
            mad = float(np.median(np.abs(xs - med)))
            stats.append({**kd, "parameter": n, "n": int(fin.sum()), "median": float(med),
                          "q25": float(q25), "q75": float(q75), "iqr": float(q75 - q25),
                          "min": float(xs.min()), "max": float(xs.max()), "mad": mad,
                          "n_outliers": int(flag.sum()),
                          "outliers": "; ".join(labels[flag])})
            for i in np.flatnonzero(flag):
                outl.append({**kd, "parameter": n, "file": labels[i], "value": float(x[i]),
                             "median": float(med), "robust_z": float(score[i])})
    tcols = by + ["parameter", "n", "median", "q25", "q75", "iqr", "min", "max", "mad",
                  "n_outliers", "outliers"]
    ocols = by + ["parameter", "file", "value", "median", "robust_z"]
    fits = fits.drop(columns=[c for c in kcols if c in fits.columns])
    return FleetStats(pd.DataFrame(stats, columns=tcols), pd.DataFrame(outl, columns=ocols),
                      counts, fits, failed, by, params)


def format_fleet(st: FleetStats) -> str:
    """The fleet table as text: one block per vehicle and gear, then outliers and failures."""
    lines: list[str] = []
    for _, c in st.counts.iterrows():
        kd = {k: c[k] for k in st.by}
        head = ", ".join(f"{k} {v}" for k, v in kd.items())
        sel = st.table
        for k, v in kd.items():
            sel = sel[sel[k] == v]
        nfit = int(sel["n"].max()) if len(sel) else 0
        lines.append(f"{head}: {c['ok']} log(s) fitted" + (
            f" in {nfit} fit(s)" if nfit != c["ok"] else ""))
        lines.append(f"  {'parameter':<10} {'n':>4} {'median':>12} {'IQR':>11} {'IQR %':>6} "
                     f"{'min':>12} {'max':>12}  outliers")
        for _, r in sel.iterrows():
            rel = (f"{100 * r['iqr'] / abs(r['median']):6.1f}" if r["median"] else "     -")
            note = f"{r['n_outliers']}: {r['outliers']}" if r["n_outliers"] else ""
            lines.append(f"  {r['parameter']:<10} {r['n']:>4} {r['median']:>12.5g} "
                         f"{r['iqr']:>11.4g} {rel} {r['min']:>12.5g} {r['max']:>12.5g}  {note}")
        lines.append("")
    if st.counts.empty:
        lines.append("no fitted logs")
    elif st.outliers.empty:
        lines.append(f"no outliers (rule: {RULE})")
    else:
        lines.append(f"outliers ({RULE}):")
        for _, o in st.outliers.iterrows():
            where = ", ".join(f"{k} {o[k]}" for k in st.by)
            lines.append(f"  {o['file']}: {o['parameter']} = {o['value']:.5g} (median "
                         f"{o['median']:.5g}, robust z {o['robust_z']:+.1f}; {where})")
    if len(st.failed):
        lines.append("")
        lines.append(f"{len(st.failed)} log(s) failed (not in the statistics):")
        for _, r in st.failed.iterrows():
            msg = str(r["error"])
            msg = msg if len(msg) <= 160 else msg[:157] + "..."
            lines.append(f"  {msg}" if msg.startswith(str(r["file"])) else
                         f"  {r['file']}: {msg}")
    return "\n".join(lines).rstrip()


def fleet_document(st: FleetStats, source: str) -> dict:
    """The fleet statistics as a YAML-ready document."""
    groups = []
    for _, c in st.counts.iterrows():
        kd = {k: c[k] for k in st.by}
        sel, osel = st.table, st.outliers
        for k, v in kd.items():
            sel, osel = sel[sel[k] == v], osel[osel[k] == v]
        params = {r["parameter"]: {k: r[k] for k in ("n", "median", "q25", "q75", "iqr",
                                                       "min", "max", "mad")}
                  for _, r in sel.iterrows()}
        groups.append({**{k: _plain(v) for k, v in kd.items()}, "logs": int(c["ok"]),
                       "parameters": params,
                       "outliers": [{k: o[k] for k in ("file", "parameter", "value", "median",
                                                       "robust_z")}
                                    for _, o in osel.iterrows()]})
    return {"schema": "drvid.fleet/1", "summary": source,
            "rule": {"text": RULE, "robust_z": OUTLIER_Z, "mad_scale": MAD_SCALE,
                     "min_fits": MIN_FOR_OUTLIERS},
            "group_by": list(st.by), "groups": groups,
            "failed": [{"file": str(r["file"]), "error": str(r["error"])}
                       for _, r in st.failed.iterrows()]}


def _plain(v: Any) -> Any:
    s = str(v)
    try:
        return int(s)
    except ValueError:
        return s


def write_fleet(st: FleetStats, path: str | os.PathLike[str], source: str) -> None:
    """Write the fleet table as CSV (by the suffix .csv) or YAML, atomically."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        atomic_write(p, lambda tmp: st.table.to_csv(tmp, index=False, lineterminator="\n"),
                     make_dirs=True)
    elif p.suffix.lower() in (".yaml", ".yml"):
        write_yaml_atomic(p, fleet_document(st, source),
                          header=f"drvid summarize: fleet statistics of {source}")
    else:
        raise InputError(f"--out {p}: use a .csv or .yaml file name")


def _unit(name: str) -> str:
    from ..models import PARAMETER_INFO
    from ..models.gears import SPLIT_INFO

    info = PARAMETER_INFO.get(name) or SPLIT_INFO.get(name)
    return info[0] if info else "-"


def _fleet_panel(ax, good: pd.DataFrame, keys: pd.Series, cats: list[str], n: str,
                 flagged: set) -> None:
    """One parameter: per group the fits with their std as error bars, a box where the
    group is large enough for quartiles to mean something, else its median as a bar."""
    std_col = f"{n}_std"
    for i, c in enumerate(cats):
        g = good[keys == c]
        y = g[n].to_numpy(dtype=float)
        e = (g[std_col].to_numpy(dtype=float) if std_col in g else np.zeros(len(g)))
        ok = np.isfinite(y)
        if ok.sum() >= MIN_FOR_OUTLIERS:
            ax.boxplot([y[ok]], positions=[i + 1.0], showfliers=False, widths=0.5)
        elif ok.any():
            ax.plot([i + 0.75, i + 1.25], [np.median(y[ok])] * 2, "-", color="tab:orange", lw=2)
        x = i + 1.0 + np.linspace(-0.12, 0.12, len(g)) if len(g) > 1 else np.full(len(g), i + 1.0)
        red = np.array([(str(lb), n) in flagged for lb in g["label"]], dtype=bool)
        err = np.where(np.isfinite(e), e, 0.0)
        ax.errorbar(x[~red], y[~red], yerr=err[~red], fmt="o", color="tab:blue", ms=4,
                    alpha=0.7, elinewidth=0.8, capsize=2)
        ax.errorbar(x[red], y[red], yerr=err[red], fmt="o", color="tab:red", ms=6,
                    elinewidth=0.8, capsize=2)
        for xi, yi, lb in zip(x[red], y[red], g["label"][red], strict=True):
            lb = str(lb) if len(str(lb)) <= 30 else str(lb)[:27] + "..."
            ax.annotate(lb, (xi, yi), fontsize=7, color="tab:red", xytext=(4, 2),
                        textcoords="offset points")
    ax.set_xticks(range(1, len(cats) + 1))
    ax.set_xticklabels(cats)


def plot_fleet(st: FleetStats, path: str | os.PathLike[str]) -> Path:
    """Parameter distributions: one panel per parameter, a box and the fits per group.

    Outliers are drawn in red and labelled with their log (or group).
    """
    from ..plotting import pyplot

    plt = pyplot()
    good = st.fits
    params = [n for n in st.params if good[n].notna().any()] if len(good) else []
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not params:
        fig, ax = plt.subplots(figsize=(5, 2))
        ax.text(0.5, 0.5, "no fitted logs", ha="center", va="center")
        ax.axis("off")
    else:
        ncol = min(3, len(params))
        nrow = math.ceil(len(params) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
        keys = good[st.by].astype("string").fillna("-").agg(" / ".join, axis=1)
        cats = sorted(keys.unique())
        flagged = {(str(o["file"]), o["parameter"]) for _, o in st.outliers.iterrows()}
        for ax, n in zip(axes.flat, params, strict=False):
            _fleet_panel(ax, good, keys, cats, n, flagged)
            ax.set_title(n)
            ax.set_ylabel(f"{n} [{_unit(n)}]")
            ax.tick_params(axis="x", labelsize=7)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(params):]:
            ax.axis("off")
        fig.suptitle(f"parameter distributions per {' / '.join(st.by)}: each fit +- its std; "
                     f"boxes (quartiles) for groups of {MIN_FOR_OUTLIERS} fits or more, else "
                     f"the median as a bar\n(red: {RULE})", fontsize=9)
        fig.tight_layout()
    try:
        atomic_write(p, lambda tmp: fig.savefig(tmp, format="png", dpi=110), make_dirs=True)
    finally:
        plt.close(fig)
    return p
