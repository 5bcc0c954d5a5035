"""Speed controller with active damping and RQV feel (chapter 5).

* RQV reference controller (5.1): ``u = u0 + K_p (r i - theta_m')``.
* LQ speed controller minimising (5.6) on the linearised Model 1 (5.8)-(5.9): the
  reference states r1, r2 with pole ``-alpha`` (5.13)-(5.16), weights (5.18), gain
  with cross term, control law (5.22)-(5.24), RQV feel by ``beta_l`` (5.26).
* Observer by LTR (5.28)-(5.31) for an engine or wheel speed sensor; optional
  load estimator (5.48)-(5.53).
* Analysis: closed-loop poles, margins of the loop ``F_y G`` (5.39), open-loop zeros of
  ``G_um``, the dynamic output ratio ``G_w/m`` (5.44).
* Simulations of Example 5.1 (2 -> 2.3 rad/s, l = 3000 Nm, load impulse at 6 s) on
  Model 1 and, where available, on the nonlinear Model 3 (figures 5.1, 5.4, 5.5,
  5.11-5.13), with the step figures: rise time, overshoot, stationary error, wheel
  speed oscillation amplitude, peak deviation after the impulse.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from . import lqg
from .closedloop import DesignModel, Law, gear_design_models, model1_plant, model3_plant
from .design_model import design_basis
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
from .rqv import RQV_GAINS, rqv_feedforward, rqv_law  # noqa: F401  (re-exported)
from .speed_example import (  # noqa: F401  (re-exported)
    SpeedRun,
    SpeedScenario,
    example_5_1,
    oscillation_amplitude,
    run_speed,
    step_figures,
)

#: the thesis's design values (Example 5.1, (5.25), (5.32)-(5.33))
DEFAULT_ETA = 5e-8
DEFAULT_ALPHA = 1e-4
DEFAULT_BETA = 0.0
DEFAULT_RHO = {"engine": 5e5, "wheel": 1e14}
#: load random-walk intensity of the load estimator relative to rho, 1/s^2
DEFAULT_LOAD_NOISE = 2000.0


@dataclass(frozen=True)
class SpeedGains:
    """Gains of the speed control law (5.23)/(5.26):
    ``u = K0 x30 + Kr r + Kl beta_l l - Kx x``.

    Attributes
    ----------
    Kc : ndarray
        Full LQ gain on ``x_r = (dx, r1, r2)`` (5.22).
    Kx : ndarray
        ``(K_c1, K_c2, K_c3)`` [Nm/rad, Nm s/rad, Nm s/rad].
    Kc4, Kc5 : float
        Gains on r1 [Nm s/rad] and r2 [-].
    K0 : float
        Gain on the linearisation wheel speed x30 [Nm s/rad] (5.24).
    Kr : float
        Gain on the reference speed r [Nm s/rad] (5.24).
    Kl : float
        Gain on the load l [-] (5.24).
    """

    Kc: np.ndarray
    Kx: np.ndarray
    Kc4: float
    Kc5: float
    K0: float
    Kr: float
    Kl: float

    def as_dict(self) -> dict:
        return {"Kx": [float(v) for v in self.Kx], "K0": float(self.K0), "Kr": float(self.Kr),
                "Kl": float(self.Kl), "Kc4": float(self.Kc4), "Kc5": float(self.Kc5)}


def speed_gains(dm: DesignModel, eta: float = DEFAULT_ETA,
                alpha: float = DEFAULT_ALPHA) -> SpeedGains:
    """LQ gains minimising (5.6) with the cross term, (5.13)-(5.24).

    Parameters
    ----------
    dm
        Design model (linear Model 1).
    eta
        Control weight of (5.6) [(rad/s)^2 / Nm^2].
    alpha
        Pole of the reference models (5.13)-(5.14) [1/s].
    """
    K, _ = lqg.lq_cross(*speed_criterion(dm, eta, alpha))
    return speed_gains_from_lq(dm, K)


def speed_criterion(dm: DesignModel, eta: float, alpha: float) -> tuple:
    """``(A_r, B_r, Q, R, N)`` of the speed criterion (5.13)-(5.18) on ``(dx, r1, r2)``."""
    if not eta > 0:
        raise ValueError(f"eta must be > 0, got {eta}")
    A_r, B_r = lqg.augment_reference(dm.A, dm.B, alpha)
    Q, R, N = lqg.criterion_matrices(dm.M_w, 0.0, eta, np.zeros((1, dm.n)))
    return A_r, B_r, Q, R, N


def speed_gains_from_lq(dm: DesignModel, K: np.ndarray) -> SpeedGains:
    """The law (5.22)-(5.24) from an LQ gain ``K`` on ``(dx, r1, r2)`` (continuous or
    sampled: (5.24) is stationary-point algebra, the same for both)."""
    K = np.asarray(K, dtype=float).ravel()
    M = dm.M_w
    n = dm.n
    Kx, Kc4, Kc5 = K[:n], float(K[n]), float(K[n + 1])
    st = dm.stationary
    Md_x = float((M @ st.delta_x)[0])
    Md_l = float((M @ st.delta_l)[0])
    K0 = float(Kx @ st.delta_x - Kc4 * Md_x + st.lambda_x - Kc5 * st.lambda_x)
    Kr = Kc4 + Kc5 * st.lambda_x
    Kl = float(Kx @ st.delta_l - Kc4 * Md_l + st.lambda_l)
    return SpeedGains(K, Kx, Kc4, Kc5, K0, Kr, Kl)


def dynamic_output_ratio(dm: DesignModel) -> control.TransferFunction:
    """Dynamic output ratio ``G_w/m = G_uw / G_um`` (Definition 4.1), from the design model.

    For Model 1 it is (5.44): ``(c s + k) / (i (J2 s^2 + (c + b2) s + k))``.
    """
    G_uw = control.ss2tf(lqg.plant_ss(dm.A, dm.B, dm.M_w))
    G_um = control.ss2tf(lqg.plant_ss(dm.A, dm.B, dm.C_m))
    return control.minreal(G_uw / G_um, verbose=False)


@dataclass
class SpeedDesign(LoopDesign):
    """A designed speed controller with its analysis (sections 5.3-5.4)."""

    dm: DesignModel
    eta: float
    alpha: float
    beta_l: float
    wheel_speed: float
    load: float
    gains: SpeedGains
    observer: lqg.Observer
    loop_observer: lqg.Observer
    margins: lqg.Margins
    state_feedback_margins: lqg.Margins
    closed_loop_poles: np.ndarray
    open_loop_poles: np.ndarray
    zeros_um: np.ndarray
    zeros_uw: np.ndarray
    loop: control.StateSpace = field(repr=False)

    def feedforward(self, r: np.ndarray | float, load: float, beta_l: float | None = None
                    ) -> np.ndarray:
        """``K0 x30 + Kr r + Kl beta_l l`` of (5.26); the load term is left out with the
        load estimator (it then acts on the estimate, (5.53))."""
        b = self.beta_l if beta_l is None else beta_l
        g = self.gains
        ff = g.K0 * self.wheel_speed + g.Kr * np.asarray(r, dtype=float)
        if not self.observer.with_load:
            ff = ff + g.Kl * b * load
        return ff

    def law(self, beta_l: float | None = None, name: str = "lqg") -> Law:
        """The LQG law (5.27) (or (5.53) with the load estimator) on the observer state."""
        b = self.beta_l if beta_l is None else beta_l
        K = self.gains.Kx
        if self.observer.with_load:
            K = np.r_[K, -self.gains.Kl * b]
        return Law(name, K_hat=K)


def design_speed(dm: DesignModel, *, eta: float = DEFAULT_ETA, alpha: float = DEFAULT_ALPHA,
                 beta_l: float = DEFAULT_BETA, sensor: str = "engine", rho: float | None = None,
                 wheel_speed: float = 2.0, load: float = 3000.0, load_estimator: bool = False,
                 load_noise: float = DEFAULT_LOAD_NOISE) -> SpeedDesign:
    """Design the LQG/LTR speed controller of chapter 5.

    Parameters
    ----------
    dm
        Design model (Model 1).
    eta, alpha
        Weight of (5.6) and reference pole (5.13) (thesis: 5e-8, 1e-4).
    beta_l
        Fraction of the load compensated (5.26): 0 gives RQV feel, 1 none.
    sensor, rho
        Observer sensor (``engine`` or ``wheel``) and LTR parameter (5.31); default rho
        5e5 (engine) or 1e14 (wheel) as (5.32)-(5.33).
    wheel_speed, load
        Operating point (5.54): x30 [rad/s] and l [Nm].
    load_estimator, load_noise
        Estimate the load with the augmented observer (5.48)-(5.53).
    """
    if rho is None:
        rho = DEFAULT_RHO[sensor]
    gains = speed_gains(dm, eta, alpha)
    a = lqg.analyse_loop(dm, gains.Kx, sensor, rho, load_estimator=load_estimator,
                         load_noise=load_noise)
    z_uw = lqg.transmission_zeros(dm.A, dm.B, dm.M_w)
    return SpeedDesign(dm, eta, alpha, beta_l, wheel_speed, load, gains, a.observer,
                       a.loop_observer, a.margins, a.state_feedback_margins,
                       a.closed_loop_poles, a.open_loop_poles, a.zeros_um, z_uw, a.loop)


# --- the whole synthesis -----------------------------------------------------------------

def output_ratio_figures(dm: DesignModel) -> dict[str, float]:
    """Static gain, resonance peak and its frequency of ``G_w/m`` (5.44)."""
    G = dynamic_output_ratio(dm)
    w = np.logspace(-2, 3, 2000)
    mag = np.abs(np.asarray(control.frequency_response(G, w).complex).ravel())
    k = int(np.argmax(mag))
    dc = float(np.real(G(0)))
    return {"static_gain": dc, "static_gain_times_i": dc * dm.i,
            "peak_over_static": float(mag[k] / abs(dc)), "peak_frequency_rad_s": float(w[k])}


def plot_output_ratio(path, models: dict[int, DesignModel], params_gear: int) -> str:
    """Bode plot of the dynamic output ratio ``G_w/m`` for several gears (figure 5.8)."""
    from .plots import _pyplot

    plt = _pyplot()
    w = np.logspace(-1, 2.5, 800)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for g, dm in sorted(models.items()):
        G = dynamic_output_ratio(dm)
        resp = np.asarray(control.frequency_response(G, w).complex).ravel()
        lab = f"gear {g} (i = {dm.i:.2f})" + (" - params" if g == params_gear else "")
        a1.loglog(w, np.abs(resp), label=lab)
        a2.semilogx(w, np.unwrap(np.angle(resp)) * 180 / np.pi, label=lab)
    a1.set_ylabel("|G_w/m|")
    a2.set_ylabel("phase [deg]")
    a2.set_xlabel("frequency [rad/s]")
    a1.set_title("Dynamic output ratio G_w/m = G_uw / G_um (5.44)")
    a1.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def synthesise_speed(pf, vehicle, *, gear: int | None = None, eta: float = DEFAULT_ETA,
                     alpha: float = DEFAULT_ALPHA, beta_l: float = DEFAULT_BETA,
                     sensor: str = "engine", rho: float | None = None,
                     wheel_speed: float = 2.0, load: float | None = None,
                     reference: float | None = None, load_estimator: bool = False,
                     load_noise: float = DEFAULT_LOAD_NOISE, run_simulations: bool = True,
                     plot_dir=None, dt: float = 1e-3) -> tuple[dict, SpeedDesign, dict]:
    """Design, analyse and simulate the speed controller for a params file.

    Parameters
    ----------
    pf
        A :class:`driveline_id.params.ParamsFile`.
    vehicle
        The vehicle config (its physical set serves other gears and the Model 3 plant).
    gear
        Gear to design for; the params' own gear by default.
    eta, alpha, beta_l, sensor, rho, load_estimator, load_noise
        See :func:`design_speed`.
    wheel_speed, load
        Operating point x30 [rad/s] and load [Nm] (Example 5.1: 2 rad/s, 3000 Nm; the load
        defaults to the params' load, else 3000 Nm).
    reference
        Speed after the step [rad/s] (default ``wheel_speed + 0.3``, Example 5.1's 2.3).
    run_simulations
        Simulate Example 5.1 on Model 1 (and Model 3 where possible).
    plot_dir
        Folder for the PNG plots, or None for no plots.
    dt
        RK4 step of the simulations [s].

    Returns
    -------
    doc, design, runs
        The ``drvid.controller/2`` document, the design and the simulated runs.
    """
    check_sensor(sensor)
    basis = design_basis(pf, vehicle, gear, load)
    kw = dict(eta=eta, alpha=alpha, beta_l=beta_l, wheel_speed=wheel_speed, load=basis.load,
              load_estimator=load_estimator, load_noise=load_noise)
    design = design_speed(basis.dm, sensor=sensor, rho=rho, **kw)
    other = design_speed(basis.dm, sensor=other_sensor(sensor), **kw)
    sc = SpeedScenario(w0=wheel_speed, r=wheel_speed + 0.3 if reference is None else reference,
                       load=basis.load, dt=dt)
    runs: dict = {}
    plant3 = None
    if run_simulations:
        plant1 = model1_plant(pf.model_name, basis.values, basis.dm, basis.vehicle)
        plant3 = model3_plant(pf.model_name, basis.values, basis.dm, basis.vehicle)
        runs = example_5_1(design, plant1, plant3, torque_limits(basis.vehicle), sc,
                           other_sensor=other)
    gm_models = output_ratio_models(basis)
    plots = plot_speed_design(plot_folder(plot_dir), basis, design, other, runs, gm_models)
    doc = speed_document(pf, basis, design, other, runs, sc, plant3, gm_models, plots)
    return doc, design, runs


def output_ratio_models(basis) -> dict[int, DesignModel]:
    """Design models of gears 1, 7, 14 (those the vehicle has) and the design's gear, for
    the dynamic output ratio ``G_w/m`` (5.44) (figure 5.8)."""
    gear, vehicle = basis.gear, basis.vehicle
    gears = sorted({g for g in (1, 7, 14, gear) if g in vehicle.gears} | {gear})
    models = gear_design_models(vehicle, [g for g in gears if g != gear], i_f=basis.i_f)
    models[gear] = basis.dm
    return models


def plot_speed_design(d, basis, design: SpeedDesign, other: SpeedDesign, runs: dict,
                      gm_models: dict[int, DesignModel]) -> list[str]:
    """The speed controller's PNG plots in folder ``d`` (None: none); the paths written."""
    if d is None:
        return []
    plots = plot_design(
        d, "speed", design, other, basis.dm,
        poles_title=f"Speed controller, gear {basis.gear}, {design.sensor} sensor",
        loops_title="Loop transfers: F_y G (5.39) and K_c (sI - A)^-1 B (5.38)",
        zeros={"G_um (engine speed)": design.zeros_um, "G_uw (wheel speed)": design.zeros_uw})
    plots.append(plot_output_ratio(d / "speed_output_ratio.png", gm_models, basis.gear))
    if runs:
        plots += plot_example_5_1(d, runs)
    return plots


def plot_example_5_1(d, runs: dict) -> list[str]:
    """Example 5.1's runs: RQV against LQG (figs. 5.1, 5.4), the RQV feel (fig. 5.5) and,
    with a Model 3 plant, the controller on Model 3 (figs. 5.11-5.13)."""
    plots = []
    r1 = {k: v.trajectory for k, v in runs["model1"].items()}
    pan = [("wheel_speed", "wheel speed [rad/s]"), ("engine_speed", "engine [rad/s]"),
           ("u", "u [Nm]")]
    plots.append(plot_runs(
        d / "speed_example_5_1.png",
        "Example 5.1 on Model 1: RQV (5.1) vs LQG (5.25) (figs. 5.1, 5.4)",
        {k: r1[k] for k in ("rqv_kp8", "rqv_kp25", "rqv_kp85", "lqg")}, pan,
        {"rqv_kp8": "-", "rqv_kp25": "--", "rqv_kp85": "-.", "lqg": "k-"}))
    feel = {k: v for k, v in r1.items() if k.startswith("lqg_beta")}
    feel["rqv_kp25_load_unknown"] = r1["rqv_kp25_load_unknown"]
    plots.append(plot_runs(
        d / "speed_rqv_feel.png", "RQV feel by beta_l (5.26) (fig. 5.5)", feel,
        [("wheel_speed", "wheel speed [rad/s]"), ("u", "u [Nm]")],
        {"rqv_kp25_load_unknown": "k--"}))
    if "model3" in runs:
        r3 = {k: v.trajectory for k, v in runs["model3"].items()}
        plots.append(plot_runs(
            d / "speed_model3.png",
            "Controller from Model 1 on Model 3 (figs. 5.11-5.13)", r3,
            [("wheel_speed", "wheel speed [rad/s]"), ("u", "u [Nm]"),
             ("clutch_torsion", "clutch angle [rad]")]))
    return plots


def speed_document(pf, basis, design: SpeedDesign, other: SpeedDesign, runs: dict,
                   sc: SpeedScenario, plant3, gm_models: dict[int, DesignModel],
                   plots: list[str]) -> dict:
    """The speed controller's ``drvid.controller/2`` document (docs/file-formats.md)."""
    dm = basis.dm
    limits = torque_limits(basis.vehicle)
    return {
        **document_head("speed", pf, basis),
        "design": {"eta": design.eta, "alpha": design.alpha, "beta_l": design.beta_l},
        **operating_point_entries(design, basis, design.wheel_speed),
        "stationary_map": round_sig({
            "delta_x": dm.stationary.delta_x.tolist(), "delta_l": dm.stationary.delta_l.tolist(),
            "lambda_x": dm.stationary.lambda_x, "lambda_l": dm.stationary.lambda_l}),
        "control_law": "u = K0 x30 + Kr r + Kl beta_l l - Kx x_hat  (5.26)-(5.27)"
                       + load_estimator_note(design.observer),
        **loop_entries(design, other),
        "open_loop_zeros": {"G_um": lqg.complex_list(design.zeros_um),
                            "G_uw": lqg.complex_list(design.zeros_uw)},
        "output_ratio": {f"gear_{k}": round_sig(output_ratio_figures(m))
                         for k, m in sorted(gm_models.items())},
        "limits": {"u_min": limits[0], "u_max": limits[1]},
        "figures": {
            "scenario": {"w0": sc.w0, "r": sc.r, "load": sc.load, "t_step": sc.t_step,
                         "t_impulse": sc.t_impulse, "impulse_width": sc.impulse_width,
                         "impulse_height": sc.impulse_height, "t_end": sc.t_end, "dt": sc.dt},
            "simulations": {pl: {n: {"description": r.description, **round_sig(r.figures)}
                                 for n, r in rr.items()} for pl, rr in runs.items()},
            "model3_plant": model3_plant_entry(plant3),
            "plots": plots,
        },
    }
