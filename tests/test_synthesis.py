"""Synthesis against the thesis's printed numbers (chapters 5-6), with the gear-1
example parameter set (configs/thesis_example.params.yaml)."""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest

from driveline_id.models import build_model
from driveline_id.synthesis import gearshift as gs
from driveline_id.synthesis import lqg
from driveline_id.synthesis import speed as sp
from driveline_id.synthesis.closedloop import (
    GearError,
    Inputs,
    model1_plant,
    model3_plant,
    params_for_gear,
    reduce_to_model1,
    simulate,
    transmission_split,
    transmission_torque_matrices,
)

LIMITS = (-300.0, 2300.0)


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


@pytest.fixture(scope="module")
def pf(example_pf):
    """The example set (the shared ``dm`` is its design model)."""
    return example_pf


@pytest.fixture(scope="module")
def split(dm):
    return transmission_split("model1", dm.values, dm.i_t)


@pytest.fixture(scope="module")
def speed_engine(dm):
    return sp.design_speed(dm)


@pytest.fixture(scope="module")
def speed_wheel(dm):
    return sp.design_speed(dm, sensor="wheel")


@pytest.fixture(scope="module")
def shift_engine(dm, split):
    return gs.design_gearshift(dm, split)


@pytest.fixture(scope="module")
def shift_wheel(dm, split):
    return gs.design_gearshift(dm, split, sensor="wheel")


# --- the example file and the design model ----------------------------------------------

def test_example_file_ratio(pf):
    assert pf.model == "model1" and pf.effects == [] and pf.gear == 1
    assert pf.ratios["i_t"] * pf.ratios["i_f"] == pytest.approx(59.467, abs=5e-4)
    assert set(pf.values) == {"J1", "J2", "k", "c", "b1", "b2", "l"}


def test_design_matrices_are_4_3(dm):
    """A, B, H of the model library against (4.3)-(4.4) entry by entry."""
    v = dm.values
    J1, J2, k, c, b1, b2, i = v["J1"], v["J2"], v["k"], v["c"], v["b1"], v["b2"], dm.i
    A = np.array([[0, 1 / i, -1],
                  [-k / (i * J1), -(b1 + c / i**2) / J1, c / (i * J1)],
                  [k / J2, c / (i * J2), -(c + b2) / J2]])
    np.testing.assert_allclose(dm.A, A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(dm.B.ravel(), [0, 1 / J1, 0], rtol=1e-12)
    np.testing.assert_allclose(dm.H.ravel(), [0, 0, -1 / J2], rtol=1e-12)
    np.testing.assert_allclose(dm.C_m.ravel(), [0, 1, 0])
    np.testing.assert_allclose(dm.M_w.ravel(), [0, 0, 1])


def _printed(model: float, printed: float, half_ulp: float) -> bool:
    return abs(model - printed) <= half_ulp * 1.0001


@pytest.mark.parametrize("w, x0p, u0p, ulps", [
    (2.0, (0.0482, 119.0, 2.00), 109.0, (5e-5, 0.5, 5e-3, 0.5)),     # (5.54)
    (3.0, (0.0511, 178.0, 3.00), 138.0, (5e-5, 0.5, 5e-3, 0.5)),     # (6.35)
])
def test_stationary_points(dm, pf, w, x0p, u0p, ulps):
    x0, u0 = dm.stationary.point(w, 3000.0)
    for a, b, h in zip(x0, x0p, ulps[:3], strict=True):
        assert _printed(a, b, h), (a, b)
    assert _printed(u0, u0p, ulps[3]), u0
    # (5.3)-(5.4) in closed form, and the model library's own stationary point
    v, i = dm.values, dm.i
    assert dm.stationary.lambda_x == pytest.approx((v["b1"] * i**2 + v["b2"]) / i, rel=1e-12)
    assert dm.stationary.lambda_l == pytest.approx(1 / i, rel=1e-12)
    np.testing.assert_allclose(dm.stationary.delta_x, [v["b2"] / v["k"], i, 1], rtol=1e-12)
    np.testing.assert_allclose(dm.stationary.delta_l, [1 / v["k"], 0, 0], rtol=1e-12, atol=1e-18)
    m = build_model("model1", i_t=pf.ratios["i_t"], i_f=pf.ratios["i_f"])
    xs, us = m.stationary_point({**v, "l": 3000.0}, w, 3000.0)
    np.testing.assert_allclose(xs, x0, rtol=1e-9)
    assert us == pytest.approx(u0, rel=1e-9)


def test_open_loop_zeros_of_G_um(speed_engine):
    z = speed_engine.zeros_um
    assert z.size == 2
    assert np.min(np.abs(z - complex(-0.5187, 3.0753))) < 1e-4
    assert speed_engine.zeros_uw.size == 1


# --- LQ core --------------------------------------------------------------------------------

def test_lq_cross_solves_riccati():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4)) - 2 * np.eye(4)
    B = rng.normal(size=(4, 1))
    G = rng.normal(size=(1, 4))
    Q = G.T @ G + 0.1 * np.eye(4)
    N = 0.05 * rng.normal(size=(4, 1))
    R = 2.0
    K, P = lqg.lq_cross(A, B, Q, R, N)
    res = A.T @ P + P @ A - (P @ B + N) @ (P @ B + N).T / R + Q
    assert np.max(np.abs(res)) < 1e-9 * max(1.0, np.max(np.abs(P)))
    np.testing.assert_allclose(K, (B.T @ P + N.T) / R)
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)


