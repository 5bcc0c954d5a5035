"""The composed models against the thesis's hand-written equations.

Model 1 and Model 2 matrices against (4.3)-(4.5) and (4.6)-(4.8) entry by entry
(with the two misprints of (4.7)/(4.8) corrected: the load acts on the last
state with -1/J3, and the second "J_2" of (4.8) is J_3); the stationary points
(5.54) and (6.35), the zeros of G_um and the dynamic output ratio (5.44) with
the thesis example parameter set; Model 3 against Model 2; zero backlash; names.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import BadCoefficients, ss2zpk

from driveline_id.errors import ModelError
from driveline_id.models import EFFECTS, PRESETS, build_model, parse_model_name
from driveline_id.simulate import simulate
from driveline_id.vehicle import load_vehicle

# Thesis example parameter set (gear 1 Model 1), configs/thesis_example.params.yaml
EXAMPLE = {"J1": 4.0969, "J2": 7262.8, "k": 70642.0, "c": 7331.9, "b1": 0.43429,
           "b2": 202.62}
I_T, I_F = 16.41, 3.6238


def model1_matrices(p: dict, i: float):
    """(4.3)-(4.4) as printed."""
    J1, J2, k, c, b1, b2 = (p[n] for n in ("J1", "J2", "k", "c", "b1", "b2"))
    A = np.array([
        [0.0, 1 / i, -1.0],
        [-k / (i * J1), -(b1 + c / i**2) / J1, c / (i * J1)],
        [k / J2, c / (i * J2), -(c + b2) / J2],
    ])
    B = np.array([[0.0], [1 / J1], [0.0]])
    H = np.array([[0.0], [0.0], [-1 / J2]])
    return A, B, H


def model2_matrices(p: dict, i_t: float, i_f: float):
    """(4.7)-(4.8) with H on the last state (-1/J3) and J3 for the wheel inertia."""
    J1, J2, J3 = p["J1"], p["J2"], p["J3"]
    kc, cc, kd, cd, b2, b3 = (p[n] for n in ("k_c", "c_c", "k_d", "c_d", "b2", "b3"))
    A = np.array([
        [0, 0, 1, -i_t, 0],
        [0, 0, 0, 1 / i_f, -1],
        [-kc / J1, 0, -cc / J1, cc * i_t / J1, 0],
        [kc * i_t / J2, -kd / (i_f * J2), cc * i_t / J2,
         -(cc * i_t**2 + b2 + cd / i_f**2) / J2, cd / (i_f * J2)],
        [0, kd / J3, 0, cd / (i_f * J3), -(b3 + cd) / J3],
    ], dtype=float)
    B = np.array([[0], [0], [1 / J1], [0], [0]], dtype=float)
    H = np.array([[0], [0], [0], [0], [-1 / J3]], dtype=float)
    return A, B, H


@pytest.fixture(scope="module")
def m1():
    return build_model("model1", gear=1, i_t=I_T, i_f=I_F)


@pytest.fixture(scope="module")
def m2():
    return build_model("model2", gear=1, i_t=I_T, i_f=I_F)


# --- Model 1 (4.3)-(4.5) ---------------------------------------------------------------
def test_model1_states_and_parameters(m1):
    assert m1.state_names == ["drive_shaft_torsion", "theta_m_dot", "theta_w_dot"]
    assert m1.param_names == ["J1", "J2", "k", "c", "b1", "b2", "l"]


def test_model1_matrices_thesis_example(m1):
    A, B, H, C = m1.linearise(dict(EXAMPLE, l=3000.0))
    A0, B0, H0 = model1_matrices(EXAMPLE, I_T * I_F)
    np.testing.assert_allclose(A, A0, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(B, B0, rtol=1e-13, atol=0)
    np.testing.assert_allclose(H, H0, rtol=1e-13, atol=0)
    # measured outputs: engine, transmission (= engine / i_t with a stiff clutch), wheel
    np.testing.assert_allclose(C, [[0, 1, 0], [0, 1 / I_T, 0], [0, 0, 1]], rtol=1e-15)


_pos = st.floats(min_value=1e-3, max_value=1e5, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(J1=_pos, J2=_pos, k=_pos, c=_pos, b1=_pos, b2=_pos,
       i_t=st.floats(0.5, 20.0), i_f=st.floats(1.0, 6.0))
def test_model1_matrices_random(J1, J2, k, c, b1, b2, i_t, i_f):
    m = build_model("model1", i_t=i_t, i_f=i_f)
    p = {"J1": J1, "J2": J2, "k": k, "c": c, "b1": b1, "b2": b2}
    A, B, H, _ = m.linearise(dict(p, l=1000.0))
    A0, B0, H0 = model1_matrices(p, i_t * i_f)
    np.testing.assert_allclose(A, A0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(B, B0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(H, H0, rtol=1e-12, atol=0)


# --- Model 2 (4.6)-(4.8) ---------------------------------------------------------------
def test_model2_states_and_parameters(m2):
    assert m2.state_names == ["clutch_torsion", "drive_shaft_torsion", "theta_m_dot",
                              "theta_t_dot", "theta_w_dot"]
    assert m2.param_names == ["J1", "J2", "J3", "k_c", "c_c", "k_d", "c_d", "b2", "b3", "l"]


def test_model2_matrices_vehicle_defaults(m2):
    p = m2.default_values()
    A, B, H, C = m2.linearise(p)
    A0, B0, H0 = model2_matrices(p, I_T, I_F)
    np.testing.assert_allclose(A, A0, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(B, B0, rtol=1e-13, atol=0)
    np.testing.assert_allclose(H, H0, rtol=1e-13, atol=0)
    np.testing.assert_allclose(C, [[0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]])


@settings(max_examples=40, deadline=None)
@given(vals=st.lists(_pos, min_size=9, max_size=9),
       i_t=st.floats(0.5, 20.0), i_f=st.floats(1.0, 6.0))
def test_model2_matrices_random(vals, i_t, i_f):
    m = build_model("model2", i_t=i_t, i_f=i_f)
    p = dict(zip(["J1", "J2", "J3", "k_c", "c_c", "k_d", "c_d", "b2", "b3"], vals, strict=True))
    A, B, H, _ = m.linearise(dict(p, l=1000.0))
    A0, B0, H0 = model2_matrices(p, i_t, i_f)
    np.testing.assert_allclose(A, A0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(B, B0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(H, H0, rtol=1e-12, atol=0)


# --- numbers printed in chapters 5 and 6 -------------------------------------------------
@pytest.mark.parametrize("w, x0_printed, u0_printed", [
    (2.0, (0.0482, 119, 2.00), 109),     # (5.54)
    (3.0, (0.0511, 178, 3.00), 138),     # (6.35)
])
def test_stationary_points(m1, w, x0_printed, u0_printed):
    x0, u0 = m1.stationary_point(EXAMPLE, w, 3000.0)
    assert round(x0[0], 4) == pytest.approx(x0_printed[0], abs=1e-12)
    assert round(x0[1]) == x0_printed[1]
    assert round(x0[2], 2) == pytest.approx(x0_printed[2], abs=1e-12)
    assert round(u0) == u0_printed
    # and it is stationary
    np.testing.assert_allclose(m1.rhs(x0, u0, m1.parameter_vector(dict(EXAMPLE, l=3000.0))),
                               0.0, atol=1e-9)


def test_zeros_of_G_um(m1):
    """Section 5.4.1: G_um (C_m = (0 1 0), (4.11)) has the zeros -0.5187 +- 3.0753i."""
    A, B, _, _ = m1.linearise(dict(EXAMPLE, l=3000.0))
    Cm = np.array([[0.0, 1.0, 0.0]])
    with warnings.catch_warnings():
        # ss2tf leaves a round-off leading coefficient in the numerator (relative degree 1)
        warnings.simplefilter("ignore", BadCoefficients)
        z, _, _ = ss2zpk(A, B, Cm, np.zeros((1, 1)))
    z = np.sort_complex(z[np.abs(z) < 1e6])
    assert len(z) == 2
    np.testing.assert_allclose(np.round(z.real, 4), [-0.5187, -0.5187], atol=1e-12)
    np.testing.assert_allclose(np.round(z.imag, 4), [-3.0753, 3.0753], atol=1e-12)
    control = pytest.importorskip("control")
    zc = np.sort_complex(np.asarray(control.ss(A, B, Cm, 0).zeros()))
    np.testing.assert_allclose(zc, z, rtol=1e-9)


def test_dynamic_output_ratio_5_44(m1):
    A, B, _, _ = m1.linearise(dict(EXAMPLE, l=3000.0))
    Cm, Cw = np.array([[0, 1, 0]]), np.array([[0, 0, 1]])   # (4.11), (4.12)
    J2, k, c, b2 = (EXAMPLE[n] for n in ("J2", "k", "c", "b2"))
    i = I_T * I_F
    for w in (0.01, 0.3, 1.0, 3.0, 3.7, 10.0, 60.0):
        s = 1j * w
        X = np.linalg.solve(s * np.eye(3) - A, B)
        ratio = (Cw @ X)[0, 0] / (Cm @ X)[0, 0]
        expected = (c * s + k) / (i * (J2 * s**2 + (c + b2) * s + k))
        assert ratio == pytest.approx(expected, rel=1e-10)
    assert abs((c * 0 + k) / (i * k) - 1 / i) < 1e-15       # G_w/m(0) = 1/i


# --- Model 3 against Model 2 ---------------------------------------------------------------
def _step_input(t):
    return 150.0 + 250.0 * ((t > 1.0) & (t < 3.5)) - 100.0 * (t > 6.0)


def test_model3_with_equal_stages_behaves_like_model2(m2):
    """k_c1 = k_c2 = k_c: the soft stage vanishes, only the smoothed end stop remains.

    Tolerance: the end stop (theta_c2 = 0.2 rad, smoothing 1e-3 rad) adds about
    3 Nm/rad to the 15000 Nm/rad clutch at the torsions reached here (< 0.03 rad),
    so speeds agree to 1e-4 relative and torsions to 1e-3 relative.
    """
    m3 = build_model("model3", gear=1, i_t=I_T, i_f=I_F)
    p2 = m2.default_values()
    p3 = m3.default_values()
    p3.update(k_c1=p2["k_c"], k_c2=p2["k_c"])
    for n in ("J1", "J2", "J3", "c_c", "k_d", "c_d", "b2", "b3", "l"):
        p3[n] = p2[n]
    x0, _ = m2.stationary_point(p2, 2.0, 3000.0)
    p2["l"] = p3["l"] = 3000.0
    t = np.arange(0, 8.0 + 1e-9, 0.01)
    u = _step_input(t)
    tr2 = simulate(m2, p2, t, u, x0)
    tr3 = simulate(m3, p3, t, u, x0)
    assert np.max(np.abs(tr2.x[:, 0])) < 0.03
    for k in (2, 3, 4):
        scale = np.max(np.abs(tr2.x[:, k]))
        assert np.max(np.abs(tr3.x[:, k] - tr2.x[:, k])) < 1e-4 * scale
    for k in (0, 1):
        scale = np.max(np.abs(tr2.x[:, k]))
        assert np.max(np.abs(tr3.x[:, k] - tr2.x[:, k])) < 1e-3 * scale


def test_model3_in_its_stiff_stage_linearises_to_model2(m2):
    """Linearised well inside theta_c1 < x1 < theta_c2 (clutch torque about 600 Nm),
    Model 3 has the matrices of Model 2 with k_c = k_c2 (smoothed knees: 1e-3)."""
    m3 = build_model("model3", gear=1, i_t=I_T, i_f=I_F)
    p3 = m3.default_values()
    x0, u0 = m3.stationary_point(p3, 2.0, 30000.0)
    assert p3["theta_c1"] + 0.02 < x0[0] < p3["theta_c2"] - 0.02
    A3, B3, H3, C3 = m3.linearise(dict(p3, l=30000.0), x0, u0)
    p2 = m2.default_values()
    for n in ("J1", "J2", "J3", "c_c", "k_d", "c_d", "b2", "b3"):
        p2[n] = p3[n]
    p2["k_c"] = p3["k_c2"]
    A2, B2, H2, C2 = m2.linearise(p2)
    np.testing.assert_allclose(A3, A2, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(B3, B2, rtol=1e-12)
    np.testing.assert_allclose(H3, H2, rtol=1e-12)
    np.testing.assert_allclose(C3, C2, rtol=1e-12)


def test_model3_soft_stage_is_softer(m2):
    m3 = build_model("model3", gear=1, i_t=I_T, i_f=I_F)
    p3 = m3.default_values()
    A3, *_ = m3.linearise(p3, np.zeros(5), 0.0)
    # at zero torsion the clutch stiffness is k_c1 (2.47); the smoothed knees (1e-3 rad
    # wide, 0.04 rad away) add about 0.5 %
    assert A3[2, 0] == pytest.approx(-p3["k_c1"] / p3["J1"], rel=1e-2)
    assert -A3[2, 0] * p3["J1"] < 0.01 * p3["k_c2"] + p3["k_c1"]


# --- backlash of width 0 --------------------------------------------------------------------
def test_zero_backlash_equals_model_without():
    """alpha_b = 0: the smooth dead zone reduces to the linear shaft (equal to rounding,
    a few units in the last place)."""
    m = build_model("model1", gear=1)
    mb = build_model("model1+drive_shaft_backlash", gear=1)
    v = m.default_values()
    vb = dict(v, alpha_b=0.0)
    p, pb = m.parameter_vector(v), mb.parameter_vector(vb)
    rng = np.random.default_rng(1)
    for _ in range(200):
        x = rng.normal(size=3) * [0.05, 100.0, 2.0]
        u = rng.normal() * 300.0
        np.testing.assert_allclose(mb.rhs(x, u, pb), m.rhs(x, u, p), rtol=1e-12, atol=1e-12)
    A, B, H, C = m.linearise(v)
    Ab, Bb, Hb, Cb = mb.linearise(vb, np.zeros(3), 0.0)
    np.testing.assert_allclose(Ab, A, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(Bb, B)
    np.testing.assert_array_equal(Hb, H)
    x0, u0 = m.stationary_point(v, 2.0)
    t = np.arange(0, 5.0 + 1e-9, 0.01)
    u = _step_input(t)
    tr, trb = simulate(m, p, t, u, x0), simulate(mb, pb, t, u, x0)
    np.testing.assert_allclose(trb.x, tr.x, rtol=1e-10, atol=1e-12)


def test_backlash_opens_a_dead_zone():
    mb = build_model("model1+drive_shaft_backlash", gear=1)
    v = dict(mb.default_values(), alpha_b=0.01)
    p = mb.parameter_vector(v)
    # inside the gap no spring torque reaches the wheel: dx3 only from friction and load
    x = np.array([0.005, 0.0, 0.0])
    dx = mb.rhs(x, 0.0, p)
    # the smoothed corners leak about k eps^2 / (4 d) at a distance d from the edge
    from driveline_id.models.components import BACKLASH_EPS
    leak = v["k"] * BACKLASH_EPS**2 / (4 * 0.005)
    assert abs(dx[2] * v["J2"] + v["l"]) < 1.5 * leak + 1e-9
    assert leak < 0.01 * v["l"]


# --- names ------------------------------------------------------------------------------
def test_unknown_model_lists_models():
    with pytest.raises(ModelError) as exc:
        build_model("model4", gear=1)
    msg = str(exc.value)
    assert "model4" in msg
    for name in PRESETS:
        assert name in msg


def test_unknown_effect_lists_effects():
    with pytest.raises(ModelError) as exc:
        build_model("model1+sensor_lag", gear=1)
    msg = str(exc.value)
    assert "sensor_lag" in msg
    for name in EFFECTS:
        assert name in msg


def test_effect_as_base_is_explained():
    with pytest.raises(ModelError, match="model1"):
        parse_model_name("transmission_sensor_lag")


def test_unknown_parameter_lists_parameters(m1):
    with pytest.raises(ModelError) as exc:
        m1.parameter_vector({"k_c": 1.0})
    assert "k_c" in str(exc.value) and "J1, J2, k, c, b1, b2, l" in str(exc.value)


def test_canonical_names():
    assert parse_model_name("model1+clutch_flexibility").canonical == "model2"
    assert parse_model_name("model2+clutch_nonlinearity").canonical == "model3"
    assert (parse_model_name("model1+drive_shaft_backlash+transmission_sensor_lag").canonical
            == "model1+transmission_sensor_lag+drive_shaft_backlash")


def test_a_model_is_built_once_per_name_ratios_and_vehicle():
    from dataclasses import replace

    veh = load_vehicle()
    m = build_model("model1+transmission_sensor_lag", gear=3, vehicle=veh)
    assert build_model("model1+transmission_sensor_lag", gear=3, vehicle=veh) is m
    # the same name spelt otherwise is the same model
    assert build_model("model1 + transmission_sensor_lag", gear=3, vehicle=veh) is m
    other_gear = build_model("model1+transmission_sensor_lag", gear=4, vehicle=veh)
    other_ratio = build_model("model1+transmission_sensor_lag", gear=3, vehicle=veh,
                              i_t=m.i_t * 1.01)
    lighter = replace(veh, physical={**veh.physical, "J_m": 0.5 * veh.physical["J_m"]})
    other_vehicle = build_model("model1+transmission_sensor_lag", gear=3, vehicle=lighter)
    assert len({id(x) for x in (m, other_gear, other_ratio, other_vehicle)}) == 4
    assert other_ratio.i_t == pytest.approx(1.01 * m.i_t)
    assert other_vehicle.vehicle is lighter
    j1 = {q.name: q.default for q in m.parameters}["J1"]
    assert {q.name: q.default for q in other_vehicle.parameters}["J1"] < j1
