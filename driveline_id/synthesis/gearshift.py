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

from dataclasses import dataclass, field

import control
import numpy as np

from . import lqg
from .closedloop import DesignModel, Law, TransmissionSplit, model1_plant, model3_plant
from .design_model import design_basis, transmission_split
from .design_report import (
    check_sensor,
    document_head,
    load_estimator_note,
    loop_entries,
    model3_plant_entry,
    operating_point_entries,
    other_sensor,
    plot_design,
    plot_folder,
    round_sig,
    torque_limits,
)
from .lqg import LoopDesign
from .plots import plot_runs
from .shift_example import (  # noqa: F401  (re-exported)
    CASES,
    DEFAULT_THRESHOLD,
    REPORT_THRESHOLDS,
    ShiftRun,
    ShiftScenario,
    _with_case,
    example_6_1,
    run_shift,
    shift_figures,
    shift_times_by_threshold,
)

#: the thesis's design values (Example 6.1, (6.50), (6.54)-(6.55))
DEFAULT_ETA = 0.03
DEFAULT_ALPHA = 1e-4
DEFAULT_RHO = {"engine": 1e4, "wheel": 1e11}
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
    a = lqg.analyse_loop(dm, gains.Kx, sensor, rho, load_estimator=load_estimator,
                         load_noise=load_noise)
    z_uz = lqg.transmission_zeros(dm.A, dm.B, zo.M, zo.D)
    return ShiftDesign(dm, eta, alpha, wheel_speed, load, zo, cond, gains, a.observer,
                       a.loop_observer, a.margins, a.state_feedback_margins,
                       a.closed_loop_poles, a.open_loop_poles, a.zeros_um, z_uz, a.loop)


# --- the whole synthesis -----------------------------------------------------------------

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
    check_sensor(sensor)
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0 Nm, got {threshold}")
    basis = design_basis(pf, vehicle, gear, load)
    dm = basis.dm
    split = transmission_split("model1", dm.values, basis.i_t, split_method, basis.vehicle)
    kw = dict(eta=eta, alpha=alpha, wheel_speed=wheel_speed, load=basis.load,
              load_estimator=load_estimator, load_noise=load_noise)
    design = design_gearshift(dm, split, sensor=sensor, rho=rho, **kw)
    other = design_gearshift(dm, split, sensor=other_sensor(sensor), **kw)
    runs: dict = {}
    plant3 = None
    sc = ShiftScenario(w0=wheel_speed, load=basis.load, dt=dt)
    if run_simulations:
        plant1 = model1_plant(pf.model_name, basis.values, dm, basis.vehicle, split_method)
        plant3 = model3_plant(pf.model_name, basis.values, dm, basis.vehicle, split_method)
        runs = example_6_1(design, plant1, plant3, torque_limits(basis.vehicle), threshold,
                           other, sc)
    plots = plot_shift_design(plot_folder(plot_dir), basis, design, other, runs, sc)
    doc = shift_document(pf, basis, design, other, split, runs, sc, threshold, plant3, plots)
    return doc, design, runs


def plot_shift_design(d, basis, design: ShiftDesign, other: ShiftDesign, runs: dict,
                      sc: ShiftScenario) -> list[str]:
    """The gear-shift controller's PNG plots in folder ``d`` (None: none); the paths."""
    if d is None:
        return []
    plots = plot_design(
        d, "gearshift", design, other, basis.dm,
        poles_title=f"Gear-shift controller, gear {basis.gear}, {design.sensor} sensor",
        loops_title="Loop transfers F_y G (5.39) of the gear-shift controller",
        zeros={"G_um (engine speed)": design.zeros_um,
               "G_uz (transmission torque)": design.zeros_uz})
    if runs:
        plots += plot_example_6_1(d, runs, sc)
    return plots


def plot_example_6_1(d, runs: dict, sc: ShiftScenario) -> list[str]:
    """Example 6.1's runs: LQG against undamped (figs. 6.4-6.6), the three cases and,
    with a Model 3 plant, the controller on Model 3 (figs. 6.11-6.13)."""
    plots = []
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
    return plots


def shift_simulation_entries(runs: dict, sc: ShiftScenario) -> dict:
    """Figures of each run, with the shift time at each of :data:`REPORT_THRESHOLDS`."""
    return {pl: {n: {"description": r.description, **round_sig(r.figures),
                     "shift_time_s_by_threshold_Nm": round_sig(
                         shift_times_by_threshold(r.trajectory, sc.t_shift))}
                 for n, r in rr.items()} for pl, rr in runs.items()}


def shift_document(pf, basis, design: ShiftDesign, other: ShiftDesign,
                   split: TransmissionSplit, runs: dict, sc: ShiftScenario, threshold: float,
                   plant3, plots: list[str]) -> dict:
    """The gear-shift controller's ``drvid.controller/2`` document (docs/file-formats.md)."""
    zo = design.torque
    limits = torque_limits(basis.vehicle)
    return {
        **document_head("gearshift", pf, basis),
        "design": {"eta": design.eta, "alpha": design.alpha,
                   "transmission_split": split.method},
        **operating_point_entries(design, basis, design.wheel_speed),
        "transmission_torque": {"equation": "z = M x + D u  (6.8)",
                                "M": round_sig(zo.M.ravel().tolist()), "D": round_sig(zo.D),
                                "J_m_plus_J_t1": round_sig(split.J_in),
                                "b_t1": round_sig(split.b_t1), "split": split.method},
        "shift_condition": {"equation": "u_shift = mu_x theta_w' + mu_l l  (6.39)",
                            "mu_x": round_sig(design.condition.mu_x),
                            "mu_l": round_sig(design.condition.mu_l)},
        "control_law": "u = K0 x30 + Kl l - Kx x_hat  (6.47), (6.51)"
                       + load_estimator_note(design.observer),
        **loop_entries(design, other),
        "open_loop_zeros": {"G_um": lqg.complex_list(design.zeros_um),
                            "G_uz": lqg.complex_list(design.zeros_uz)},
        "limits": {"u_min": limits[0], "u_max": limits[1]},
        "figures": {
            "threshold_Nm": threshold,
            "scenario": {"w0": sc.w0, "load": sc.load, "t_shift": sc.t_shift,
                         "t_end": sc.t_end, "dt": sc.dt, "osc_amplitude": sc.osc_amplitude,
                         "t_impulse": sc.t_impulse, "impulse_width": sc.impulse_width,
                         "impulse_height": sc.impulse_height},
            "simulations": shift_simulation_entries(runs, sc),
            "model3_plant": model3_plant_entry(plant3),
            "plots": plots,
        },
    }