def test_scalar_lq():
    K, _ = lqg.lq_cross(np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), 1.0,
                        np.zeros((1, 1)))
    assert K[0, 0] == pytest.approx(1.0)


# --- speed controller (5.25), margins (5.32)-(5.33) ---------------------------------------

def test_speed_gains_5_25(dm, speed_engine):
    g = speed_engine.gains
    for a, b in zip(g.Kx, (7620.0, 34.7, 2360.0), strict=True):
        assert rel(a, b) < 5e-3, (a, b)
    assert rel(g.Kr, 4470.0) < 5e-3
    assert rel(g.Kl, 0.125) < 5e-3
    # implied values of the example set (alpha = 1e-4)
    assert rel(g.K0, 0.115098) < 1e-4
    assert rel(g.Kx[0], 7624.68) < 1e-4
    # the printed K0 = 0.230 matches alpha = 2e-4
    g2 = sp.speed_gains(dm, alpha=2e-4)
    assert rel(g2.K0, 0.230) < 5e-3
    # (5.24): K0 + Kr = lambda_x + Kx . delta_x, any parameters
    assert g.K0 + g.Kr == pytest.approx(dm.stationary.lambda_x + g.Kx @ dm.stationary.delta_x,
                                        rel=1e-9)


def test_speed_margins_5_32_5_33(speed_engine, speed_wheel):
    m = speed_engine.margins
    assert rel(m.phase_margin_deg, 60.5) < 0.01
    assert math.isinf(m.gain_margin)
    m = speed_wheel.margins
    assert rel(m.phase_margin_deg, 59.9) < 0.01
    assert rel(m.gain_margin, 35.0) < 0.02
    # full-state LQ loop (5.38)
    assert math.isinf(speed_engine.state_feedback_margins.gain_margin)
    assert speed_engine.state_feedback_margins.phase_margin_deg > 60.0


def test_margins_agree_with_frequency_sweep(speed_wheel):
    L = speed_wheel.loop
    w = np.logspace(-1, 4, 200001)
    resp = np.asarray(control.frequency_response(L, w).complex).ravel()
    k = int(np.argmin(np.abs(np.abs(resp) - 1.0)))
    pm = 180.0 + np.angle(resp[k], deg=True)
    assert pm == pytest.approx(speed_wheel.margins.phase_margin_deg, abs=0.05)


