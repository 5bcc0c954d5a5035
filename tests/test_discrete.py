"""Sampled (ECU) controllers: margins against the continuous design, the state-space form,
the C export, the schedule, and the check on a diagnosed plant against an independent
simulation."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import control
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.params import read_params
from driveline_id.synthesis import discrete as dc
from driveline_id.synthesis import ecu
from driveline_id.synthesis import gearshift as gs
from driveline_id.synthesis import sampled_loop as sl
from driveline_id.synthesis import speed as sp
from driveline_id.synthesis import verify as vf
from driveline_id.synthesis.closedloop import transmission_split

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
EXAMPLE = str(CONFIGS / "thesis_example.params.yaml")
LAG_BACKLASH = str(CONFIGS / "thesis_example_lag_backlash.params.yaml")
LIMITS = (-300.0, 2300.0)


@pytest.fixture(scope="module")
def speed(dm):
    return sp.design_speed(dm)


@pytest.fixture(scope="module")
def shift(dm):
    return gs.design_gearshift(dm, transmission_split("model1", dm.values, dm.i_t))


def sampled_margins(design, Ts, lag=0.0):
    c = dc.discretise(design, Ts, LIMITS, observer=design.loop_observer)
    return sl.loop_margins(sl.discrete_loop(c, design.dm.A, design.dm.B,
                                            design.loop_observer.C, lag))


def test_sweep_margins_reproduce_the_continuous_ones(speed, shift, dm):
    """The sweep used for the sampled loops gives (5.32), (6.54) on the continuous loops."""
    for d in (speed, shift, sp.design_speed(dm, sensor="wheel")):
        m = sl.loop_margins(d.loop)
        assert m.phase_margin_deg == pytest.approx(d.margins.phase_margin_deg, abs=1e-6)
        assert m.gain_margin == pytest.approx(d.margins.gain_margin, rel=1e-6)
        assert m.stable
    assert sl.loop_margins(shift.loop).gm_frequency == 0.0


def test_speed_loop_at_10_ms_keeps_the_phase_margin_and_50_ms_loses_some(speed, shift):
    m10 = sampled_margins(speed, 0.01)
    assert abs(m10.phase_margin_deg - 60.5) < 3.0 and m10.stable
    m50 = sampled_margins(speed, 0.05)
    lost = speed.margins.phase_margin_deg - m50.phase_margin_deg
    assert 5.0 < lost < 15.0
    # the gain margin of the sampled loop is finite (the Nyquist point), the continuous inf
    assert math.isinf(speed.margins.gain_margin) and math.isfinite(m50.gain_margin)
    assert abs(sampled_margins(shift, 0.01).phase_margin_deg - 77.3) < 1.0
    # and python-control's frequency-response method agrees on the sampled loop
    c = dc.discretise(speed, 0.05, LIMITS, observer=speed.loop_observer)
    L = sl.discrete_loop(c, speed.dm.A, speed.dm.B, speed.loop_observer.C)
    w = np.logspace(-3, math.log10(math.pi / 0.05), 20000)
    _, pm, _, _, _, _ = control.stability_margins(control.frd(L, w), returnall=False)
    assert pm == pytest.approx(m50.phase_margin_deg, abs=0.05)


def test_sampled_gains_tend_to_the_continuous_ones(speed):
    c = dc.discretise(speed, 1e-4, LIMITS)
    assert c.gains.Kx == pytest.approx(speed.gains.Kx, rel=1e-3)
    assert c.gains.Kr == pytest.approx(speed.gains.Kr, rel=1e-3)
    assert c.gains.K0 == pytest.approx(speed.gains.K0, rel=2e-3)


def test_step_response_at_10_ms_within_2_percent(speed, vehicle):
    sc = sp.SpeedScenario(t_end=6.0)
    plant = vf.nominal_plant(speed, vehicle)
    cont = ecu._continuous_run("speed", speed, plant, sc, LIMITS, 50.0)
    ctrl = dc.discretise(speed, 0.01, LIMITS, resolution=0.0)
    run = vf.speed_sampled_run(plant, ctrl, sc, 1e-3, "sampled")
    diff = ecu.step_difference("speed", cont.trajectory, run.trajectory, sc)
    assert diff["relative_to_step"] < 0.02
    assert run.figures["overshoot_percent"] == pytest.approx(
        cont.figures["overshoot_percent"], abs=0.5)


@pytest.mark.parametrize("estimator", [False, True])
def test_state_space_is_the_observer_form(dm, estimator):
    d = sp.design_speed(dm, load_estimator=estimator, beta_l=0.5)
    c = dc.discretise(d, 0.02, (-1e9, 1e9), resolution=0.0)
    A, B, C, D, x_off = c.state_space()
    rng = np.random.default_rng(1)
    r, y = 2.0 + 0.1 * rng.standard_normal(50), 119 + rng.standard_normal(50)
    xp = c.initial_state(109.0, 119.0)
    u_obs = c.response(r, y, xp)
    x = xp.copy()
    for k in range(50):
        v = np.array([r[k], y[k]])
        assert float((C @ x + D @ v)[0]) + c.u_off == pytest.approx(u_obs[k], abs=1e-8)
        x = A @ x + B @ v + x_off


C_DRIVER = r"""
#include <stdio.h>
#include "drvid_{kind}.h"
int main(void) {{
    drvid_{kind}_state s; int n, k, i; double r, y, u, hold;
    if (scanf("%d", &n) != 1) return 1;
    for (i = 0; i < DRVID_{KIND}_N; ++i) if (scanf("%lf", &s.xp[i]) != 1) return 1;
    for (k = 0; k < n; ++k) {{
        if (scanf("%lf %lf %lf", &r, &y, &hold) != 3) return 1;
        u = drvid_{kind}_output(&s, {rarg}y);
        drvid_{kind}_update(&s, hold != hold ? u : hold);
        printf("%.17g\n", u);
    }}
    return 0;
}}
"""


def run_c(tmp_path: Path, ctrl, xp0, r, y, hold):
    from driveline_id.synthesis.export_c import export_c

    d = tmp_path / ctrl.kind
    d.mkdir()
    for path, text in export_c(ctrl, d):
        path.write_text(text)
    (d / "main.c").write_text(C_DRIVER.format(kind=ctrl.kind, KIND=ctrl.kind.upper(),
                                              rarg="r, " if ctrl.kind == "speed" else ""))
    exe = d / "ctrl"
    cc = subprocess.run([shutil.which("gcc") or shutil.which("cc"), "-std=c99", "-Wall",
                         "-Wextra", "-pedantic", "-Werror", "-O2", "-o", str(exe),
                         str(d / "main.c"), str(d / f"drvid_{ctrl.kind}.c"), "-lm"],
                        capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    lines = [str(len(y)), " ".join(f"{v:.17g}" for v in xp0)]
    lines += [f"{a:.17g} {b:.17g} {'nan' if math.isnan(h) else f'{h:.17g}'}"
              for a, b, h in zip(r, y, hold, strict=True)]
    out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True,
                         text=True, check=True)
    return np.array([float(v) for v in out.stdout.split()])


@pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cc")), reason="no C compiler")
def test_c_export_reproduces_the_python_step_response(tmp_path, speed, shift, vehicle):
    """The C99 pair, compiled, gives the torques of Python's sampled closed-loop run."""
    for design, sc in ((speed, sp.SpeedScenario(t_end=4.0)), (shift, gs.ShiftScenario(t_end=4.0))):
        ctrl = dc.discretise(design, 0.01, LIMITS, resolution=1.0)
        plant = vf.nominal_plant(design, vehicle)
        m = vf.substeps(ctrl.Ts, 1e-3)
        x0, u0 = plant.stationary_point(sc.w0, sc.load)
        y0 = plant.model.output(x0, vf._p(plant, sc.load))[0]
        xp0 = ctrl.initial_state(u0, y0)
        ks = np.arange(int(round(sc.t_end / ctrl.Ts))) * ctrl.Ts
        if ctrl.kind == "speed":
            r_k = np.where(ks >= sc.t_step - 1e-12, sc.r, sc.w0)
            hold, before = np.full(ks.size, math.nan), None
        else:
            r_k = np.zeros(ks.size)
            hold = np.where(ks < sc.t_shift - 1e-12, u0, math.nan)
            before = (sc.t_shift, u0)
        tr, _ = vf.sampled_simulation(
            plant, ctrl, t_end=sc.t_end, dt=1e-3, x0=x0, xp0=xp0, hold_before=before,
            reference=lambda t, r_k=r_k, Ts=ctrl.Ts: r_k[int(round(t / Ts))],
            load=lambda t, load=sc.load: load)
        y_k = tr.y[::m][:-1, 0]
        assert tr.t[::m][:-1] == pytest.approx(ks)
        u_py = tr.u_cmd[::m][:-1]
        u_c = run_c(tmp_path, ctrl, xp0, r_k, y_k, hold)
        u_ref = np.array([ctrl.actuate(v) for v in u_py])
        assert np.max(np.abs(u_c - u_ref)) <= 1e-9
        assert np.ptp(u_c) > 10.0       # a real transient, not a constant


