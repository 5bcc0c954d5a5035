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

import math
from dataclasses import dataclass, field

import control
import numpy as np

from . import lqg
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
from .lqg import LoopDesign

#: the thesis's design values (Example 5.1, (5.25), (5.32)-(5.33))
DEFAULT_ETA = 5e-8
DEFAULT_ALPHA = 1e-4
DEFAULT_BETA = 0.0
DEFAULT_RHO = {"engine": 5e5, "wheel": 1e14}
#: load random-walk intensity of the load estimator relative to rho, 1/s^2
DEFAULT_LOAD_NOISE = 2000.0
#: RQV gains of figure 5.1
RQV_GAINS = (8.0, 25.0, 85.0)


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


def rqv_feedforward(dm: DesignModel, K_p: float, r: np.ndarray | float,
                    load_assumed: float) -> np.ndarray:
    """Feed-forward of the RQV law (5.1): ``u0(r) + K_p i r``.

    ``u0`` is the stationary torque (5.4) at the reference speed for the load the RQV
    controller assumes: the true load keeps the stationary level the same for all
    gains (figure 5.1); 0 gives RQV's load-dependent stationary error (figure 5.5).
    """
    st = dm.stationary
    r = np.asarray(r, dtype=float)
    return st.lambda_x * r + st.lambda_l * load_assumed + K_p * dm.i * r


def rqv_law(K_p: float, name: str | None = None) -> Law:
    """RQV law (5.1) as feedback ``K_p`` on the measured engine speed."""
    return Law(name or f"rqv_kp{K_p:g}", K_y=np.array([K_p, 0.0, 0.0]))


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
    loop_obs = lqg.ltr_observer(dm.A, dm.B, dm.H, dm.C, sensor, rho)
    obs = loop_obs if not load_estimator else lqg.ltr_observer(
        dm.A, dm.B, dm.H, dm.C, sensor, rho, with_load=True, load_noise=load_noise)
    L = lqg.loop_transfer(dm.A, dm.B, loop_obs.C, gains.Kx, loop_obs.Kf)
    mg = lqg.margins(L)
    sf = lqg.margins(lqg.state_feedback_loop(dm.A, dm.B, gains.Kx))
    poles = lqg.closed_loop_poles(dm.A, dm.B, loop_obs.C, gains.Kx, loop_obs.Kf)
    ol = lqg.sort_poles(np.linalg.eigvals(dm.A))
    z_um = lqg.transmission_zeros(dm.A, dm.B, dm.C_m)
    z_uw = lqg.transmission_zeros(dm.A, dm.B, dm.M_w)
    return SpeedDesign(dm, eta, alpha, beta_l, wheel_speed, load, gains, obs, loop_obs, mg, sf,
                       poles, ol, z_um, z_uw, L)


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
    from .closedloop import _pyplot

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
    from dataclasses import replace
    from pathlib import Path

    from driveline_id.models import parse_model_name

    from .closedloop import (
        design_model,
        gear_design_models,
        model1_plant,
        model3_plant,
        params_for_gear,
        plot_loops,
        plot_poles,
        plot_runs,
        round_sig,
    )

    if sensor not in lqg.SENSORS:
        raise ValueError(f"sensor must be engine or wheel, got {sensor!r}")
    gear, values, i_t, i_f = params_for_gear(pf, gear, vehicle)
    if pf.physical:
        vehicle = replace(vehicle, physical={**vehicle.physical, **pf.physical})
    base = parse_model_name(pf.model_name).base
    dm = design_model(values, i_t, i_f, vehicle, base)
    if load is None:
        load = float(values.get("l", 3000.0))
    design = design_speed(dm, eta=eta, alpha=alpha, beta_l=beta_l, sensor=sensor, rho=rho,
                          wheel_speed=wheel_speed, load=load, load_estimator=load_estimator,
                          load_noise=load_noise)
    other_sensor = "wheel" if sensor == "engine" else "engine"
    other = design_speed(dm, eta=eta, alpha=alpha, beta_l=beta_l, sensor=other_sensor,
                         wheel_speed=wheel_speed, load=load, load_estimator=load_estimator,
                         load_noise=load_noise)
    limits = (vehicle.limits["u_min"], vehicle.limits["u_max"])
    runs: dict = {}
    sc = SpeedScenario(w0=wheel_speed, r=wheel_speed + 0.3 if reference is None else reference,
                       load=load, dt=dt)
    plant3 = None
    if run_simulations:
        plant1 = model1_plant(pf.model_name, values, dm, vehicle)
        plant3 = model3_plant(pf.model_name, values, dm, vehicle)
        runs = example_5_1(design, plant1, plant3, limits, sc, other_sensor=other)
    gears = sorted({g for g in (1, 7, 14, gear) if g in vehicle.gears} | {gear})
    gm_models = gear_design_models(vehicle, [g for g in gears if g != gear], i_f=i_f)
    gm_models[gear] = dm
    x0, u0 = design.operating_point()
    plots: list[str] = []
    if plot_dir is not None:
        d = Path(plot_dir)
        d.mkdir(parents=True, exist_ok=True)
        plots.append(plot_poles(
            d / "speed_poles.png", f"Speed controller, gear {gear}, {sensor} sensor",
            design.closed_loop_poles, design.open_loop_poles,
            {"G_um (engine speed)": design.zeros_um, "G_uw (wheel speed)": design.zeros_uw}))
        plots.append(plot_loops(
            d / "speed_loop.png", "Loop transfers: F_y G (5.39) and K_c (sI - A)^-1 B (5.38)",
            {f"F_y G, {sensor} sensor": design.loop, f"F_y G, {other_sensor} sensor": other.loop,
             "full state": lqg.state_feedback_loop(dm.A, dm.B, design.gains.Kx)},
            {f"F_y G, {sensor} sensor": design.margins,
             f"F_y G, {other_sensor} sensor": other.margins,
             "full state": design.state_feedback_margins}))
        plots.append(plot_output_ratio(d / "speed_output_ratio.png", gm_models, gear))
        if runs:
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
    g = design.gains
    obs = design.observer
    doc = {
        "schema": "drvid.controller/2",
        "kind": "speed",
        "params_file": str(pf.path),
        "model": pf.model_name,
        "design_model": "model1",
        "vehicle": vehicle.name,
        "gear": gear,
        "ratios": {"i_t": i_t, "i_f": i_f, "i": dm.i},
        "design_parameters": round_sig(dict(dm.values)),
        "design": {"eta": eta, "alpha": alpha, "beta_l": beta_l},
        "warnings": [w for w in [vehicle.engine_speed_warning(
            wheel_speed * dm.i, f"gear {gear} at wheel speed {wheel_speed:g} rad/s")] if w],
        "operating_point": {"wheel_speed": wheel_speed, "load": load,
                            "state_names": list(dm.model.state_names),
                            "x0": round_sig(x0.tolist()), "u0": round_sig(u0)},
        "stationary_map": round_sig({
            "delta_x": dm.stationary.delta_x.tolist(), "delta_l": dm.stationary.delta_l.tolist(),
            "lambda_x": dm.stationary.lambda_x, "lambda_l": dm.stationary.lambda_l}),
        "control_law": "u = K0 x30 + Kr r + Kl beta_l l - Kx x_hat  (5.26)-(5.27)"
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
            "model3_plant": (None if plant3 is None else round_sig(dict(plant3.values))),
            "plots": plots,
        },
    }
    return doc, design, runs
