"""Example 6.1 of the gear-shift controller: the shift simulations (ch. 6).

3 rad/s, 3000 Nm, shift commanded at t = 2 s: without disturbance, with oscillations
before the shift, with a load impulse at 3 s; the LQG law compared with the undamped
condition (6.39) and unconstrained damping (6.34), on Model 1 and, where available, on
the nonlinear Model 3. Figure: time from the shift command until ``|z|`` stays below a
threshold, and the wheel speed lost meanwhile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .closedloop import Inputs, Law, Plant, Trajectory, observer_guess, simulate

if TYPE_CHECKING:
    from .gearshift import ShiftDesign

#: |z| [Nm] below which the shift condition counts as reached
DEFAULT_THRESHOLD = 50.0
#: thresholds [Nm] at which the shift time is also reported
REPORT_THRESHOLDS = (5.0, 10.0, 20.0, 50.0)


# --- figures -----------------------------------------------------------------------------

def shift_figures(tr: Trajectory, t_shift: float, threshold: float) -> dict[str, float]:
    """Time from the shift command until ``|z| < threshold`` for the rest of the run.

    Returns
    -------
    dict
        ``shift_time_s`` (inf if ``|z|`` is above the threshold at the end),
        ``speed_lost_rad_s`` (wheel speed at the command minus at that time),
        ``z_at_command_Nm``, ``max_abs_z_after_command_Nm``, ``final_z_Nm``,
        ``min_torque_Nm``, ``max_torque_Nm`` (controller output after the command).
    """
    t = tr.t
    k0 = int(np.argmax(t >= t_shift - 1e-12))
    z = tr.z[k0:]
    ts = t[k0:]
    w = tr.wheel_speed
    above = np.flatnonzero(np.abs(z) >= threshold)
    if above.size == 0:
        k_ok = 0
    elif above[-1] == z.size - 1:
        k_ok = None
    else:
        k_ok = int(above[-1]) + 1
    out: dict[str, float] = {}
    if k_ok is None:
        out["shift_time_s"] = math.inf
        out["speed_lost_rad_s"] = math.nan
    else:
        out["shift_time_s"] = float(ts[k_ok] - ts[0])
        out["speed_lost_rad_s"] = float(w[k0] - w[k0 + k_ok])
    out["z_at_command_Nm"] = float(tr.z[k0])
    out["max_abs_z_after_command_Nm"] = float(np.max(np.abs(z)))
    out["final_z_Nm"] = float(z[-1])
    out["min_torque_Nm"] = float(np.min(tr.u[k0:]))
    out["max_torque_Nm"] = float(np.max(tr.u[k0:]))
    return out


def shift_times_by_threshold(tr: Trajectory, t_shift: float) -> dict[str, float]:
    """Shift time [s] of a run at each of :data:`REPORT_THRESHOLDS` (keys: the threshold
    in Nm)."""
    return {f"{th:g}": shift_figures(tr, t_shift, th)["shift_time_s"]
            for th in REPORT_THRESHOLDS}


# --- Example 6.1 -------------------------------------------------------------------------

@dataclass
class ShiftScenario:
    """Example 6.1: stationary at ``w0``, load ``load``, shift commanded at ``t_shift``.

    ``case``: ``plain`` (no disturbance), ``oscillating`` (a sinusoid on the torque before
    the command, at the driveline resonance, amplitude ``osc_amplitude``), ``impulse``
    (load pulse of ``impulse_height`` for ``impulse_width`` at ``t_impulse``).
    """

    w0: float = 3.0
    load: float = 3000.0
    t_shift: float = 2.0
    t_end: float = 8.0
    dt: float = 1e-3
    case: str = "plain"
    osc_amplitude: float = 100.0
    osc_frequency: float | None = None
    t_impulse: float = 3.0
    impulse_width: float = 0.1
    impulse_height: float = 1200.0

    @property
    def t(self) -> np.ndarray:
        return np.arange(int(round(self.t_end / self.dt)) + 1) * self.dt

    def load_profile(self) -> np.ndarray:
        t = self.t
        lp = np.full(t.size, self.load)
        if self.case == "impulse":
            imp = (t >= self.t_impulse - 1e-12) & (t < self.t_impulse + self.impulse_width - 1e-12)
            lp = lp + self.impulse_height * imp
        return lp

    def disturbance(self, resonance: float) -> np.ndarray:
        t = self.t
        if self.case != "oscillating":
            return np.zeros(t.size)
        w = self.osc_frequency or resonance
        return np.where(t < self.t_shift - 1e-12, self.osc_amplitude * np.sin(w * t), 0.0)


CASES = ("plain", "oscillating", "impulse")


@dataclass
class ShiftRun:
    trajectory: Trajectory
    figures: dict[str, float]
    description: str


def run_shift(plant: Plant, design: ShiftDesign, law: Law, ff_after: float,
              sc: ShiftScenario, threshold: float, limits: tuple[float, float],
              description: str, observer=None) -> ShiftRun:
    """Simulate a run: stationary driving (``u = u0``) until ``t_shift``, then ``law``."""
    dm = design.dm
    obs = observer if observer is not None else design.observer
    t = sc.t
    x0p, u0p = plant.stationary_point(sc.w0, sc.load)
    after = t >= sc.t_shift - 1e-12
    c = np.where(after, ff_after, u0p)
    s = after.astype(float)
    res = float(np.max(np.abs(design.open_loop_poles.imag))) or 1.0
    inputs = Inputs(c, s, sc.load_profile(), sc.disturbance(res))
    p = plant.p.copy()
    p[-1] = sc.load
    y0 = plant.model.output(x0p, p)
    ys = y0[0] if obs.sensor == "engine" else y0[2]
    xg = observer_guess(obs, dm, u0p, ys, sc.load)
    tr = simulate(plant, obs, law, dm, inputs, sc.dt, l_obs=sc.load, limits=limits,
                  guess=(x0p, xg))
    figs = shift_figures(tr, sc.t_shift, threshold)
    if plant.label == "model3" and "clutch_torsion" in plant.model.state_names:
        th = tr.state("clutch_torsion")
        figs["min_clutch_angle_rad"] = float(np.min(th))
    return ShiftRun(tr, figs, description)


def example_6_1(design: ShiftDesign, plant1: Plant, plant3: Plant | None,
                limits: tuple[float, float], threshold: float = DEFAULT_THRESHOLD,
                other_sensor: ShiftDesign | None = None,
                base: ShiftScenario | None = None) -> dict[str, dict[str, ShiftRun]]:
    """The simulations of sections 6.3, 6.5 and 6.7 for Example 6.1.

    Runs by plant label; names ``<law>_<case>``:

    * ``model1``: the LQG law (6.51) with the design's sensor, and the undamped condition
      (6.39), each for the cases plain / oscillating / impulse (figures 6.5, 6.6);
      unconstrained damping (6.34), plain (figure 6.4).
    * ``model3`` (if given): the LQG law with both sensors for the three cases
      (figures 6.11-6.13).
    """
    base = base or ShiftScenario(w0=design.wheel_speed, load=design.load)
    out: dict[str, dict[str, ShiftRun]] = {"model1": {}}
    r1 = out["model1"]
    for case in CASES:
        sc = _with_case(base, case)
        r1[f"lqg_{case}"] = run_shift(
            plant1, design, design.law(f"lqg_{case}"), design.feedforward(sc.load), sc,
            threshold, limits, f"LQG (6.51), {design.sensor} sensor, {case} (fig. 6.6)")
        r1[f"undamped_{case}"] = run_shift(
            plant1, design, design.undamped_law(f"undamped_{case}"),
            design.undamped_feedforward(sc.load), sc, threshold, limits,
            f"undamped gear-shift condition (6.39), {case} (fig. 6.5)")
    sc = _with_case(base, "plain")
    r1["unconstrained_plain"] = run_shift(
        plant1, design, design.unconstrained_law("unconstrained_plain"), 0.0, sc, threshold,
        limits, "unconstrained active damping (6.34), true state, no saturation (fig. 6.4)")
    if plant3 is not None:
        out["model3"] = {}
        for d in (design, other_sensor):
            if d is None:
                continue
            for case in CASES:
                sc = _with_case(base, case)
                name = f"lqg_{d.sensor}_{case}"
                out["model3"][name] = run_shift(
                    plant3, d, d.law(name), d.feedforward(sc.load), sc, threshold, limits,
                    f"LQG (6.51) from Model 1 on Model 3, {d.sensor} sensor, rho = {d.rho:g}, "
                    f"{case} (figs. 6.11-6.13)")
    return out


def _with_case(sc: ShiftScenario, case: str) -> ShiftScenario:
    return replace(sc, case=case)