# --- check on the diagnosed plant -------------------------------------------------------

def independent_run(doc: dict, pf, t_end: float, sc: dict, settle: float):
    """Model 1 (2.25)-(2.26) with an exact backlash dead zone (2.53) and the sensor filter
    (3.6) on the engine speed, written here from the thesis and integrated by solve_ivp
    over each hold interval, with the difference equations of the YAML."""
    from scipy.integrate import solve_ivp

    v = pf.values
    i = pf.ratios["i_t"] * pf.ratios["i_f"]
    J1, J2, k, c, b1, b2, alpha, a = (v[n] for n in ("J1", "J2", "k", "c", "b1", "b2",
                                                     "alpha", "alpha_b"))

    def rhs(t, x, u, load):
        phi, wm, ww, yf = x
        dphi = wm / i - ww
        gap = abs(phi) <= a
        m = 0.0 if gap else k * (phi - math.copysign(a, phi)) + c * dphi
        return [dphi, (u - b1 * wm - m / i) / J1, (m - b2 * ww - load) / J2, (wm - yf) / alpha]

    d = doc["discrete"]
    f = d["observer_form"]
    Phi, Gam, E = np.array(f["Phi"]), np.array(f["Gamma"]), np.array(f["e"])
    C, L, K = np.array(f["C"]), np.array(f["L"]), np.array(f["K"])
    Ts, q = d["Ts"], d["torque_resolution_Nm"]
    lo, hi = d["limits"]["u_min"], d["limits"]["u_max"]
    w0, load0 = sc["w0"], sc["load"]
    phi0 = a + (b2 * w0 + load0) / k
    u0 = b1 * i * w0 + (b2 * w0 + load0) / i
    x = np.array([phi0, i * w0, w0, i * w0])
    n = Phi.shape[0]
    xp = np.linalg.solve(np.eye(n) - Phi @ (np.eye(n) - np.outer(L, C)),
                         Phi @ L * x[3] + Gam * u0 + E)
    T, W = [], []
    nk = int(round((settle + t_end) / Ts))
    for kk in range(nk):
        t = kk * Ts - settle
        r = sc["r"] if t >= sc["t_step"] - 1e-12 else w0
        imp = sc["t_impulse"] - 1e-12 <= t < sc["t_impulse"] + sc["impulse_width"] - 1e-12
        load = load0 + (sc["impulse_height"] if imp else 0.0)
        xh = xp + L * (x[3] - C @ xp)
        u = min(max(f["u_offset"] + f["Kr"] * r - K @ xh, lo), hi)
        u = q * math.floor(u / q + 0.5)
        xp = Phi @ xh + Gam * u + E
        sol = solve_ivp(rhs, (0.0, Ts), x, args=(u, load), method="LSODA", rtol=1e-9,
                        atol=1e-11, max_step=Ts / 4)
        x = sol.y[:, -1]
        T.append(t + Ts)
        W.append(x[2])
    T, W = np.array(T), np.array(W)
    keep = T >= 0
    return T[keep], W[keep], float(np.interp(0.0, T, W))


