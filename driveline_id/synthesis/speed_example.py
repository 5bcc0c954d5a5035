"""Example 5.1 of the speed controller: the step and load-impulse simulations (ch. 5).

A step 2 -> 2.3 rad/s at 1 s with l = 3000 Nm and a load impulse at 6 s, on Model 1
and, where available, on the nonlinear Model 3 (figures 5.1, 5.4, 5.5, 5.11-5.13),
RQV (5.1) against LQG, with the step figures: rise time, overshoot, stationary error,
wheel speed oscillation amplitude, peak deviation after the impulse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .closedloop import (
    DesignModel,
    Inputs,
    Law,
    Plant,
    Trajectory,
    observer_guess,
    simulate,
    stationary_state,
)
from .rqv import RQV_GAINS, rqv_feedforward, rqv_law

if TYPE_CHECKING:
    from .speed import SpeedDesign


# --- step figures -----------------------------------------------------------------------

def step_figures(tr: Trajectory, t_step: float, t_impulse: float | None, w_start: float,
                 w_final: float, r_final: float) -> dict[str, float]:
    """Figures of a speed step on the wheel speed.

    Returns
    -------
    dict
        ``rise_time_s`` (10 % to 90 % of ``w_final - w_start``), ``overshoot_percent``
        (peak above ``w_final`` in percent of the step), ``stationary_error_rad_s``
        (``r_final - w_final``), ``oscillation_amplitude_rad_s`` (half the largest swing
        between consecutive extrema of the wheel speed after the step),
        ``impulse_peak_deviation_rad_s`` (largest deviation from the speed at the impulse,
        after it), ``final_wheel_speed_rad_s``, ``peak_torque_Nm``.
    """
    t = tr.t
    w = tr.wheel_speed
    t_end = t_impulse if t_impulse is not None else t[-1] + 1.0
    sel = (t >= t_step) & (t < t_end)
    ts, ws = t[sel], w[sel]
    step = w_final - w_start
    out: dict[str, float] = {}
    if abs(step) > 1e-12:
        frac = (ws - w_start) / step
        i10 = np.argmax(frac >= 0.1) if np.any(frac >= 0.1) else None
        i90 = np.argmax(frac >= 0.9) if np.any(frac >= 0.9) else None
        out["rise_time_s"] = (float(ts[i90] - ts[i10]) if i10 is not None and i90 is not None
                              else math.inf)
        out["overshoot_percent"] = float(max(0.0, 100.0 * (np.max(frac) - 1.0)))
    else:
        out["rise_time_s"] = math.nan
        out["overshoot_percent"] = math.nan
    out["stationary_error_rad_s"] = float(r_final - w_final)
    out["oscillation_amplitude_rad_s"] = float(oscillation_amplitude(ws))
    if t_impulse is not None and np.any(t >= t_impulse):
        k = int(np.argmax(t >= t_impulse))
        out["impulse_peak_deviation_rad_s"] = float(np.max(np.abs(w[k:] - w[k])))
    out["final_wheel_speed_rad_s"] = float(w_final)
    out["peak_torque_Nm"] = float(np.max(tr.u[sel])) if np.any(sel) else math.nan
    return out


def oscillation_amplitude(w: np.ndarray) -> float:
    """Half the largest swing between consecutive local extrema of ``w`` (0 if monotone)."""
    dw = np.diff(w)
    sgn = np.sign(dw)
    nz = sgn != 0
    if np.count_nonzero(nz) < 2:
        return 0.0
    idx = np.flatnonzero(nz)
    s = sgn[idx]
    turns = idx[1:][s[1:] != s[:-1]]
    if turns.size < 2:
        return 0.0
    ext = w[turns]
    return float(0.5 * np.max(np.abs(np.diff(ext))))


# --- Example 5.1 -------------------------------------------------------------------------

@dataclass
class SpeedScenario:
    """Example 5.1: step ``w0 -> r`` at ``t_step``, load impulse at ``t_impulse``."""

    w0: float = 2.0
    r: float = 2.3
    load: float = 3000.0
    t_step: float = 1.0
    t_impulse: float = 6.0
    impulse_width: float = 0.1
    impulse_height: float = 1200.0
    t_end: float = 10.0
    dt: float = 1e-3

    @property
    def t(self) -> np.ndarray:
        return np.arange(int(round(self.t_end / self.dt)) + 1) * self.dt

    def reference(self) -> np.ndarray:
        t = self.t
        return np.where(t >= self.t_step - 1e-12, self.r, self.w0)

    def load_profile(self) -> np.ndarray:
        t = self.t
        imp = (t >= self.t_impulse - 1e-12) & (t < self.t_impulse + self.impulse_width - 1e-12)
        return self.load + self.impulse_height * imp


@dataclass
class SpeedRun:
    """One simulated run and its figures."""

    trajectory: Trajectory
    figures: dict[str, float]
    description: str


def run_speed(plant: Plant, dm: DesignModel, law: Law, ff: np.ndarray, sc: SpeedScenario,
              observer, limits: tuple[float, float], description: str,
              ff_final: float) -> SpeedRun:
    """Simulate one law on one plant for the scenario and compute the step figures.

    The run starts at the closed-loop stationary point for the reference before the step;
    ``ff_final`` (the feed-forward after the step) gives the final stationary point.
    """
    N = sc.t.size
    loadp = sc.load_profile()
    inputs = Inputs(np.asarray(ff, dtype=float), np.ones(N), loadp, np.zeros(N))
    x0p, u0p = plant.stationary_point(sc.w0, sc.load)
    y0 = plant.model.output(x0p, _p_with_load(plant, sc.load))
    ys = y0[0] if observer is None or observer.sensor == "engine" else y0[2]
    xg = observer_guess(observer, dm, u0p, ys, sc.load)
    tr = simulate(plant, observer, law, dm, inputs, sc.dt, l_obs=sc.load, limits=limits,
                  guess=(x0p, xg))
    # final stationary point of the closed loop after the step (no impulse)
    guess = np.concatenate([tr.x[-1], tr.x_hat[-1]])
    xf = stationary_state(plant, observer, law, dm, np.array([ff_final, 1.0, sc.load, 0.0]),
                          guess, l_obs=sc.load, limits=limits)
    w_final = float(xf[plant.index("theta_w_dot")])
    w_start = float(tr.wheel_speed[0])
    figs = step_figures(tr, sc.t_step, sc.t_impulse, w_start, w_final, sc.r)
    figs["initial_wheel_speed_rad_s"] = w_start
    if plant.label == "model3" and "clutch_torsion" in plant.model.state_names:
        th = tr.state("clutch_torsion")
        figs["min_clutch_angle_rad"] = float(np.min(th))
        figs["max_clutch_angle_rad"] = float(np.max(th))
    return SpeedRun(tr, figs, description)


def _p_with_load(plant: Plant, load: float) -> np.ndarray:
    p = plant.p.copy()
    p[-1] = load
    return p


def example_5_1(design: SpeedDesign, plant1: Plant, plant3: Plant | None,
                limits: tuple[float, float], sc: SpeedScenario | None = None,
                other_sensor: SpeedDesign | None = None) -> dict[str, dict[str, SpeedRun]]:
    """The simulations of section 5.3 and 5.5 for Example 5.1.

    Returns runs by plant label:

    * ``model1``: RQV with K_p = 8, 25, 85 and the true load in u0 (figure 5.1); the LQG law
      with full load compensation (5.25) (figure 5.4); RQV K_p = 25 without load knowledge
      and the LQG law with beta_l = 0, 0.5, 1 and the design's beta_l (figure 5.5).
    * ``model3`` (if a plant is given): the LQG law with the design's beta_l and observer,
      and with the other sensor (figures 5.11-5.13).
    """
    sc = sc or SpeedScenario(w0=design.wheel_speed, load=design.load)
    dm = design.dm
    r = sc.reference()
    out: dict[str, dict[str, SpeedRun]] = {"model1": {}}
    runs = out["model1"]
    for kp in RQV_GAINS:
        law = rqv_law(kp)
        ff = rqv_feedforward(dm, kp, r, sc.load)
        runs[law.name] = run_speed(plant1, dm, law, ff, sc, None, limits,
                                   f"RQV (5.1), K_p = {kp:g}, u0 with the load (fig. 5.1)",
                                   float(rqv_feedforward(dm, kp, sc.r, sc.load)))
    obs = design.observer
    law = design.law(beta_l=1.0, name="lqg")
    runs["lqg"] = run_speed(plant1, dm, law, design.feedforward(r, sc.load, 1.0), sc, obs,
                            limits, f"LQG (5.25)/(5.27), {design.sensor} sensor, beta_l = 1 "
                            "(fig. 5.4)", float(design.feedforward(sc.r, sc.load, 1.0)))
    law = rqv_law(25.0, "rqv_kp25_load_unknown")
    runs[law.name] = run_speed(plant1, dm, law, rqv_feedforward(dm, 25.0, r, 0.0), sc, None,
                               limits, "RQV (5.1), K_p = 25, u0 without the load (fig. 5.5)",
                               float(rqv_feedforward(dm, 25.0, sc.r, 0.0)))
    betas = sorted({0.0, 0.5, 1.0, float(design.beta_l)})
    for b in betas:
        name = f"lqg_beta{b:g}"
        runs[name] = run_speed(plant1, dm, design.law(beta_l=b, name=name),
                               design.feedforward(r, sc.load, b), sc, obs, limits,
                               f"LQG (5.26), beta_l = {b:g} (fig. 5.5)",
                               float(design.feedforward(sc.r, sc.load, b)))
    if plant3 is not None:
        out["model3"] = {}
        for d in (design, other_sensor):
            if d is None:
                continue
            name = f"lqg_{d.sensor}"
            out["model3"][name] = run_speed(
                plant3, dm, d.law(name=name), d.feedforward(r, sc.load), sc, d.observer, limits,
                f"LQG (5.27) from Model 1 on Model 3, {d.sensor} sensor, rho = {d.rho:g}, "
                f"beta_l = {d.beta_l:g} (figs. 5.11-5.13)",
                float(d.feedforward(sc.r, sc.load)))
    return out
