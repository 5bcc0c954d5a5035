"""From design to ECU: the ``discrete`` section of ``drvid.controller/2``.

For a continuous speed or gear-shift design (chapters 5-6) this module

* samples it (:mod:`.discrete`) at ``Ts`` with torque limits and resolution;
* compares the loops (:mod:`.sampled_loop`): margins of the continuous loop (5.39),
  of the sampled one, and of both with a sensor lag (3.6) on the controller's
  sensor; the margin each costs;
* checks the sampled controller against the continuous one on the nominal plant
  (Example 5.1 step, Example 6.1 shift), and, with another params file, runs both
  on that plant (:mod:`.verify`) and reports the figures side by side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import discrete as dc
from . import sampled_loop as sl
from . import verify as vf
from .closedloop import Trajectory, plot_runs, round_sig

#: gear-shift thresholds [Nm] at which verification shift times are reported
SHIFT_THRESHOLDS = (5.0, 10.0, 20.0, 50.0)


def loop_report(design, loop_ctrl: dc.DiscreteController, lag: float) -> tuple[dict, dict]:
    """Margins of the continuous and the sampled loop, without and with the sensor lag
    ``lag`` [s], and what sampling and the lag cost. Returns ``(report, loops)``."""
    dm, C = design.dm, design.loop_observer.C
    loops = {"continuous": design.loop,
             f"sampled, Ts = {loop_ctrl.Ts * 1e3:g} ms": sl.discrete_loop(loop_ctrl, dm.A, dm.B, C)}
    if lag > 0:
        loops[f"continuous, sensor lag {lag:g} s"] = sl.continuous_loop(design, lag)
        loops[f"sampled, sensor lag {lag:g} s"] = sl.discrete_loop(loop_ctrl, dm.A, dm.B, C, lag)
    mg = {k: sl.loop_margins(L) for k, L in loops.items()}
    keys = list(mg)
    rep = {"sensor_lag_s": lag, "continuous": mg[keys[0]].as_dict(),
           "sampled": mg[keys[1]].as_dict(),
           "lost_by_sampling": _lost(mg[keys[0]], mg[keys[1]])}
    if lag > 0:
        rep["continuous_with_lag"] = mg[keys[2]].as_dict()
        rep["sampled_with_lag"] = mg[keys[3]].as_dict()
        rep["lost_by_sensor_lag"] = _lost(mg[keys[1]], mg[keys[3]])
    import control

    p = np.linalg.eigvals(np.asarray(control.feedback(loops[keys[1]], 1).A, dtype=float))
    rep["closed_loop_poles_z"] = _sorted_z(p)
    rep["closed_loop_poles_s"] = _sorted_z(np.log(p.astype(complex)) / loop_ctrl.Ts, False)
    return round_sig(rep, 8), {"loops": loops, "margins": mg}


def _lost(a: sl.LoopMargins, b: sl.LoopMargins) -> dict:
    return {"phase_margin_deg": a.phase_margin_deg - b.phase_margin_deg,
            "delay_margin_s": a.delay_margin_s - b.delay_margin_s}


def _sorted_z(p: np.ndarray, by_modulus: bool = True) -> list:
    from . import lqg

    p = np.asarray(p, dtype=complex)
    key = -np.abs(p) if by_modulus else p.real
    return lqg.complex_list(p[np.lexsort((p.imag, key))], 8)


def _scenario(kind: str, doc: dict):
    from .gearshift import ShiftScenario
    from .speed import SpeedScenario

    sc = dict(doc["figures"]["scenario"])
    return SpeedScenario(**sc) if kind == "speed" else ShiftScenario(**sc)


def _continuous_run(kind: str, design, plant, sc, limits, threshold):
    from . import gearshift as gs
    from . import speed as sp

    if kind == "speed":
        r = sp.run_speed(plant, design.dm, design.law(), design.feedforward(sc.reference(),
                         sc.load), sc, design.observer, limits, "continuous",
                         float(design.feedforward(sc.r, sc.load)))
        return vf.SampledRun(r.trajectory, vf.speed_run_figures(r.trajectory, sc),
                             "continuous controller")
    r = gs.run_shift(plant, design, design.law(), design.feedforward(sc.load), sc, threshold,
                     limits, "continuous")
    return _by_threshold(vf.SampledRun(r.trajectory, gs.shift_figures(
        r.trajectory, sc.t_shift, threshold), "continuous controller"), sc)


def _sampled_run(kind: str, plant, ctrl, sc, threshold, dt, description):
    if kind == "speed":
        return vf.speed_sampled_run(plant, ctrl, sc, dt, description)
    return _by_threshold(vf.shift_sampled_run(plant, ctrl, sc, threshold, dt, description), sc)


def _by_threshold(run: vf.SampledRun, sc) -> vf.SampledRun:
    """Add the shift times for :data:`SHIFT_THRESHOLDS` to a gear-shift run's figures."""
    from .gearshift import shift_figures

    run.figures["shift_time_s_by_threshold_Nm"] = {
        f"{th:g}": shift_figures(run.trajectory, sc.t_shift, th)["shift_time_s"]
        for th in SHIFT_THRESHOLDS}
    return run