def test_verification_on_lag_and_backlash_against_an_independent_simulation(tmp_path):
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--verify-on", LAG_BACKLASH,
                                  "--no-sim", "--no-plots", "--out", str(tmp_path / "c.yaml")])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load((tmp_path / "c.yaml").read_text())
    assert doc["schema"] == "drvid.controller/2"
    v = doc["discrete"]["verification"]
    assert v["sensor_lag_s"] == 0.1 and v["sensor_lag_on"] == "engine_speed"
    nom, ver = v["runs"]["nominal_continuous"], v["runs"]["sampled_verify"]
    # the lag and the backlash degrade the step: more overshoot, more oscillation
    assert ver["overshoot_percent"] > 3 * nom["overshoot_percent"]
    assert ver["oscillation_amplitude_rad_s"] > 3 * nom["oscillation_amplitude_rad_s"]
    assert ver["residual_oscillation_rad_s"] > 10 * nom["residual_oscillation_rad_s"]
    assert "sampled_verify" in r.output and "verification on" in r.output
    # independent: thesis equations by hand, solve_ivp, the YAML's difference equations
    sc = doc["figures"]["scenario"]
    t, w, w_start = independent_run(doc, read_params(LAG_BACKLASH), sc["t_impulse"], sc,
                                     vf.SETTLE_S)
    w_final = float(np.mean(w[(t >= sc["t_impulse"] - 1.0) & (t < sc["t_impulse"])]))
    after = t >= sc["t_step"]
    overshoot = 100 * (np.max(w[after]) - w_final) / (w_final - w_start)
    assert overshoot == pytest.approx(ver["overshoot_percent"], abs=0.1)
    resid = 0.5 * np.ptp(w[(t >= sc["t_impulse"] - vf.RESIDUAL_WINDOW_S) & (t < sc["t_impulse"])])
    assert resid == pytest.approx(ver["residual_oscillation_rad_s"], rel=0.05)
    assert w_final == pytest.approx(ver["final_wheel_speed_rad_s"], abs=1e-3)