def test_engine_sensor_poles_include_G_um_zeros(speed_engine, speed_wheel):
    """Section 5.4.1: with engine-speed feedback -0.5187 +- 3.0753i become closed-loop poles."""
    target = complex(-0.5187, 3.0753)
    p = speed_engine.closed_loop_poles
    k = int(np.argmin(np.abs(p - target)))
    assert abs(p[k] - target) / abs(target) < 0.01
    assert abs(p[k].real - target.real) / abs(target.real) < 0.01
    assert np.any(np.abs(p - target.conjugate()) / abs(target) < 0.01)
    # not with the wheel sensor
    assert np.min(np.abs(speed_wheel.closed_loop_poles - target)) > 0.5
    assert np.all(p.real < 0)


def test_dynamic_output_ratio_5_44(dm):
    G = sp.dynamic_output_ratio(dm)
    v, i = dm.values, dm.i
    for w in (0.0, 0.5, 3.0, 20.0):
        s = 1j * w
        ref = (v["c"] * s + v["k"]) / (i * (v["J2"] * s**2 + (v["c"] + v["b2"]) * s + v["k"]))
        assert complex(G(s)) == pytest.approx(ref, rel=1e-8)
    assert sp.output_ratio_figures(dm)["static_gain_times_i"] == pytest.approx(1.0)


# --- gear-shift controller (6.8), (6.39), (6.50), (6.54)-(6.55) --------------------------

def test_transmission_torque_6_8(dm, split, shift_engine):
    assert split.J_in == pytest.approx(4.08174, rel=1e-5)       # (6.19)
    assert split.b_t1 == pytest.approx(0.432683, rel=1e-5)      # (6.20)
    zo = shift_engine.torque
    np.testing.assert_allclose(zo.M.ravel(), [1183.52, 2.06564, -122.837], rtol=2e-5)
    assert zo.D == pytest.approx(1 / (1 + dm.i_t**2), rel=1e-9)
    # (6.8) in closed form
    v, i, J = dm.values, dm.i, split.J_in
    M = [J * v["k"] / (v["J1"] * i), J / v["J1"] * (v["b1"] + v["c"] / i**2) - split.b_t1,
         -J * v["c"] / (v["J1"] * i)]
    np.testing.assert_allclose(zo.M.ravel(), M, rtol=1e-10)
    # the plant's torque expression (used in simulation) is the same linear map
    p1 = model1_plant("model1", dm.values, dm, None)
    Mz, Dz, Hz = transmission_torque_matrices(p1)
    np.testing.assert_allclose(Mz.ravel(), zo.M.ravel(), rtol=1e-10)
    assert Dz == pytest.approx(zo.D, rel=1e-10)
    assert Hz == 0.0


def test_shift_condition_6_39(shift_engine):
    c = shift_engine.condition
    assert c.mu_x == pytest.approx(18.8197, rel=1e-4)
    assert c.mu_l == pytest.approx(-0.033176, rel=1e-4)


def test_shift_gains_6_50(shift_engine):
    g = shift_engine.gains
    for a, b in zip(g.Kx, (4212.3, 20.7, -1252.1), strict=True):
        assert rel(a, b) < 5e-3, (a, b)
    assert rel(g.K0, 2.37e-4) < 5e-3
    assert rel(g.Kl, -0.0327) < 5e-3
    assert rel(g.Kc4, 5.13176) < 1e-4 and rel(g.Kc5, 0.457683) < 1e-4


def test_shift_margins_6_54_6_55(shift_engine, shift_wheel):
    m = shift_engine.margins
    assert rel(m.phase_margin_deg, 77.3) < 0.01
    assert rel(m.gain_margin, 2.82) < 0.02
    assert m.gm_frequency == 0.0
    m = shift_wheel.margins
    assert rel(m.phase_margin_deg, 74.3) < 0.01
    assert rel(m.gain_margin, 2.84) < 0.02
    assert m.gm_frequency == 0.0


