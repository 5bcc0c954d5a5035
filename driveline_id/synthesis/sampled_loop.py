"""Loops of the sampled controllers: margins, sensitivity, Nyquist, what sampling costs.

The loop is broken at the plant input as for the continuous design (5.39):
``L = F_y G`` with ``G`` the plant from the held torque to the sampled sensor
(ZOH) and ``F_y`` the discrete controller from the measured speed to ``-u``.
Its gain, phase and delay margins are found on a frequency sweep up to the
Nyquist frequency ``pi / Ts``, each crossover refined by root finding (the
polynomial method of ``control.stability_margins`` is not reliable for these
sampled loops). The same sweep on the continuous loop gives the reference, so
that the margin lost by sampling, and by a sensor lag ``1/(1 + alpha s)`` (3.6)
on the controller's sensor, are differences of like with like.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
from scipy import optimize

from . import lqg
from .discrete import DiscreteController, zoh

#: points of the frequency sweep before refinement
N_SWEEP = 3000


@dataclass(frozen=True)
class LoopMargins:
    """Margins of a loop (negative feedback).

    Attributes
    ----------
    gain_margin : float
        Factor (not dB); ``inf`` if the Nyquist curve never crosses the negative real axis.
    phase_margin_deg : float
        [deg]; ``inf`` if ``|L|`` never crosses 1.
    delay_margin_s : float
        Extra loop delay [s] that closes the phase margin: ``min PM / omega_c``.
    gm_frequency, pm_frequency : float
        [rad/s] of the critical phase and gain crossovers (``nan`` if none).
    stable : bool
        Whether the closed loop is stable (the margins mean nothing otherwise).
    """

    gain_margin: float
    phase_margin_deg: float
    delay_margin_s: float
    gm_frequency: float
    pm_frequency: float
    stable: bool

    def as_dict(self) -> dict:
        return {"phase_margin_deg": self.phase_margin_deg, "gain_margin": self.gain_margin,
                "delay_margin_s": self.delay_margin_s,
                "gain_margin_frequency_rad_s": self.gm_frequency,
                "phase_margin_frequency_rad_s": self.pm_frequency, "stable": self.stable}


def frequency_response(L: control.StateSpace, w: np.ndarray) -> np.ndarray:
    """``L(j w)``, or ``L(e^{j w Ts})`` for a sampled loop, at frequencies ``w`` [rad/s]."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (L.A, L.B, L.C, L.D))
    w = np.atleast_1d(np.asarray(w, dtype=float))
    s = np.exp(1j * w * L.dt) if L.isdtime(strict=True) else 1j * w
    eye = np.eye(A.shape[0])
    out = np.empty(w.size, dtype=complex)
    for k, sk in enumerate(s):
        out[k] = (C @ np.linalg.solve(sk * eye - A, B))[0, 0] + D[0, 0]
    return out


def _sweep(L: control.StateSpace) -> np.ndarray:
    if L.isdtime(strict=True):
        w_top = math.pi / L.dt
        return np.r_[np.logspace(-4, math.log10(w_top), N_SWEEP)[:-1], w_top]
    scale = max(1.0, float(np.max(np.abs(np.linalg.eigvals(L.A))))) if L.nstates else 1.0
    return np.logspace(-4, math.log10(1e3 * scale), N_SWEEP)


def _crossings(f, w: np.ndarray, v: np.ndarray) -> list[float]:
    """Roots of ``f`` between the sweep points where ``v`` changes sign."""
    out = []
    for k in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
        out.append(optimize.brentq(f, w[k], w[k + 1], xtol=1e-12, rtol=1e-12))
    return out


def _closed_loop_stable(L: control.StateSpace) -> bool:
    p = np.linalg.eigvals(np.asarray(control.feedback(L, 1).A, dtype=float))
    if L.isdtime(strict=True):
        return bool(np.all(np.abs(p) < 1.0))
    return bool(np.all(p.real < 0.0))


