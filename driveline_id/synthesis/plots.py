"""Plots of the syntheses: pole-zero maps, loop transfers and simulated runs (PNG)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .closedloop import Trajectory


def _pyplot():
    from ..plotting import pyplot

    return pyplot()


def plot_poles(path, title: str, closed_loop, open_loop, zeros: dict[str, np.ndarray]) -> str:
    """Pole-zero map: open-loop poles, open-loop zeros, closed-loop poles [1/s]."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    cl = np.asarray(closed_loop, dtype=complex)
    ol = np.asarray(open_loop, dtype=complex)
    ax.plot(ol.real, ol.imag, "kx", ms=9, label="open-loop poles eig(A)")
    marks = iter(("o", "s", "^"))
    for name, z in zeros.items():
        z = np.asarray(z, dtype=complex)
        if z.size:
            ax.plot(z.real, z.imag, next(marks), mfc="none", ms=9, label=f"zeros of {name}")
    ax.plot(cl.real, cl.imag, "r+", ms=10, mew=2, label="closed-loop poles (LQ + observer)")
    zz = np.concatenate([np.asarray(z, dtype=complex).ravel() for z in zeros.values()]
                        or [np.zeros(0, dtype=complex)])
    slow = np.concatenate([ol, cl[np.abs(cl) < 30], zz[np.abs(zz) < 30]])
    lim = 1.3 * max(1.0, float(np.max(np.abs(slow))))
    ax.set_xlim(-lim, 0.25 * lim)
    ax.set_ylim(-lim, lim)
    ax.axvline(0, color="0.6", lw=0.8)
    ax.axhline(0, color="0.6", lw=0.8)
    far = cl[np.abs(cl) >= 30]
    if far.size:
        ax.text(0.02, 0.02, "off scale: " + ", ".join(f"{p:.4g}" for p in far),
                transform=ax.transAxes, fontsize=7)
    ax.set_xlabel("Re [1/s]")
    ax.set_ylabel("Im [1/s]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_loops(path, title: str, loops: dict[str, object], margins: dict[str, object]) -> str:
    """Bode plot of loop transfers (python-control systems) with their margins."""
    import control

    plt = _pyplot()
    w = np.logspace(-2, 3, 600)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, L in loops.items():
        resp = control.frequency_response(L, w)
        mag = np.abs(np.asarray(resp.complex).ravel())
        ph = np.unwrap(np.angle(np.asarray(resp.complex).ravel())) * 180 / np.pi
        mg = margins.get(name)
        lab = name
        if mg is not None:
            lab += f"  (PM {mg.phase_margin_deg:.1f} deg, GM {mg.gain_margin:.3g})"
        a1.loglog(w, mag, label=lab)
        a2.semilogx(w, ph, label=name)
    a1.axhline(1.0, color="0.5", lw=0.8)
    a2.axhline(-180.0, color="0.5", lw=0.8)
    a1.set_ylabel("|L(jw)|")
    a2.set_ylabel("phase [deg]")
    a2.set_xlabel("frequency [rad/s]")
    a1.set_title(title)
    a1.legend(fontsize=8)
    a1.grid(True, which="both", alpha=0.3)
    a2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_runs(path, title: str, runs: dict[str, Trajectory], panels: list[tuple[str, str]],
              styles: dict[str, str] | None = None) -> str:
    """Time plots of several runs; ``panels`` lists (signal, y label) with signal one of
    ``wheel_speed``, ``engine_speed``, ``u``, ``z``, ``clutch_torsion``, ``load``."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.3 * len(panels) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    styles = styles or {}
    for ax, (sig, ylabel) in zip(axes, panels, strict=True):
        for name, tr in runs.items():
            if sig in ("wheel_speed", "engine_speed"):
                v = getattr(tr, sig)
            elif sig in ("u", "z", "load"):
                v = getattr(tr, sig)
            elif sig in tr.state_names:
                v = tr.state(sig)
            else:
                continue
            ax.plot(tr.t, v, styles.get(name, "-"), lw=1.2, label=name)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize=8, ncol=2)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