# --- model 2/3 -------------------------------------------------------------------------

def test_transmission_torque_model2_6_25(vehicle):
    m = build_model("model2", gear=1, vehicle=vehicle)
    v = m.default_values()
    v["l"] = 0.0
    from driveline_id.synthesis.closedloop import Plant
    sp_ = transmission_split("model2", v, m.i_t)
    assert sp_.J_in == pytest.approx(v["J2"] / (1 + m.i_t**2))
    p = Plant(m, v, "model2", sp_)
    Mz, Dz, _ = transmission_torque_matrices(p)
    it, i_f, J2, Jt1, bt1 = m.i_t, m.i_f, v["J2"], sp_.J_in, sp_.b_t1
    kc, cc, kd, cd, b2 = v["k_c"], v["c_c"], v["k_d"], v["c_d"], v["b2"]
    f = Jt1 * it**2 / J2
    M = [kc * (1 - f), Jt1 * it * kd / (J2 * i_f), cc * (1 - f),
         f * (it**2 * cc + b2 + cd / i_f**2) / it - cc * it - bt1 * it,
         -Jt1 * it * cd / (J2 * i_f)]
    # (6.25) prints the fourth entry as (J_t1 i_t^2/J2)(...) - c_c i_t - b_t1 i_t; the exact
    # elimination of theta_t'' gives J_t1 i_t/J2 (...), i.e. the printed one divided by i_t
    np.testing.assert_allclose(Mz.ravel(), M, rtol=1e-9)
    assert Dz == pytest.approx(0.0, abs=1e-12)


def test_model3_plant_matches_design_when_stationary(dm, vehicle):
    p3 = model3_plant("model1", dm.values, dm, vehicle)
    assert p3 is not None and p3.model.base == "model3"
    x3, u3 = p3.stationary_point(2.0, 3000.0)
    x1, u1 = dm.stationary.point(2.0, 3000.0)
    assert u3 == pytest.approx(u1, rel=1e-9)
    assert x3[p3.index("theta_m_dot")] == pytest.approx(x1[1], rel=1e-12)
    # same drive-shaft torsion; Model 1's x1 = theta_m/i - theta_w also holds the clutch angle
    assert x3[p3.index("drive_shaft_torsion")] == pytest.approx(x1[0], rel=1e-9)
    T = p3.to_design(dm)
    xd = T @ x3
    assert xd[0] == pytest.approx(x1[0] + x3[p3.index("clutch_torsion")] / dm.i, rel=1e-9)
    np.testing.assert_allclose(xd[1:], x1[1:], rtol=1e-9)
    # u0 = 109 Nm puts the clutch in the stiff stage (section 5.5)
    assert x3[p3.index("clutch_torsion")] > p3.values["theta_c1"]


def test_reduce_model2_to_model1():
    v2 = {"J1": 3.6, "J2": 134.0, "J3": 7262.8, "k_c": 15000.0, "c_c": 30.0, "k_d": 70642.0,
          "c_d": 7331.9, "b2": 117.0, "b3": 202.62}
    v1 = reduce_to_model1("model2", v2, 16.41, 3.6238)
    assert v1["J1"] == pytest.approx(3.6 + 134.0 / 16.41**2)
    assert v1["b1"] == pytest.approx(117.0 / 16.41**2)
    assert (v1["J2"], v1["k"], v1["c"], v1["b2"]) == (7262.8, 70642.0, 7331.9, 202.62)


def test_gear_must_match(pf, vehicle):
    with pytest.raises(GearError, match="gear 1, not gear 3"):
        params_for_gear(pf, 3, vehicle)
    g, values, i_t, _ = params_for_gear(pf, None, vehicle)
    assert g == 1 and i_t == 16.41 and values["J1"] == 4.0969
    # with a physical section another gear comes from the physical set
    pf2 = replace(pf, physical={"J_m": 3.6})
    g, values, i_t, i_f = params_for_gear(pf2, 7, vehicle)
    assert g == 7 and i_t == vehicle.transmission_ratio(7) and i_f == 3.6238
    assert values["J2"] == pytest.approx(vehicle.physical["J_w"] + 24000 * 0.52**2)