# --- command line --------------------------------------------------------------------------

def test_gearshift_sampled_and_verified_design_only(tmp_path):
    out = tmp_path / "s.yaml"
    r = CliRunner().invoke(main, ["synth", "gearshift", EXAMPLE, "--no-sim", "--no-plots",
                                  "--ts", "0.02", "--verify-on", LAG_BACKLASH, "--sensor-lag",
                                  "0", "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = yaml.safe_load(out.read_text())["discrete"]
    assert d["Ts"] == 0.02 and d["inputs"] == ["measured_speed"]
    assert np.array(d["state_space"]["B"]).shape == (3, 1)
    assert d["loop"]["sensor_lag_s"] == 0 and "lost_by_sensor_lag" not in d["loop"]
    assert abs(d["loop"]["sampled"]["phase_margin_deg"] - 77.3) < 2.0
    runs = d["verification"]["runs"]
    assert set(runs) == {"nominal_continuous", "sampled_nominal", "sampled_verify"}
    assert all(math.isfinite(x["shift_time_s"]) for x in runs.values())
    r = CliRunner().invoke(main, ["show", str(out), "--format", "json"])
    assert r.exit_code == 0 and "sampled margin" in r.output


def test_gears_schedule_and_bad_options(tmp_path):
    out = tmp_path / "c.yaml"
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                                  "--gears", "1-3,14", "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(out.read_text())
    sched = yaml.safe_load((tmp_path / "c_schedule.yaml").read_text())
    assert sched["schema"] == "drvid.controller_schedule/1"
    assert [g["gear"] for g in sched["gears"]] == [1, 2, 3, 14]
    assert sched["gears"][0]["gains"]["Kx"] == pytest.approx(doc["gains"]["Kx"], rel=1e-5)
    assert sched["gears"][0]["discrete"]["gains"]["Kr"] == pytest.approx(
        doc["discrete"]["gains"]["Kr"], rel=1e-9)
    # every gear at the engine speed of the params' gear's operating point
    engine = [g["engine_speed_rad_s"] for g in sched["gears"]]
    assert engine == pytest.approx([2.0 * sched["gears"][0]["i"]] * 4, rel=1e-9)
    assert not any(g["warning"] for g in sched["gears"])
    assert "Gain schedule (speed, 4 gears" in r.output and "gears 14" not in r.output
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                                  "--gears", "1,14", "--wheel-speed", "0.5",
                                  "--out", str(tmp_path / "low.yaml")])
    low = yaml.safe_load((tmp_path / "low_schedule.yaml").read_text())
    assert all(g["warning"] for g in low["gears"])           # 30 rad/s: below idle
    assert "outside the engine's speed range in gears 1, 14" in r.output
    for bad, code in ((["--gears", "0-3"], 2), (["--gears", "3-1"], 2),
                      (["--sensor-lag", "-1"], 2), (["--ts", "0"], 2),
                      (["--verify-on", str(tmp_path / "none.yaml")], 1)):
        o = tmp_path / "bad.yaml"
        r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                                      "--out", str(o), *bad])
        assert r.exit_code == code, (bad, r.output)
        assert "Traceback" not in r.output and not o.exists()
    r = CliRunner().invoke(main, ["synth", "speed", EXAMPLE, "--no-sim", "--no-plots",
                                  "--out", str(tmp_path / "x.yaml"), "--verify-on", EXAMPLE,
                                  "--export-c", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c" / "drvid_speed.c").is_file()
    assert os.path.getsize(tmp_path / "c" / "drvid_speed.h") > 0