def step_difference(kind: str, a: Trajectory, b: Trajectory, sc) -> dict:
    """Largest difference of two runs at ``b``'s instants: wheel speed over the step (until
    the impulse) relative to the reference step, or transmission torque after the shift
    command relative to its value at the command."""
    if kind == "speed":
        sel = b.t < sc.t_impulse
        va = np.interp(b.t[sel], a.t, a.wheel_speed)
        d = float(np.max(np.abs(b.wheel_speed[sel] - va)))
        return {"max_wheel_speed_difference_rad_s": d,
                "relative_to_step": d / abs(sc.r - sc.w0)}
    sel = b.t >= sc.t_shift
    va = np.interp(b.t[sel], a.t, a.z)
    d = float(np.max(np.abs(b.z[sel] - va)))
    k = int(np.argmax(b.t >= sc.t_shift))
    return {"max_transmission_torque_difference_Nm": d,
            "relative_to_torque_at_command": d / max(abs(float(b.z[k])), 1e-9)}


def _figs(run: vf.SampledRun) -> dict:
    return {"description": run.description, **round_sig(run.figures)}


def verification_report(kind: str, design, ctrl: dc.DiscreteController, plant, sc,
                        nominal: dict, threshold: float, dt: float, lag: float,
                        verify_pf) -> tuple[dict, dict]:
    """Runs of the sampled controller on the nominal plant and on ``plant`` (the verify
    params'), beside ``nominal['continuous']`` (the continuous design on the nominal
    plant). Returns the report and the runs."""
    runs = {"nominal_continuous": nominal["continuous"],
            "sampled_nominal": _sampled_run(kind, nominal["plant"], ctrl, sc, threshold, dt,
                                            "sampled controller, nominal plant"),
            "sampled_verify": _sampled_run(kind, plant, ctrl, sc, threshold, dt,
                                           f"sampled controller on {plant.model.name}")}
    rep = {"params_file": str(verify_pf.path), "model": verify_pf.model_name,
           "plant_states": list(plant.model.state_names),
           "sensor_lag_s": lag, "sensor_lag_on": f"{ctrl.sensor}_speed" if lag > 0 else None,
           "torque_resolution_Nm": ctrl.resolution,
           "limits": {"u_min": ctrl.limits[0], "u_max": ctrl.limits[1]},
           "rk4_step_s": ctrl.Ts / vf.substeps(ctrl.Ts, dt),
           "runs": {k: _figs(r) for k, r in runs.items()}}
    if kind == "gearshift":
        rep["threshold_Nm"] = threshold
    return rep, runs


def _plots(kind: str, d: Path, loops: dict, runs: dict, title: str) -> list[str]:
    d.mkdir(parents=True, exist_ok=True)
    out = [sl.plot_sensitivity(d / f"{kind}_sampled_sensitivity.png",
                               f"{title}: sensitivity S and complementary T (input broken)",
                               loops["loops"], loops["margins"]),
           sl.plot_nyquist(d / f"{kind}_sampled_nyquist.png", f"{title}: Nyquist of F_y G",
                           loops["loops"], loops["margins"])]
    if runs:
        tr = {k: r.trajectory for k, r in runs.items()}
        pan = ([("wheel_speed", "wheel speed [rad/s]"), ("engine_speed", "engine [rad/s]"),
                ("u", "u [Nm]")] if kind == "speed" else
               [("z", "z [Nm]"), ("u", "u [Nm]"), ("wheel_speed", "wheel [rad/s]")])
        out.append(plot_runs(d / f"{kind}_verify.png", f"{title}: nominal design vs sampled "
                             "controller on the verification plant", tr, pan,
                             {"nominal_continuous": "k-", "sampled_nominal": "--",
                              "sampled_verify": "r-"}))
    return out