# --- observer with load estimator (5.48)-(5.53) ------------------------------------------

@pytest.mark.parametrize("sensor", ["engine", "wheel"])
def test_load_estimator_tracks_load_step(dm, sensor):
    d = sp.design_speed(dm, sensor=sensor, beta_l=1.0, load_estimator=True)
    assert d.observer.n == 4 and np.all(d.observer.poles.real < 0)
    # the 3-state loop (and its margins) is unchanged by the estimator
    assert d.margins == sp.design_speed(dm, sensor=sensor).margins
    p1 = model1_plant("model1", dm.values, dm, None)
    dt = 2e-3
    t = np.arange(0.0, 8.0, dt)
    load = np.where(t >= 1.0, 3500.0, 3000.0)
    ff = d.feedforward(np.full(t.size, 2.0), 3000.0)
    x0, _ = p1.stationary_point(2.0, 3000.0)
    tr = simulate(p1, d.observer, d.law(), dm, Inputs(ff, np.ones(t.size), load,
                                                      np.zeros(t.size)),
                  dt, l_obs=3000.0, limits=LIMITS, guess=(x0, np.r_[x0, 3000.0]))
    assert tr.x_hat[0, 3] == pytest.approx(3000.0, rel=1e-9)
    assert tr.x_hat[-1, 3] == pytest.approx(3500.0, abs=15.0)
    # beta_l = 1 with the estimated load: back to the reference
    assert tr.wheel_speed[-1] == pytest.approx(2.0, abs=2e-3)


# --- simulations: figures 5.4 and 6.5/6.6 -------------------------------------------------

@pytest.fixture(scope="module")
def speed_runs(dm, speed_engine, speed_wheel, vehicle):
    p1 = model1_plant("model1", dm.values, dm, vehicle)
    p3 = model3_plant("model1", dm.values, dm, vehicle)
    return sp.example_5_1(speed_engine, p1, p3, LIMITS, other_sensor=speed_wheel)


def test_lqg_beats_rqv_kp25(speed_runs):
    """Figure 5.4: LQG has less overshoot and wheel-speed oscillation than RQV, K_p = 25."""
    r = speed_runs["model1"]
    lqg_f, rqv = r["lqg"].figures, r["rqv_kp25"].figures
    assert lqg_f["overshoot_percent"] < 0.5 * rqv["overshoot_percent"]
    assert lqg_f["oscillation_amplitude_rad_s"] < 0.5 * rqv["oscillation_amplitude_rad_s"]
    assert lqg_f["rise_time_s"] < rqv["rise_time_s"]
    assert abs(lqg_f["stationary_error_rad_s"]) < 1e-3
    # figure 5.1: more gain, more overshoot and oscillation
    ov = [r[f"rqv_kp{k}"].figures["overshoot_percent"] for k in (8, 25, 85)]
    osc = [r[f"rqv_kp{k}"].figures["oscillation_amplitude_rad_s"] for k in (8, 25, 85)]
    assert ov == sorted(ov) and osc == sorted(osc)
    # saturation respected
    for run in r.values():
        assert np.all(run.trajectory.u >= LIMITS[0] - 1e-9)
        assert np.all(run.trajectory.u <= LIMITS[1] + 1e-9)


def test_rqv_feel_beta(speed_runs):
    """Figure 5.5: beta_l sets a stationary error like RQV's; beta_l = 1 removes it."""
    r = speed_runs["model1"]
    e = [r[f"lqg_beta{b}"].figures["stationary_error_rad_s"] for b in ("0", "0.5", "1")]
    assert e[0] > e[1] > abs(e[2]) and abs(e[2]) < 1e-3
    rqv_e = r["rqv_kp25_load_unknown"].figures["stationary_error_rad_s"]
    assert rqv_e > 0.01 and e[1] > 0.5 * rqv_e and e[2] < rqv_e


