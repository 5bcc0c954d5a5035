"""Simulation: fixed-step RK4 against CVODES, Euler's order, input handling."""

from __future__ import annotations

import numpy as np
import pytest

from driveline_id.errors import ModelError
from driveline_id.models import build_model
from driveline_id.simulate import discrete_step, simulate, stable_substeps, step_matrix

#: torque steps with 0.2-0.3 s ramps, kinks on every grid used below [s], [Nm]
_T = [0.0, 1.0, 1.3, 4.0, 4.2, 7.0, 7.3, 10.0]
_U = [150.0, 150.0, 450.0, 450.0, 0.0, 0.0, 300.0, 300.0]


def torque(t):
    return np.interp(t, _T, _U)


def _setup(name: str):
    m = build_model(name, gear=1)
    v = dict(m.default_values(), l=3000.0)
    x0, _ = m.stationary_point(v, 2.0)
    return m, v, x0


#: (model, relative tolerance on the states, on the measured speeds) of RK4 at 100 Hz
#: against CVODES (rtol = atol = 1e-10); the states' scale is their largest magnitude.
#: The backlash's dead zone corners (smoothed over 2e-4 rad) need the looser one.
RK4_CASES = [
    ("model1", 1e-6, 1e-6),
    ("model2", 1e-3, 1e-5),
    ("model3", 1e-3, 1e-5),
    ("model1+transmission_sensor_lag+quadratic_air_drag", 1e-6, 1e-6),
    ("model2+propeller_shaft_flexibility", 1e-3, 1e-5),
    ("model1+drive_shaft_backlash", 1e-2, 1e-3),
]


@pytest.mark.parametrize("name, tol_x, tol_y", RK4_CASES)
def test_rk4_100hz_agrees_with_cvodes(name, tol_x, tol_y):
    m, v, x0 = _setup(name)
    t = np.arange(0.0, 10.0 + 1e-9, 0.01)
    u = torque(t)
    rk = simulate(m, v, t, u, x0, method="rk4")
    cv = simulate(m, v, t, u, x0, method="cvodes")
    scale_x = np.max(np.abs(cv.x), axis=0)
    scale_y = np.max(np.abs(cv.y), axis=0)
    assert np.all(np.max(np.abs(rk.x - cv.x), axis=0) <= tol_x * scale_x)
    assert np.all(np.max(np.abs(rk.y - cv.y), axis=0) <= tol_y * scale_y)
    # the drive is not trivial: the speeds move by more than 10 %
    assert np.ptp(cv.y[:, 0]) > 0.1 * scale_y[0]


def test_euler_error_is_first_order():
    """Halving h halves the global error of Euler (3.1): ratio within 1.6-2.4."""
    m, v, x0 = _setup("model1")
    t_ref = np.arange(0.0, 5.0 + 1e-9, 0.01)
    ref = simulate(m, v, t_ref, torque(t_ref), x0, method="cvodes")
    errors = []
    for h in (0.01, 0.005, 0.0025):
        t = np.arange(0.0, 5.0 + 1e-9, h)
        tr = simulate(m, v, t, torque(t), x0, method="euler", substeps=1)
        idx = np.searchsorted(t, t_ref - 1e-9)
        np.testing.assert_allclose(t[idx], t_ref, atol=1e-9)
        errors.append(np.max(np.abs(tr.x[idx] - ref.x), axis=0))
    errors = np.array(errors)
    for k in range(len(errors) - 1):
        ratio = errors[k] / errors[k + 1]
        assert np.all((ratio > 1.6) & (ratio < 2.4)), ratio


def test_rk4_error_is_fourth_order():
    m, v, x0 = _setup("model1")
    t_ref = np.arange(0.0, 5.0 + 1e-9, 0.1)
    ref = simulate(m, v, t_ref, torque(t_ref), x0, method="cvodes")
    errs = []
    for h in (0.1, 0.05):
        t = np.arange(0.0, 5.0 + 1e-9, h)
        tr = simulate(m, v, t, torque(t), x0, method="rk4", substeps=1)
        idx = np.searchsorted(t, t_ref - 1e-9)
        errs.append(np.max(np.abs(tr.x[idx, 1] - ref.x[:, 1])))
    assert 10.0 < errs[0] / errs[1] < 24.0


def test_stationary_start_stays_stationary():
    for name in ("model1", "model2", "model3", "model1+transmission_sensor_lag"):
        m, v, x0 = _setup(name)
        _, u0 = m.stationary_point(v, 2.0)
        t = np.arange(0.0, 2.0 + 1e-9, 0.01)
        tr = simulate(m, v, t, np.full(len(t), u0), x0)
        np.testing.assert_allclose(tr.x, np.tile(x0, (len(t), 1)), rtol=1e-9, atol=1e-10)