def loop_margins(L: control.StateSpace) -> LoopMargins:
    """Gain, phase and delay margins of ``L`` (continuous or sampled), by sweep and root
    finding. The critical crossover is the one with the smallest ``|PM|`` or the gain
    margin closest to 1; a gain margin at omega = 0 (``L(0) < 0``) or at the Nyquist
    frequency counts like any other."""
    w = _sweep(L)
    H = frequency_response(L, w)
    wg = _crossings(lambda x: abs(frequency_response(L, x)[0]) - 1.0, w, np.abs(H) - 1.0)
    pm, wpm, dm = math.inf, math.nan, math.inf
    for wc in wg:
        p = 180.0 + math.degrees(float(np.angle(frequency_response(L, wc)[0])))
        p = (p + 180.0) % 360.0 - 180.0
        if abs(p) < abs(pm):
            pm, wpm = p, wc
        # the phase a delay must add at this crossover to reach -180 deg
        dm = min(dm, math.radians(p % 360.0) / wc)
    cand = [(x, frequency_response(L, x)[0]) for x in
            _crossings(lambda x: frequency_response(L, x)[0].imag, w, H.imag)]
    for x in (0.0, w[-1] if L.isdtime(strict=True) else None):
        if x is not None:
            cand.append((x, frequency_response(L, x)[0]))
    gm, wgm = math.inf, math.nan
    for x, h in cand:
        if h.real < 0 and abs(h.imag) <= 1e-9 * max(1.0, abs(h)):
            g = 1.0 / abs(h)
            if abs(math.log(g)) < abs(math.log(gm)) if math.isfinite(gm) else True:
                gm, wgm = g, x
    return LoopMargins(float(gm), float(pm), float(dm), float(wgm), float(wpm),
                       _closed_loop_stable(L))


def lagged_plant(A: np.ndarray, B: np.ndarray, C: np.ndarray, lag: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The design model with the sensor filter ``1/(1 + lag s)`` (3.6) on the output row C."""
    if lag <= 0:
        return A, lqg.as_col(B), lqg.as_row(C)
    n = A.shape[0]
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n] = A
    Aa[n, :n] = lqg.as_row(C) / lag
    Aa[n, n] = -1.0 / lag
    Ba = np.vstack([lqg.as_col(B), [[0.0]]])
    Ca = np.zeros((1, n + 1))
    Ca[0, n] = 1.0
    return Aa, Ba, Ca


def discrete_loop(ctrl: DiscreteController, A: np.ndarray, B: np.ndarray, C: np.ndarray,
                  lag: float = 0.0) -> control.StateSpace:
    """Sampled loop ``F_y G`` of ``ctrl`` on the ZOH plant ``(A, B, C)`` (+ sensor lag)."""
    Ap, Bp, Cp = lagged_plant(A, B, C, lag)
    Phi, Gam = zoh(Ap, Bp, ctrl.Ts)
    G = control.ss(Phi, Gam, Cp, np.zeros((1, 1)), ctrl.Ts)
    Ac, Bc, Cc, Dc, _ = ctrl.state_space()
    F = control.ss(Ac, Bc[:, -1:], -Cc, -Dc[:, -1:], ctrl.Ts)
    return control.series(G, F)


def continuous_loop(design, lag: float = 0.0) -> control.StateSpace:
    """The continuous loop (5.39) of a design, with a sensor lag on its sensor if any."""
    dm, obs = design.dm, design.loop_observer
    if lag <= 0:
        return design.loop
    Ap, Bp, Cp = lagged_plant(dm.A, dm.B, obs.C, lag)
    G = control.ss(Ap, Bp, Cp, np.zeros((1, 1)))
    return control.series(G, lqg.controller_ss(dm.A, dm.B, obs.C, design.gains.Kx, obs.Kf))


# --- plots -------------------------------------------------------------------------------

def _grid(loops: dict) -> np.ndarray:
    w_top = min([math.pi / L.dt for L in loops.values() if L.isdtime(strict=True)] or [1e3])
    return np.logspace(-2, math.log10(w_top), 1500)


def plot_sensitivity(path, title: str, loops: dict, margins: dict) -> str:
    """|S| = |1/(1 + L)| and |T| = |L/(1 + L)| of the loops (input broken), figure 5.9."""
    from .plots import _pyplot

    plt = _pyplot()
    w = _grid(loops)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, L in loops.items():
        H = frequency_response(L, w)
        m = margins[name]
        S = np.abs(1.0 / (1.0 + H))
        a1.loglog(w, S, label=f"{name} (max {np.max(S):.2f})")
        a2.loglog(w, np.abs(H / (1.0 + H)),
                  label=f"{name}: PM {m.phase_margin_deg:.1f} deg, GM {m.gain_margin:.3g}")
    a1.set_ylabel("|S|")
    a2.set_ylabel("|T|")
    a2.set_xlabel("frequency [rad/s]")
    a1.set_title(title)
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_nyquist(path, title: str, loops: dict, margins: dict) -> str:
    """Nyquist curves of the loops near -1, with the unit circle."""
    from .plots import _pyplot

    plt = _pyplot()
    w = _grid(loops)
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for name, L in loops.items():
        H = frequency_response(L, w)
        line, = ax.plot(H.real, H.imag, lw=1.2,
                        label=f"{name}: PM {margins[name].phase_margin_deg:.1f} deg")
        ax.plot(H.real, -H.imag, lw=0.6, ls=":", color=line.get_color())
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8)
    ax.plot([-1], [0], "r+", ms=12, mew=2)
    ax.set_xlim(-3, 2)
    ax.set_ylim(-3, 2)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