def test_model3_runs(speed_runs):
    """Figures 5.11-5.13: the Model 1 design works on Model 3, the clutch stays in its stiff
    stage, and the wheel sensor attenuates the load impulse better."""
    r = speed_runs["model3"]
    eng, wh = r["lqg_engine"].figures, r["lqg_wheel"].figures
    assert eng["overshoot_percent"] < 20 and wh["overshoot_percent"] < 20
    assert eng["min_clutch_angle_rad"] > 0.04
    assert wh["impulse_peak_deviation_rad_s"] < eng["impulse_peak_deviation_rad_s"]


@pytest.fixture(scope="module")
def shift_runs(dm, shift_engine, shift_wheel, vehicle):
    p1 = model1_plant("model1", dm.values, dm, vehicle)
    return gs.example_6_1(shift_engine, p1, None, LIMITS, other_sensor=shift_wheel)


@pytest.mark.parametrize("case", gs.CASES)
def test_shift_controller_beats_undamped(shift_runs, case):
    """Figures 6.5 vs 6.6: the LQG reaches |z| < threshold sooner than (6.39)."""
    r = shift_runs["model1"]
    for th in (50.0, 10.0):
        lq = gs.shift_figures(r[f"lqg_{case}"].trajectory, 2.0, th)
        ud = gs.shift_figures(r[f"undamped_{case}"].trajectory, 2.0, th)
        assert lq["shift_time_s"] < ud["shift_time_s"], (th, lq, ud)
    lq = gs.shift_figures(r[f"lqg_{case}"].trajectory, 2.0, 10.0)
    ud = gs.shift_figures(r[f"undamped_{case}"].trajectory, 2.0, 10.0)
    assert lq["shift_time_s"] < 0.5 * ud["shift_time_s"]
    assert lq["speed_lost_rad_s"] < ud["speed_lost_rad_s"]


def test_unconstrained_damping_6_34(shift_runs):
    f = shift_runs["model1"]["unconstrained_plain"].figures
    assert f["shift_time_s"] == 0.0 and f["max_abs_z_after_command_Nm"] < 1e-6
    assert f["min_torque_Nm"] < -1000.0      # unrealisable (section 6.3.1)


def test_shift_figures_definition():
    from driveline_id.synthesis.closedloop import Trajectory
    t = np.arange(0, 5, 0.01)
    z = np.where(t < 2.5, 100.0, 10.0)
    z[t > 3.5] = 0.0
    x = np.zeros((t.size, 3))
    x[:, 2] = 3.0 - 0.1 * t
    tr = Trajectory("x", "model1", t, x, x, np.zeros(t.size), np.zeros(t.size),
                    np.zeros((t.size, 3)), z, np.zeros(t.size),
                    ["drive_shaft_torsion", "theta_m_dot", "theta_w_dot"])
    f = gs.shift_figures(tr, 2.0, 50.0)
    assert f["shift_time_s"] == pytest.approx(0.5, abs=0.011)
    assert f["speed_lost_rad_s"] == pytest.approx(0.05, abs=2e-3)
    assert gs.shift_figures(tr, 2.0, 5.0)["shift_time_s"] == pytest.approx(1.5, abs=0.011)
    z[-1] = 100.0
    assert math.isinf(gs.shift_figures(tr, 2.0, 50.0)["shift_time_s"])


def test_step_figures_definition():
    assert sp.oscillation_amplitude(np.linspace(0, 1, 50)) == 0.0
    t = np.linspace(0, 10, 2001)
    w = 1.0 - np.exp(-t) * np.cos(3 * t)
    assert sp.oscillation_amplitude(w) > 0.2