def test_substeps_keep_stiff_models_stable():
    m, v, x0 = _setup("model3")
    p = m.parameter_vector(v)
    n = stable_substeps(m, p, 0.05, "rk4", x0)
    assert n > 1
    t = np.arange(0.0, 3.0 + 1e-9, 0.05)
    tr = simulate(m, v, t, torque(t), x0, method="rk4")
    assert np.all(np.isfinite(tr.x)) and np.max(np.abs(tr.x[:, 2])) < 500.0


def test_discrete_step_matches_simulate():
    m, v, x0 = _setup("model1")
    p = m.parameter_vector(v)
    F = discrete_step(m, "rk4", 0.01, 1)
    x1 = np.asarray(F(x0, 100.0, 200.0, p)).ravel()
    tr = simulate(m, v, np.array([0.0, 0.01]), np.array([100.0, 200.0]), x0, "rk4", substeps=1)
    np.testing.assert_allclose(tr.x[1], x1, rtol=1e-14)


@pytest.mark.parametrize("method, substeps", [("rk4", 1), ("rk4", 5), ("euler", 3)])
def test_the_step_matrix_of_an_affine_model_is_its_step(method, substeps):
    """Phi(p) [x; u0; u1; 1] is the discrete step itself, sub-steps included."""
    m, v, x0 = _setup("model2+transmission_sensor_lag+propeller_shaft_flexibility")
    F = discrete_step(m, method, 0.01, substeps)
    phi = step_matrix(F)
    assert phi is not None
    rng = np.random.default_rng(7)
    for _ in range(3):
        p = m.parameter_vector(v) * rng.uniform(0.5, 1.5, len(m.param_names))
        x = x0 * rng.uniform(0.5, 1.5, x0.size) + rng.normal(0.0, 1.0, x0.size)
        u0, u1 = rng.uniform(-500.0, 500.0, 2)
        want = np.asarray(F(x, u0, u1, p)).ravel()
        got = np.asarray(phi(p)).dot(np.r_[x, u0, u1, 1.0])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


@pytest.mark.parametrize("name", ["model1+drive_shaft_backlash", "model3",
                                  "model1+quadratic_air_drag"])
def test_a_nonlinear_model_has_no_step_matrix(name):
    m = build_model(name, gear=1)
    assert step_matrix(discrete_step(m, "rk4", 0.01, 2)) is None


def test_outputs_are_the_measured_speeds():
    m, v, x0 = _setup("model1+transmission_sensor_lag")
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    tr = simulate(m, v, t, torque(t), x0)
    assert tr.state_names == m.state_names
    np.testing.assert_allclose(tr.y[:, 0], tr.x[:, 1])
    np.testing.assert_allclose(tr.y[:, 1], tr.x[:, 3])         # filtered transmission speed
    np.testing.assert_allclose(tr.y[:, 2], tr.x[:, 2])


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "midpoint"}, "unknown simulation method"),
])
def test_bad_method(kwargs, match):
    m, v, x0 = _setup("model1")
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(ModelError, match=match):
        simulate(m, v, t, torque(t), x0, **kwargs)


def test_bad_inputs():
    m, v, x0 = _setup("model1")
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(ModelError, match="samples"):
        simulate(m, v, t, torque(t)[:-1], x0)
    with pytest.raises(ModelError, match="uniform"):
        tt = np.concatenate((t, [1.5]))
        simulate(m, v, tt, torque(tt), x0, method="rk4")
    with pytest.raises(ModelError, match="no parameter"):
        simulate(m, dict(v, alpha=0.1), t, torque(t), x0)


def test_cvodes_accepts_a_non_uniform_grid():
    m, v, x0 = _setup("model1")
    rng = np.random.default_rng(0)
    t = np.concatenate(([0.0], np.cumsum(rng.uniform(0.05, 0.11, 40))))
    tr = simulate(m, v, t, torque(t), x0, method="cvodes")
    t_fine = np.arange(0.0, t[-1] + 1e-9, 0.001)
    fine = simulate(m, v, t_fine, torque(t_fine), x0, method="rk4")
    # compare where both grids have points (the input is linear between the coarse points
    # only approximately, so the agreement is limited by the input, not the integrator)
    w = np.interp(t, t_fine, fine.x[:, 2])
    assert np.max(np.abs(tr.x[:, 2] - w)) < 5e-3