def add_sampled(doc: dict, design, *, kind: str, vehicle, Ts: float = dc.DEFAULT_TS,
                resolution: float = dc.DEFAULT_RESOLUTION, sensor_lag="auto", pf=None,
                verify_pf=None, run_simulations: bool = True, plot_dir=None,
                dt: float = 1e-3, threshold: float = 50.0,
                split_method: str = "assumption") -> dc.DiscreteController:
    """Add the ``discrete`` section to a controller document (in place).

    Parameters
    ----------
    doc, design, kind
        Document and design of :func:`.speed.synthesise_speed` or
        :func:`.gearshift.synthesise_gearshift`; ``kind`` is ``speed`` or ``gearshift``.
    vehicle
        Vehicle config (torque limits, physical set).
    Ts, resolution
        Sampling time [s] and torque resolution [Nm] (0: none).
    sensor_lag
        ``auto`` (the lag fitted with ``transmission_sensor_lag`` in ``verify_pf``, else in
        ``pf``) or seconds, on the controller's sensor for the margins and the check.
    pf, verify_pf
        The design's params file, and the params of the plant to verify on (or None).
    run_simulations
        Check the sampled controller against the continuous one on the nominal plant.
    plot_dir, dt, threshold, split_method
        Plot folder (None: no plots), RK4 step [s], gear-shift threshold [Nm], split.

    Returns
    -------
    DiscreteController
        The sampled controller written to the document.
    """
    limits = (vehicle.limits["u_min"], vehicle.limits["u_max"])
    ctrl = dc.discretise(design, Ts, limits, resolution)
    loop_ctrl = dc.discretise(design, Ts, limits, resolution, observer=design.loop_observer)
    lag = vf.resolve_sensor_lag(sensor_lag, verify_pf if verify_pf is not None else pf)
    sec = dc.controller_dict(ctrl)
    rep, loops = loop_report(design, loop_ctrl, lag)
    sec["loop"] = rep
    runs: dict = {}
    nominal: dict = {}
    if run_simulations or verify_pf is not None:
        sc = _scenario(kind, doc)
        nominal["plant"] = vf.nominal_plant(design, vehicle, split_method)
        nominal["continuous"] = _continuous_run(kind, design, nominal["plant"], sc, limits,
                                                threshold)
    if run_simulations:
        from dataclasses import replace

        exact = _sampled_run(kind, nominal["plant"], replace(ctrl, resolution=0.0), sc,
                             threshold, dt, "sampled controller, no rounding")
        sec["step_check"] = {
            "what": "sampled controller (no torque rounding) against the continuous one on "
                    "the nominal plant, " + ("Example 5.1" if kind == "speed" else
                                             "Example 6.1 plain"),
            **round_sig(step_difference(kind, nominal["continuous"].trajectory,
                                        exact.trajectory, sc)),
            "continuous": _figs(nominal["continuous"]), "sampled": _figs(exact)}
    if verify_pf is not None:
        plant = vf.verification_plant(verify_pf, doc["gear"], vehicle, ctrl.sensor, lag,
                                      split_method)
        sec["verification"], runs = verification_report(
            kind, design, ctrl, plant, sc, nominal, threshold, dt, lag, verify_pf)
    plots = []
    if plot_dir is not None:
        title = f"{'Speed' if kind == 'speed' else 'Gear-shift'} controller, gear {doc['gear']}"
        plots = _plots(kind, Path(plot_dir), loops, runs, title)
    sec["plots"] = plots
    doc["figures"]["plots"] = list(doc["figures"]["plots"]) + plots
    doc["discrete"] = sec
    return ctrl
