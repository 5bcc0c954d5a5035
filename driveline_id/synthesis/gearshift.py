"""Gear-shift controller: transmission torque to zero with active damping (chapter 6).

* Transmission torque ``z = M x + D u`` (6.8) of Model 1, with Assumption 6.1 and
  (6.19)-(6.20) (or the vehicle's physical split); for Model 2/3 plants (6.25)/(6.33).
* Undamped gear-shift condition ``u_shift = mu_x theta_w' + mu_l l`` (6.36)-(6.39).
* LQ on the gear-shift criterion (6.40)-(6.49) with the reference states of (5.13)-(5.16).
* Observer by LTR as for the speed controller (6.51)-(6.55).
* Simulations like Example 6.1 (3 rad/s, 3000 Nm, shift commanded at t = 2 s):
  without disturbance, with oscillations before the shift, with a load impulse at 3 s;
  compared with the undamped condition (6.39) and unconstrained damping (6.34). Figure:
  time from the shift command until ``|z|`` stays below a threshold, and the wheel speed
  lost meanwhile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import control
import numpy as np

from . import lqg
from .closedloop import (
    DesignModel,
    Inputs,
    Law,
    Plant,
    Trajectory,
    TransmissionSplit,
    observer_guess,
    simulate,
)
from .lqg import LoopDesign

#: the thesis's design values (Example 6.1, (6.50), (6.54)-(6.55))
DEFAULT_ETA = 0.03
DEFAULT_ALPHA = 1e-4
DEFAULT_RHO = {"engine": 1e4, "wheel": 1e11}
DEFAULT_THRESHOLD = 50.0
DEFAULT_LOAD_NOISE = 2000.0


@dataclass(frozen=True)
class TorqueOutput:
    """``z = M x + D u`` (6.8) on the design model and the split it came from."""

    M: np.ndarray
    D: float
    split: TransmissionSplit


def torque_output(dm: DesignModel, split: TransmissionSplit) -> TorqueOutput:
    """Performance output (6.8) of Model 1 from the design model's rows.

    ``z = u - b_t1 theta_m' - (J_m + J_t1) theta_m''`` (6.5) with ``theta_m''`` the second
    row of ``A x + B u`` (the load does not act on the engine side):
    ``M = -b_t1 e_2 - (J_m + J_t1) A_2``, ``D = 1 - (J_m + J_t1) B_2``.
    """
    A2 = dm.A[1]
    e2 = np.zeros(dm.n)
    e2[1] = 1.0
    M = -split.b_t1 * e2 - split.J_in * A2
    D = 1.0 - split.J_in * float(dm.B[1, 0])
    return TorqueOutput(lqg.as_row(M), float(D), split)


@dataclass(frozen=True)
class ShiftCondition:
    """Undamped gear-shift condition (6.39): ``u_shift = mu_x theta_w' + mu_l l``.

    Attributes
    ----------
    mu_x : float
        [Nm s/rad].
    mu_l : float
        [-].
    """

    mu_x: float
    mu_l: float

    def torque(self, wheel_speed, load):
        return self.mu_x * np.asarray(wheel_speed, dtype=float) + self.mu_l * load


def shift_condition(dm: DesignModel, split: TransmissionSplit) -> ShiftCondition:
    """``mu_x``, ``mu_l`` of (6.39) from the stiff driveline (6.36) and (6.37)."""
    v = dm.values
    i = dm.i
    J1, J2, b1, b2 = v["J1"], v["J2"], v["b1"], v["b2"]
    Jt = J1 * i**2 + J2
    g = split.J_in * i / Jt
    den = 1.0 - split.J_in * i**2 / Jt
    mu_x = (split.b_t1 * i - g * (b1 * i**2 + b2)) / den
    mu_l = -g / den
    return ShiftCondition(float(mu_x), float(mu_l))


@dataclass(frozen=True)
class ShiftGains:
    """Gains of the gear-shift law (6.47): ``u = K0 x30 + Kl l - Kx x``.

    Attributes
    ----------
    Kc : ndarray
        Full LQ gain on ``(dx, r1, r2)`` (6.46).
    Kx : ndarray
        ``(K_c1, K_c2, K_c3)`` [Nm/rad, Nm s/rad, Nm s/rad].
    Kc4, Kc5 : float
        Gains on r1 [-] and r2 [-].
    K0 : float
        Gain on the wheel speed x30 at the shift command [Nm s/rad] (6.48).
    Kl : float
        Gain on the load [-] (6.48).
    """

    Kc: np.ndarray
    Kx: np.ndarray
    Kc4: float
    Kc5: float
    K0: float
    Kl: float

    def as_dict(self) -> dict:
        return {"Kx": [float(v) for v in self.Kx], "K0": float(self.K0), "Kl": float(self.Kl),
                "Kc4": float(self.Kc4), "Kc5": float(self.Kc5)}


def shift_gains(dm: DesignModel, zo: TorqueOutput, cond: ShiftCondition,
                eta: float = DEFAULT_ETA, alpha: float = DEFAULT_ALPHA) -> ShiftGains:
    """LQ gains minimising the gear-shift criterion (6.40)-(6.49).

    Weights (6.44): ``Q = (M 1 0)^T (M 1 0) + eta (S 0 1)^T (S 0 1)``,
    ``N = (M 1 0)^T D + eta (S 0 1)^T``, ``R = D^2 + eta``, ``S = -mu_x C_w``.
    """
    K, _ = lqg.lq_cross(*shift_criterion(dm, zo, cond, eta, alpha))
    return shift_gains_from_lq(dm, zo, cond, K)


def shift_criterion(dm: DesignModel, zo: TorqueOutput, cond: ShiftCondition, eta: float,
                    alpha: float) -> tuple:
    """``(A_r, B_r, Q, R, N)`` of the gear-shift criterion (6.41)-(6.44)."""
    if not eta > 0:
        raise ValueError(f"eta must be > 0, got {eta}")
    A_r, B_r = lqg.augment_reference(dm.A, dm.B, alpha)
    Q, R, N = lqg.criterion_matrices(zo.M, zo.D, eta, -cond.mu_x * dm.M_w)
    return A_r, B_r, Q, R, N


def shift_gains_from_lq(dm: DesignModel, zo: TorqueOutput, cond: ShiftCondition,
                        K: np.ndarray) -> ShiftGains:
    """The law (6.46)-(6.49) from an LQ gain ``K`` on ``(dx, r1, r2)``."""
    K = np.asarray(K, dtype=float).ravel()
    n = dm.n
    Kx, Kc4, Kc5 = K[:n], float(K[n]), float(K[n + 1])
    st = dm.stationary
    # (6.49): Gamma = (1 - Kc4 D - Kc5, Kx - Kc4 M, Kc5); (6.48)
    g0 = 1.0 - Kc4 * zo.D - Kc5
    gx = Kx - Kc4 * zo.M.ravel()
    K0 = st.lambda_x * g0 + float(gx @ st.delta_x) + cond.mu_x * Kc5
    Kl = st.lambda_l * g0 + float(gx @ st.delta_l) + cond.mu_l * Kc5
    return ShiftGains(K, Kx, Kc4, Kc5, float(K0), float(Kl))


def unconstrained_gain(zo: TorqueOutput) -> np.ndarray:
    """State feedback ``u = -D^-1 M x`` of unconstrained active damping (6.34)."""
    if abs(zo.D) < 1e-15:
        raise ValueError("D = 0: z does not depend on u and (6.34) does not exist")
    return zo.M.ravel() / zo.D


@dataclass
class ShiftDesign(LoopDesign):
    """A designed gear-shift controller with its analysis (sections 6.5-6.6)."""

    dm: DesignModel
    eta: float
    alpha: float
    wheel_speed: float
    load: float
    torque: TorqueOutput
    condition: ShiftCondition
    gains: ShiftGains
    observer: lqg.Observer
    loop_observer: lqg.Observer
    margins: lqg.Margins
    state_feedback_margins: lqg.Margins
    closed_loop_poles: np.ndarray
    open_loop_poles: np.ndarray
    zeros_um: np.ndarray
    zeros_uz: np.ndarray
    loop: control.StateSpace = field(repr=False)

    def feedforward(self, load: float) -> float:
        """``K0 x30 + Kl l`` of (6.47)/(6.51) (without ``Kl l`` for the load estimator)."""
        ff = self.gains.K0 * self.wheel_speed
        if not self.observer.with_load:
            ff += self.gains.Kl * load
        return float(ff)

    def law(self, name: str = "lqg") -> Law:
        """The LQG gear-shift law (6.51) on the observer state."""
        K = self.gains.Kx
        if self.observer.with_load:
            K = np.r_[K, -self.gains.Kl]
        return Law(name, K_hat=K)

    def undamped_law(self, name: str = "undamped") -> Law:
        """The undamped condition (6.39) on the estimated wheel speed (and load)."""
        K = np.zeros(self.observer.n)
        K[2] = -self.condition.mu_x
        if self.observer.with_load:
            K[-1] = -self.condition.mu_l
        return Law(name, K_hat=K)

    def undamped_feedforward(self, load: float) -> float:
        return 0.0 if self.observer.with_load else self.condition.mu_l * load

    def unconstrained_law(self, name: str = "unconstrained") -> Law:
        """Unconstrained active damping (6.34) on the true Model 1 state, no saturation."""
        return Law(name, K_x=unconstrained_gain(self.torque), saturate=False)


def design_gearshift(dm: DesignModel, split: TransmissionSplit, *, eta: float = DEFAULT_ETA,
                     alpha: float = DEFAULT_ALPHA, sensor: str = "engine",
                     rho: float | None = None, wheel_speed: float = 3.0, load: float = 3000.0,
                     load_estimator: bool = False,
                     load_noise: float = DEFAULT_LOAD_NOISE) -> ShiftDesign:
    """Design the LQG/LTR gear-shift controller of chapter 6.

    Parameters
    ----------
    dm
        Design model (Model 1).
    split
        Transmission split for (6.8): Assumption 6.1 with (6.19)-(6.20), or physical.
    eta, alpha
        Weight of (6.40) and reference pole (thesis: 0.03, 1e-4).
    sensor, rho
        Observer sensor and LTR parameter; default rho 1e4 (engine) or 1e11 (wheel)
        as (6.54)-(6.55).
    wheel_speed, load
        Operating point at the shift command (6.35): x30 [rad/s], l [Nm].
    load_estimator, load_noise
        Estimate the load with the augmented observer (5.48)-(5.53).
    """
    if rho is None:
        rho = DEFAULT_RHO[sensor]
    zo = torque_output(dm, split)
    cond = shift_condition(dm, split)
    gains = shift_gains(dm, zo, cond, eta, alpha)
    loop_obs = lqg.ltr_observer(dm.A, dm.B, dm.H, dm.C, sensor, rho)
    obs = loop_obs if not load_estimator else lqg.ltr_observer(
        dm.A, dm.B, dm.H, dm.C, sensor, rho, with_load=True, load_noise=load_noise)
    L = lqg.loop_transfer(dm.A, dm.B, loop_obs.C, gains.Kx, loop_obs.Kf)
    mg = lqg.margins(L)
    sf = lqg.margins(lqg.state_feedback_loop(dm.A, dm.B, gains.Kx))
    poles = lqg.closed_loop_poles(dm.A, dm.B, loop_obs.C, gains.Kx, loop_obs.Kf)
    ol = lqg.sort_poles(np.linalg.eigvals(dm.A))
    z_um = lqg.transmission_zeros(dm.A, dm.B, dm.C_m)
    z_uz = lqg.transmission_zeros(dm.A, dm.B, zo.M, zo.D)
    return ShiftDesign(dm, eta, alpha, wheel_speed, load, zo, cond, gains, obs, loop_obs, mg,
                       sf, poles, ol, z_um, z_uz, L)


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


# --- the whole synthesis -----------------------------------------------------------------

#: thresholds [Nm] at which the shift time is also reported
REPORT_THRESHOLDS = (5.0, 10.0, 20.0, 50.0)


def synthesise_gearshift(pf, vehicle, *, gear: int | None = None, eta: float = DEFAULT_ETA,
                         alpha: float = DEFAULT_ALPHA, sensor: str = "engine",
                         rho: float | None = None, wheel_speed: float = 3.0,
                         load: float | None = None, threshold: float = DEFAULT_THRESHOLD,
                         split_method: str = "assumption", load_estimator: bool = False,
                         load_noise: float = DEFAULT_LOAD_NOISE, run_simulations: bool = True,
                         plot_dir=None, dt: float = 1e-3) -> tuple[dict, ShiftDesign, dict]:
    """Design, analyse and simulate the gear-shift controller for a params file.

    Parameters
    ----------
    pf, vehicle, gear
        Params file, vehicle config, gear (see :func:`.speed.synthesise_speed`).
    eta, alpha, sensor, rho, load_estimator, load_noise
        See :func:`design_gearshift`.
    wheel_speed, load
        Operating point at the shift command (Example 6.1: 3 rad/s, 3000 Nm; the load
        defaults to the params' load, else 3000 Nm).
    threshold
        ``|z|`` [Nm] below which the shift condition counts as reached.
    split_method
        ``assumption`` (Assumption 6.1, (6.19)-(6.20)) or ``physical`` (vehicle config).
    run_simulations, plot_dir, dt
        As for the speed controller.

    Returns
    -------
    doc, design, runs
    """
    from pathlib import Path

    from driveline_id.models import parse_model_name

    from .closedloop import (
        design_model,
        model1_plant,
        model3_plant,
        params_for_gear,
        plot_loops,
        plot_poles,
        plot_runs,
        round_sig,
        transmission_split,
    )

    if sensor not in lqg.SENSORS:
        raise ValueError(f"sensor must be engine or wheel, got {sensor!r}")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0 Nm, got {threshold}")
    gear, values, i_t, i_f = params_for_gear(pf, gear, vehicle)
    if pf.physical:
        vehicle = replace(vehicle, physical={**vehicle.physical, **pf.physical})
    base = parse_model_name(pf.model_name).base
    dm = design_model(values, i_t, i_f, vehicle, base)
    if load is None:
        load = float(values.get("l", 3000.0))
    split = transmission_split("model1", dm.values, i_t, split_method, vehicle)
    kw = dict(eta=eta, alpha=alpha, wheel_speed=wheel_speed, load=load,
              load_estimator=load_estimator, load_noise=load_noise)
    design = design_gearshift(dm, split, sensor=sensor, rho=rho, **kw)
    other_sensor = "wheel" if sensor == "engine" else "engine"
    other = design_gearshift(dm, split, sensor=other_sensor, **kw)
    limits = (vehicle.limits["u_min"], vehicle.limits["u_max"])
    runs: dict = {}
    plant3 = None
    sc = ShiftScenario(w0=wheel_speed, load=load, dt=dt)
    if run_simulations:
        plant1 = model1_plant(pf.model_name, values, dm, vehicle, split_method)
        plant3 = model3_plant(pf.model_name, values, dm, vehicle, split_method)
        runs = example_6_1(design, plant1, plant3, limits, threshold, other, sc)
    x0, u0 = design.operating_point()
    plots: list[str] = []
    if plot_dir is not None:
        d = Path(plot_dir)
        d.mkdir(parents=True, exist_ok=True)
        plots.append(plot_poles(
            d / "gearshift_poles.png", f"Gear-shift controller, gear {gear}, {sensor} sensor",
            design.closed_loop_poles, design.open_loop_poles,
            {"G_um (engine speed)": design.zeros_um, "G_uz (transmission torque)":
             design.zeros_uz}))
        plots.append(plot_loops(
            d / "gearshift_loop.png", "Loop transfers F_y G (5.39) of the gear-shift controller",
            {f"F_y G, {sensor} sensor": design.loop, f"F_y G, {other_sensor} sensor": other.loop,
             "full state": lqg.state_feedback_loop(dm.A, dm.B, design.gains.Kx)},
            {f"F_y G, {sensor} sensor": design.margins,
             f"F_y G, {other_sensor} sensor": other.margins,
             "full state": design.state_feedback_margins}))
        if runs:
            r1 = {k: v.trajectory for k, v in runs["model1"].items()}
            pan = [("z", "z [Nm]"), ("u", "u [Nm]"), ("wheel_speed", "wheel [rad/s]"),
                   ("engine_speed", "engine [rad/s]")]
            plots.append(plot_runs(
                d / "gearshift_example_6_1.png",
                f"Example 6.1 on Model 1, shift at t = {sc.t_shift:g} s (figs. 6.4-6.6)",
                {k: r1[k] for k in ("lqg_plain", "undamped_plain")}, pan,
                {"lqg_plain": "k-", "undamped_plain": "--"}))
            plots.append(plot_runs(
                d / "gearshift_cases.png",
                "LQG (solid) vs undamped (dashed): plain, initial oscillations, load impulse",
                {k: v for k, v in r1.items() if not k.startswith("unconstrained")},
                [("z", "z [Nm]"), ("u", "u [Nm]")],
                {k: ("-" if k.startswith("lqg") else "--") for k in r1}))
            if "model3" in runs:
                r3 = {k: v.trajectory for k, v in runs["model3"].items()}
                plots.append(plot_runs(
                    d / "gearshift_model3.png",
                    "Controller from Model 1 on Model 3 (figs. 6.11-6.13)", r3,
                    [("z", "z [Nm]"), ("u", "u [Nm]"), ("clutch_torsion", "clutch [rad]")],
                    {k: ("-" if "_wheel_" in k else "--") for k in r3}))
    sims: dict = {}
    for pl, rr in runs.items():
        sims[pl] = {}
        for n, r in rr.items():
            by_th = {f"{th:g}": shift_figures(r.trajectory, sc.t_shift, th)["shift_time_s"]
                     for th in REPORT_THRESHOLDS}
            sims[pl][n] = {"description": r.description, **round_sig(r.figures),
                           "shift_time_s_by_threshold_Nm": round_sig(by_th)}
    g = design.gains
    obs = design.observer
    zo = design.torque
    doc = {
        "schema": "drvid.controller/2",
        "kind": "gearshift",
        "params_file": str(pf.path),
        "model": pf.model_name,
        "design_model": "model1",
        "vehicle": vehicle.name,
        "gear": gear,
        "ratios": {"i_t": i_t, "i_f": i_f, "i": dm.i},
        "design_parameters": round_sig(dict(dm.values)),
        "design": {"eta": eta, "alpha": alpha, "transmission_split": split.method},
        "warnings": [w for w in [vehicle.engine_speed_warning(
            wheel_speed * dm.i, f"gear {gear} at wheel speed {wheel_speed:g} rad/s")] if w],
        "operating_point": {"wheel_speed": wheel_speed, "load": load,
                            "state_names": list(dm.model.state_names),
                            "x0": round_sig(x0.tolist()), "u0": round_sig(u0)},
        "transmission_torque": {"equation": "z = M x + D u  (6.8)",
                                "M": round_sig(zo.M.ravel().tolist()), "D": round_sig(zo.D),
                                "J_m_plus_J_t1": round_sig(split.J_in),
                                "b_t1": round_sig(split.b_t1), "split": split.method},
        "shift_condition": {"equation": "u_shift = mu_x theta_w' + mu_l l  (6.39)",
                            "mu_x": round_sig(design.condition.mu_x),
                            "mu_l": round_sig(design.condition.mu_l)},
        "control_law": "u = K0 x30 + Kl l - Kx x_hat  (6.47), (6.51)"
                       + ("; l = l_hat from the load estimator (5.53)" if obs.with_load else ""),
        "gains": round_sig(g.as_dict()),
        "observer": {"sensor": obs.sensor, "rho": obs.rho,
                     "Kf": round_sig(obs.Kf.ravel().tolist()),
                     "poles": lqg.complex_list(obs.poles),
                     "load_estimator": obs.with_load,
                     **({"load_noise": obs.load_noise} if obs.with_load else {})},
        "margins": round_sig(design.margins.as_dict()),
        "margins_other_sensor": {"sensor": other.sensor, "rho": other.rho,
                                 **round_sig(other.margins.as_dict())},
        "state_feedback_margins": round_sig(design.state_feedback_margins.as_dict()),
        "closed_loop_poles": lqg.complex_list(design.closed_loop_poles),
        "open_loop_poles": lqg.complex_list(design.open_loop_poles),
        "open_loop_zeros": {"G_um": lqg.complex_list(design.zeros_um),
                            "G_uz": lqg.complex_list(design.zeros_uz)},
        "limits": {"u_min": limits[0], "u_max": limits[1]},
        "figures": {
            "threshold_Nm": threshold,
            "scenario": {"w0": sc.w0, "load": sc.load, "t_shift": sc.t_shift,
                         "t_end": sc.t_end, "dt": sc.dt, "osc_amplitude": sc.osc_amplitude,
                         "t_impulse": sc.t_impulse, "impulse_width": sc.impulse_width,
                         "impulse_height": sc.impulse_height},
            "simulations": sims,
            "model3_plant": (None if plant3 is None else round_sig(dict(plant3.values))),
            "plots": plots,
        },
    }
    return doc, design, runs
