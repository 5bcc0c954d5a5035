"""Accuracy of `drvid fit` on logs from the realistic synthetic truck (cog-wheel
sensors, non-equidistant logger, pedal steps between logging instants)."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from cli.main import main
from driveline_id.errors import SolverError
from driveline_id.estimate import FitOptions, fit
from driveline_id.params import read_params
from driveline_id.pipeline import Settings, dataset, prepare_logs, run_fit
from driveline_id.vehicle import load_vehicle

LAG = "model1+transmission_sensor_lag"


def _truth_values(truth):
    return {k: v["value"] for k, v in truth["parameters"].items()}


@pytest.fixture(scope="module")
def gear1(simulated_log):
    return simulated_log("g1", model=LAG, gear=1, duration=60.0, seed=101,
                         values={"alpha": 0.09})


@pytest.fixture(scope="module")
def gear1_fit(gear1):
    path, truth = gear1
    return run_fit([path], Settings(model=LAG)), truth


def test_gear1_recovers_stiffness_inertias_and_sensor_lag(gear1_fit):
    (res, logs, vals, veh), truth = gear1_fit
    tv = _truth_values(truth)
    assert res.success
    for name, tol in (("k", 0.05), ("J1", 0.05), ("J2", 0.05), ("alpha", 0.10)):
        rel = abs(res.theta[name] - tv[name]) / tv[name]
        assert rel < tol, f"{name}: {res.theta[name]:.5g} vs true {tv[name]:.5g} ({rel:.1%})"
    slope = veh.slope_from_load(res.loads[0])
    assert abs(slope - truth["road_slope_percent"]) < 0.5


def test_error_bars_are_honest(gear1_fit):
    """The stiffness error is within 4 standard deviations, and the std is not absurdly
    small or large (0.05 % to 10 % of the value)."""
    (res, _, _, _), truth = gear1_fit
    tv = _truth_values(truth)
    for name in ("k", "J1", "alpha"):
        sd = res.theta_std[name]
        assert 5e-4 * tv[name] < sd < 0.1 * tv[name], (name, sd)
        assert abs(res.theta[name] - tv[name]) < 4 * sd + 0.01 * tv[name], name
    # the viscous frictions are the poorly identifiable ones (thesis 3.4.5)
    assert "b2" in res.flagged()
    assert "k" not in res.flagged()


def test_validation_fit_is_high(gear1_fit):
    (res, _, vals, _), _ = gear1_fit
    fp = vals[0].fit_percent
    assert fp["engine_speed"] > 90 and fp["wheel_speed"] > 90 and fp["transmission_speed"] > 90


def test_load_on_a_16_percent_slope(simulated_log):
    path, truth = simulated_log("t3", model=LAG, gear=5, slope_percent=16.0,
                                duration=60.0, seed=303)
    res, _, _, veh = run_fit([path], Settings(model=LAG))
    l_true = truth["load"]["value"]
    assert abs(res.loads[0] - l_true) / l_true < 0.03
    assert abs(veh.slope_from_load(res.loads[0]) - 16.0) < 0.5


def test_joint_fit_over_gears_shares_k(simulated_log, gear1):
    p5, _ = simulated_log("g5", model=LAG, gear=5, duration=60.0, seed=505,
                          values={"alpha": 0.09})
    p1, truth = gear1
    res, logs, _, veh = run_fit([p1, p5], Settings(model=LAG))
    k_true = _truth_values(truth)["k"]
    assert abs(res.theta["k"] - k_true) / k_true < 0.05
    # gear-dependent J1 is split into gear-independent parts
    assert set(res.split_names) >= {"J1"}
    ph = veh.physical
    j_in = ph["J_m"] + ph["J_t1"]
    assert abs(res.theta["J_in"] - j_in) / j_in < 0.1
    assert abs(res.values[1]["J1"] - truth_J1(veh, 5)) / truth_J1(veh, 5) < 0.1


def truth_J1(veh, gear):
    from driveline_id.models import build_model
    return build_model("model1", gear=gear, vehicle=veh).default_values()["J1"]


@pytest.mark.parametrize("model", ["model2+transmission_sensor_lag",
                                   "model3+transmission_sensor_lag"])
def test_clutch_models_fit_at_least_as_well_as_model1(gear1_fit, gear1, model):
    """Thesis 3.4.4: with the clutch fixed (k_c, or the clutch spring), Models 2 and 3
    converge and explain engine and wheel speed as well as Model 1."""
    from driveline_id.estimate import fit_percent
    (res1, _, _, _), _ = gear1_fit
    path, _ = gear1
    res, _, _, _ = run_fit([path], Settings(model=model))
    assert res.success
    f1 = fit_percent(res1.datasets[0].y, res1.y_hat[0])
    f2 = fit_percent(res.datasets[0].y, res.y_hat[0])
    assert f2[0] >= f1[0] - 0.1 and f2[2] >= f1[2] - 0.1, (f1, f2)
    fixed = {"model2+transmission_sensor_lag": {"k_c", "c_c", "J1"},
             "model3+transmission_sensor_lag": {"k_c1", "k_c2", "theta_c1", "theta_c2"}}[model]
    assert fixed <= set(res.fixed_names)
    # the transmission-side inertia carries model 1's J1 seen through i_t^2
    m = res.models[0]
    j1_equiv = res.values[0]["J1"] + res.values[0]["J2"] / m.i_t**2
    assert abs(j1_equiv - res1.theta["J1"]) / res1.theta["J1"] < 0.03


@pytest.mark.slow
def test_random_starts_reach_the_same_optimum(simulated_log):
    path, _ = simulated_log("ms", model=LAG, gear=1, duration=40.0, seed=707)
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model=LAG), veh)[0]
    ds = dataset(lg.estimation)
    base = fit(LAG, [ds], vehicle=veh)
    rng = np.random.default_rng(7)
    costs = []
    for _ in range(10):
        init = {n: base.theta[n] * rng.uniform(0.5, 1.5) for n in base.free_names}
        r = fit(LAG, [ds], vehicle=veh, options=FitOptions(init=init))
        costs.append(r.cost)
    same = sum(abs(c - base.cost) / base.cost < 1e-3 for c in costs)
    assert same >= 9, costs


def test_euler_and_rk4_agree_within_std(simulated_log):
    path, _ = simulated_log("eu", model=LAG, gear=1, duration=30.0, seed=909)
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model=LAG), veh)[0]
    ds = dataset(lg.estimation)
    rk = fit(LAG, [ds], vehicle=veh, options=FitOptions(discretisation="rk4"))
    eu = fit(LAG, [ds], vehicle=veh, options=FitOptions(discretisation="euler"))
    assert eu.substeps >= 10          # Euler runs at 1 kHz under the 100 Hz grid
    for n in ("k", "J1", "J2", "c", "alpha"):
        assert abs(rk.theta[n] - eu.theta[n]) < rk.theta_std[n], n


def test_cli_writes_params_and_table(tmp_path, gear1):
    path, _ = gear1
    out = tmp_path / "p.yaml"
    r = CliRunner().invoke(main, ["fit", path, "--out", str(out), "--split", "0.6"])
    assert r.exit_code == 0, r.output
    assert "+-" in r.output or "±" in r.output or "std" in r.output
    doc = yaml.safe_load(out.read_text())
    assert doc["schema"] == "drvid.params/1"
    # the default model: Model 1, the sensor filter, cog-wheel sensors with estimated cogs
    assert doc["model"] == "model1"
    assert doc["effects"] == ["transmission_sensor_lag", "cog_wheel_averaging"]
    assert set(doc["parameters"]) == {"J1", "J2", "k", "c", "b1", "b2", "alpha", "cogs_engine",
                                      "cogs_transmission", "cogs_wheel"}
    assert set(doc["sensors"]) == {"engine_speed", "transmission_speed", "wheel_speed"}
    assert doc["fit"]["validation"]["nrmse_fit_percent"]["engine_speed"] > 90
    assert doc["data"]["split"] == 0.6
    pf = read_params(out)
    k = doc["parameters"]["k"]
    assert pf.values["k"] == k["value_full"] and k["value"] == pytest.approx(k["value_full"],
                                                                             abs=k["std"] / 10)


def test_solver_failure_exits_1_without_params_file(tmp_path, gear1):
    path, _ = gear1
    out = tmp_path / "p.yaml"
    r = CliRunner().invoke(main, ["fit", path, "--out", str(out), "--max-iter", "1"])
    assert r.exit_code == 1
    assert "IPOPT status" in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_unknown_fix_name_is_a_usage_error(tmp_path, gear1):
    path, _ = gear1
    r = CliRunner().invoke(main, ["fit", path, "--out", str(tmp_path / "p.yaml"),
                                  "--fix", "kk=3"])
    assert r.exit_code == 2 and "no parameter 'kk'" in r.output


def test_block_derivatives_equal_automatic_differentiation(simulated_log):
    """The hand-assembled Jacobian/Hessian/covariance give CasADi AD's optimum and stds."""
    path, _ = simulated_log("ad", model=LAG + "+drive_shaft_backlash", gear=1,
                            duration=20.0, seed=1212)
    veh = load_vehicle()
    ds = dataset(prepare_logs([path], Settings(model=LAG), veh)[0].estimation)
    for model in (LAG, LAG + "+drive_shaft_backlash"):
        a = fit(model, [ds], vehicle=veh, options=FitOptions(derivatives="blocks"))
        b = fit(model, [ds], vehicle=veh, options=FitOptions(derivatives="ad"))
        assert a.iterations == b.iterations
        for n in a.free_names:
            assert a.theta[n] == pytest.approx(b.theta[n], rel=1e-6), n
            assert a.theta_std[n] == pytest.approx(b.theta_std[n], rel=0.02), n
        assert a.loads[0] == pytest.approx(b.loads[0], rel=1e-6)


def test_threaded_interval_evaluation_gives_the_serial_fit_bit_for_bit(simulated_log):
    """Each shooting interval is evaluated alone, so threads change nothing but time."""
    from driveline_id.estimate import interval_threads, set_interval_threads

    path, _ = simulated_log("thr", model=LAG, gear=1, duration=20.0, seed=1313)
    veh = load_vehicle()
    ds = dataset(prepare_logs([path], Settings(model=LAG), veh)[0].estimation)
    before = interval_threads()
    fits = []
    try:
        for n in (1, 2):
            set_interval_threads(n)
            fits.append(fit(LAG, [ds], vehicle=veh))
    finally:
        set_interval_threads(before)
    serial, threaded = fits
    assert serial.iterations == threaded.iterations
    for n in serial.free_names:
        assert threaded.theta[n] == serial.theta[n], n
        assert threaded.theta_std[n] == serial.theta_std[n], n


def test_a_fit_without_covariance_has_the_same_optimum_and_no_error_bars(simulated_log):
    """The simulations with given parameters skip the covariance: nothing else changes."""
    from driveline_id.pipeline import evaluate

    path, truth = simulated_log("nocov", model=LAG, gear=1, duration=20.0, seed=1414)
    veh = load_vehicle()
    ds = dataset(prepare_logs([path], Settings(model=LAG), veh)[0].estimation)
    full = fit(LAG, [ds], vehicle=veh)
    bare = fit(LAG, [ds], vehicle=veh, options=FitOptions(covariance=False))
    assert bare.iterations == full.iterations and bare.cost == full.cost
    assert np.array_equal(bare.states[0], full.states[0])
    for n in full.free_names:
        assert bare.theta[n] == full.theta[n], n
        assert np.isfinite(full.theta_std[n]) and np.isnan(bare.theta_std[n]), n
    # a simulation with every parameter given (as `drvid validate` runs it) gives the
    # states of the fit with the covariance
    values = {**full.values[0]}
    ev = evaluate(LAG, values, ds, vehicle=veh)
    fix = {k: v for k, v in values.items() if k != "l"}
    ref = fit(LAG, [ds], vehicle=veh, options=FitOptions(fix=fix, estimate_load=False,
                                                          fixed_loads=[values["l"]]))
    assert np.array_equal(ev.states, ref.states[0]) and ev.cost == ref.cost_per_log[0]


@pytest.mark.parametrize("effect, affine", [("drive_shaft_backlash", False),
                                            ("propeller_shaft_flexibility", True)])
def test_block_derivatives_equal_automatic_differentiation_at_any_point(
        simulated_log, monkeypatch, effect, affine):
    """The constraint Jacobian, the cost's gradient and the Gauss-Newton Hessian (with the
    backlash's curvature; for the affine propeller-shaft model from its step matrix and
    that matrix's derivative) assembled from the interval blocks equal CasADi AD's of the
    integrator itself, and the Hessian does not depend on where the Jacobian was last
    asked for."""
    import casadi as ca

    import driveline_id.estimate.driver as driver
    from driveline_id.estimate.reference import ad_nlp
    from driveline_id.simulate import step_matrix

    model = f"{LAG}+{effect}"
    path, _ = simulated_log(f"hess_{effect}", model=model, gear=1, duration=10.0,
                            seed=1313)
    # AD of the NLP's objective needs its intervals in the virtual machine: a cache that
    # has compiled their evaluation (after two runs of this test) has no derivative
    monkeypatch.setenv("DRVID_NATIVE", "0")
    veh = load_vehicle()
    ds = dataset(prepare_logs([path], Settings(model=LAG), veh)[0].estimation)
    built = {}
    block_nlp = driver.block_nlp

    def keep(*args):
        built["args"] = args
        built["nlp"], built["deriv"] = block_nlp(*args)
        return built["nlp"], built["deriv"]

    monkeypatch.setattr(driver, "block_nlp", keep)
    if affine:
        # (in the virtual machine this fit takes 200 iterations: a few build its NLP)
        with contextlib.suppress(SolverError):
            fit(model, [ds], vehicle=veh, options=FitOptions(max_iter=2))
    else:
        assert fit(model, [ds], vehicle=veh).success
    syms, params, logs, layout, n_total, curvature = built["args"]
    assert (step_matrix(logs[0].step) is not None) == affine
    if affine:
        assert logs[0].substeps > 1         # the sub-steps live in the matrix
    else:
        assert curvature
    _, reference = ad_nlp(syms, params, logs, n_total, curvature)
    deriv = built["deriv"]
    rng = np.random.default_rng(5)
    n_w, n_g = layout.n_w, layout.n_g
    x0 = rng.uniform(0.8, 1.2, n_w)
    x1 = x0 * rng.uniform(0.9, 1.1, n_w)
    lam = rng.normal(0.0, 1.0, n_g)
    H_ref = reference["hess_lag"](x1, [], 0.7, lam).sparse().toarray()
    deriv["jac_g"](x1, [])
    H_same = deriv["hess_lag"](x1, [], 0.7, lam).sparse().toarray()
    deriv["jac_g"](x0, [])                      # the solver's last Jacobian elsewhere
    H_other = deriv["hess_lag"](x1, [], 0.7, lam).sparse().toarray()
    scale = np.max(np.abs(H_ref))
    assert np.max(np.abs(np.triu(H_same) - np.triu(H_ref))) < 1e-9 * scale
    assert np.max(np.abs(H_other - H_same)) == 0.0
    assert np.max(np.abs(deriv["hess_lag"](x0, [], 0.7, lam).sparse().toarray()
                         - H_same)) > 1e-6 * scale
    nlp = built["nlp"]
    ad = ca.Function("ad", [nlp["x"]], [nlp["f"], ca.gradient(nlp["f"], nlp["x"]), nlp["g"],
                                        ca.jacobian(nlp["g"], nlp["x"])])
    f_ref, grad_ref, g_ref, A_ref = ad(x1)
    f_b, grad_b = deriv["grad_f"](x1, [])
    g_b, A_b = deriv["jac_g"](x1, [])
    assert float(f_b) == pytest.approx(float(f_ref), rel=1e-12)
    assert np.allclose(np.asarray(grad_b).ravel(), np.asarray(grad_ref).ravel(), rtol=1e-9,
                       atol=1e-12 * np.max(np.abs(np.asarray(grad_ref))))
    assert np.allclose(np.asarray(g_b).ravel(), np.asarray(g_ref).ravel(), rtol=0, atol=1e-12)
    assert np.allclose(A_b.sparse().toarray(), A_ref.sparse().toarray(), rtol=1e-9,
                       atol=1e-12)


def test_an_affine_model_fits_the_same_from_its_step_matrix(simulated_log, monkeypatch):
    """Stepping with the step matrix changes only the arithmetic's order: the same
    iterations, parameters and error bars as the blocks that integrate the step."""
    import driveline_id.estimate.blocks as blocks

    model = LAG + "+propeller_shaft_flexibility"
    path, _ = simulated_log("phi", model=model, gear=1, duration=20.0, seed=1616)
    veh = load_vehicle()
    ds = dataset(prepare_logs([path], Settings(model=LAG), veh)[0].estimation)
    fits = []
    for as_matrix in (True, False):
        monkeypatch.setattr(blocks, "STEP_AS_MATRIX", as_matrix)
        fits.append(fit(model, [ds], vehicle=veh))
    matrix, integrated = fits
    assert matrix.success and matrix.iterations == integrated.iterations
    for n in matrix.free_names:
        assert matrix.theta[n] == pytest.approx(integrated.theta[n], rel=1e-8), n
        assert matrix.theta_std[n] == pytest.approx(integrated.theta_std[n], rel=1e-6), n
    assert matrix.cost == pytest.approx(integrated.cost, rel=1e-10)


def test_sensor_lag_of_a_lag_free_log_stays_where_rk4_is_stable(simulated_log):
    """A lag-free log pulls alpha towards 0, where the filter (3.6) becomes a mode the
    fixed-step RK4 cannot follow; the fit keeps alpha at half a sub-step or more and
    still converges (with alpha free down to 0 it ran out of iterations on this log)."""
    path, truth = simulated_log("nolag", model="model1", gear=1, duration=30.0,
                                seed=913)
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model=LAG), veh)[0]
    ds = dataset(lg.estimation)
    res = fit(LAG, [ds], vehicle=veh, options=FitOptions())
    h_sub = ds.dt / res.substeps
    assert 0.5 * h_sub * (1 - 1e-9) <= res.values[0]["alpha"] < 0.01
    assert res.values[0]["k"] == pytest.approx(truth["parameters"]["k"]["value"], rel=0.05)


def test_top_gear_fit_converges_with_a_friction_near_its_bound(simulated_log):
    """Gear 14: the per-sample cost (3.2) is about 0.05 and b1 rests near 0; with IPOPT's
    default initial barrier (0.1) the first steps threw J1 and b2 tenfold off and the
    fit ran out of iterations."""
    path, truth = simulated_log("top", model=LAG, gear=14, duration=30.0,
                                seed=914, initial_wheel_speed=25.0,
                                values={"b2": 65.0, "alpha": 0.08})
    veh = load_vehicle()
    lg = prepare_logs([path], Settings(model=LAG), veh)[0]
    res = fit(LAG, [dataset(lg.estimation)], vehicle=veh, options=FitOptions())
    tv = _truth_values(truth)
    assert res.values[0]["k"] == pytest.approx(tv["k"], rel=0.05)
    # J1 is weakly determined in the top gear; the error bars say so
    for n in ("J1", "alpha", "c"):
        assert abs(res.values[0][n] - tv[n]) < 2.5 * res.theta_std[n], n


def test_a_fit_stops_at_its_cost_floor_only_when_cost_and_constraints_are_settled():
    from driveline_id.estimate import FLAT_COST_ITERATIONS, _FlatCost

    def run(costs, viols):
        check = _FlatCost(None)
        stops = [check(i, c, v) for i, (c, v) in enumerate(zip(costs, viols, strict=True))]
        return check.reached, stops.index(True) if True in stops else None

    n = FLAT_COST_ITERATIONS + 10
    flat = [0.0255 + 1e-9 * (i % 3) for i in range(n)]
    reached, at = run(flat, [1e-8] * n)
    assert reached and at == FLAT_COST_ITERATIONS
    # still improving by 1e-4 per iteration: not flat
    assert not run([0.03 - 1e-4 * i for i in range(n)], [1e-8] * n)[0]
    # constraints not met: the trajectory does not follow its nodes yet
    assert not run(flat, [1e-4] * n)[0]
    # a new solve (iteration 0 again) starts a new window
    check = _FlatCost(None)
    for i in range(FLAT_COST_ITERATIONS - 5):
        check(i, 0.0255, 1e-8)
    assert not any(check(i, 0.0255, 1e-8) for i in range(FLAT_COST_ITERATIONS - 5))
    # a cycle of 3e-5 (relative) with violations of 2e-6, as IPOPT ran on a 30 s fit:
    # settled for 3000 samples (0.05 log-likelihood units), not for 100 000 (1.5 units)
    cycle = [0.2057 * (1 + 3e-5 * (i % 18 == 0)) for i in range(n)]
    viols = [2e-6 if i % 18 == 5 else 1e-10 for i in range(n)]
    for n_samples, settled in ((3000, True), (100_000, False)):
        check = _FlatCost(None, n_samples)
        stops = [check(i, c, v) for i, (c, v) in enumerate(zip(cycle, viols, strict=True))]
        assert any(stops) == settled
    # settle_on_best: IPOPT's cycle with cost spikes of 40x between visits to a floor
    # that it approaches by less than the tolerance stops, at the best feasible iterate
    # (not the last), after FLAT_COST_ITERATIONS iterations without a real improvement
    spiky = [0.0568 * (1 - 1e-7 * i) * (40.0 if i % 9 == 4 else 1.0) for i in range(3 * n)]
    viols = [3e-5 if i % 7 == 3 else 1e-8 for i in range(3 * n)]
    xs = [np.full(2, float(i)) for i in range(3 * n)]
    for n_samples, settled in ((3000, True), (100_000, False)):
        check = _FlatCost(None, n_samples, settle_on_best=True)
        # IPOPT ends at the first stop request
        at = next((i for i, (c, v, x) in enumerate(zip(spiky, viols, xs, strict=True))
                   if check(i, c, v, x)), None)
        assert (at is not None) == settled and check.stalled_at_best == settled
        if settled:
            best = min((c, i) for i, (c, v) in enumerate(zip(spiky[:at + 1], viols[:at + 1],
                                                                 strict=True))
                       if v < 1e-5)[1]
            assert check.best_x[0] == best and at >= FLAT_COST_ITERATIONS
            # without the option the same cycle runs on to the iteration limit
            plain = _FlatCost(None, n_samples)
            assert not any(plain(i, c, v, x) for i, (c, v, x) in
                           enumerate(zip(spiky, viols, xs, strict=True)))
    # still improving by 1e-4 per iteration between the spikes: no stall
    check = _FlatCost(None, 3000, settle_on_best=True)
    assert not any(check(i, (0.06 - 1e-4 * i) * (40.0 if i % 9 == 4 else 1.0), 1e-8,
                         np.zeros(2)) for i in range(3 * n))
    # iterates that miss the constraints never count as a floor
    check = _FlatCost(None, 3000, settle_on_best=True)
    assert not any(check(i, 0.0568, 1e-3, np.zeros(2)) for i in range(3 * n))
    # the user's report still runs and its stop request wins
    seen = []
    check = _FlatCost(lambda it, c, v: seen.append(it) or it == 3)
    assert [check(i, 1.0, 1.0) for i in range(5)] == [False, False, False, True, False]
    assert seen == [0, 1, 2, 3, 4] and not check.reached


def _first_stop(costs, viols, **kw):
    """The iteration at which a fit with ``_FlatCost(**kw)`` stops on this history (None:
    it runs on), and the check."""
    from driveline_id.estimate import _FlatCost

    check = _FlatCost(None, 3000, **kw)
    at = next((i for i, (c, v) in enumerate(zip(costs, viols, strict=True))
               if check(i, c, v, np.zeros(2))), None)
    return at, check


def test_a_fit_that_another_setting_follows_gives_up_where_its_iterates_cycle():
    """stop_cycling: 30 iterations with neither a tenfold smaller violation nor a better
    feasible cost stop the fit as cycling; steady progress of either kind does not."""
    from driveline_id.estimate.progress import CYCLING_ITERATIONS

    n = 120
    # a Gauss-Newton cycle as at a clutch knee: feasibility restored over 8 iterations,
    # then the cost within 1e-4 of 0.2005 and violations between 1e-6 and 0.1
    viols = [0.08 * 0.3 ** i for i in range(8)] + \
        [(1e-6, 2e-4, 3e-2, 5e-5, 1e-1, 2e-6)[i % 6] for i in range(n - 8)]
    costs = [0.1989 + 0.0016 * min(i, 8) / 8 for i in range(8)] + \
        [0.2005 * (1 + 1e-4 * ((i * 7) % 5 - 2) / 2) for i in range(n - 8)]
    at, check = _first_stop(costs, viols, stop_cycling=True)
    # the last progress is at iteration 8 (a violation of 1e-6 and the first feasible
    # cost); nothing betters either afterwards
    assert check.cycling and check.reached and at == 8 + CYCLING_ITERATIONS
    # without the option the same cycle runs on to the iteration limit
    assert _first_stop(costs, viols)[0] is None
    # violations falling steadily (halved per iteration) are progress (the flat-cost
    # floor may still end such a fit, but not as cycling)
    assert not _first_stop([0.2 * (1 + 1e-3 * i) for i in range(n)],
                           [0.1 * 0.5 ** i for i in range(n)], stop_cycling=True)[1].cycling
    # a violation falling by 5 % per iteration under a flat cost (a slow convergence, as a
    # gear-14 Model 3 refit ran to its flat-cost floor) jumps nowhere: not a cycle
    assert not _first_stop([0.044081] * n, [1e-4 * 0.95 ** i for i in range(n)],
                           stop_cycling=True)[1].cycling
    # feasible iterates whose cost falls by 1e-4 relative every 10 iterations: progress
    # (the tolerance for 3000 samples is 6.7e-5)
    slow = [0.2 * (1 - 1e-4 * (i // 10)) for i in range(n)]
    assert not _first_stop(slow, [1e-8] * n, stop_cycling=True)[1].cycling
    # ... and by less than the tolerance: no progress after the first feasible iterate
    crawl = [0.2 * (1 - 1e-6 * i) for i in range(n)]
    at, check = _first_stop(crawl, [2e-6 if i % 2 else 1e-3 for i in range(n)],
                            stop_cycling=True)
    assert check.cycling and at == 1 + CYCLING_ITERATIONS


def test_the_parameter_table_flags_each_row_by_its_own_figures(tmp_path):
    """The flags match their row (a lumped b1 of 2 % is not flagged for its split's
    363 %), a value on a bound says so, huge relative stds print as >1000 %, and a
    multi-gear table says which gear its lumped values are for."""
    import os

    data = os.path.join(os.path.dirname(__file__), "..", "data")
    runner = CliRunner()
    r = runner.invoke(main, ["fit", *(os.path.join(data, f"trial{k}.csv") for k in (1, 2, 4)),
                             "--out", str(tmp_path / "m.yaml")])
    assert r.exit_code == 0, r.output
    rows = {ln.split()[0]: ln for ln in r.output.splitlines() if ln[:1].isalpha()}
    assert "poorly determined" not in rows["b1"] and "poorly determined" in rows["b_out"]
    assert "lumped parameters of gear 1" in r.output
    doc = yaml.safe_load((tmp_path / "m.yaml").read_text())
    assert "flag" not in doc["parameters"]["b1"]
    r = runner.invoke(main, ["fit", os.path.join(data, "trial1.csv"), "--model", "model1",
                             "--discretisation", "euler", "--out", str(tmp_path / "e.yaml")])
    assert r.exit_code == 0, r.output
    table = [ln for ln in r.output.splitlines() if ln[:2] in ("J1", "J2", "k ", "c ", "b1",
                                                              "b2")]
    b2 = next(ln for ln in table if ln.startswith("b2"))
    assert "at bound" in b2 and ">1000%" in b2
    # the unit column starts at the same place in every row
    assert len({ln.index("kg m^2") if "kg m^2" in ln else ln.index("N") for ln in table}) == 1


def test_a_refit_keeps_its_converged_cog_pass_when_the_next_pass_fails(gear1, monkeypatch):
    """With settle_on_best (a diagnose refit) a cog pass that fails after a converged
    one leaves that one standing; a plain fit still fails."""
    import driveline_id.estimate.driver as drv
    from driveline_id.errors import SolverError

    path, _ = gear1
    lg = prepare_logs([path], Settings(model=LAG), load_vehicle())
    ds = [dataset(lg[0].estimation)]
    real, calls = drv._fit_pass, []

    def second_fails(*a, **k):
        calls.append(1)
        if len(calls) > 1:
            raise SolverError("estimation failed: IPOPT status Maximum_Iterations_Exceeded")
        return real(*a, **k)

    monkeypatch.setattr(drv, "_fit_pass", second_fails)
    model = LAG + "+cog_wheel_averaging"
    res = fit(model, ds, vehicle=load_vehicle(), options=FitOptions(settle_on_best=True))
    assert len(calls) == 2 and res.success and res.cog_passes == 1
    calls.clear()
    with pytest.raises(SolverError):
        fit(model, ds, vehicle=load_vehicle(), options=FitOptions())
    assert len(calls) == 2


def test_a_fit_stopped_as_cycling_fails_with_its_own_status(gear1, monkeypatch):
    """A fit given up as cycling is a failure that names it (diagnose then tries the next
    curvature setting), not a converged result."""
    import driveline_id.estimate.progress as progress
    from driveline_id.errors import CyclingError

    path, _ = gear1
    lg = prepare_logs([path], Settings(model=LAG), load_vehicle())
    ds = [dataset(lg[0].estimation)]
    monkeypatch.setattr(progress, "CYCLING_ITERATIONS", 0)
    monkeypatch.setattr(progress, "CYCLING_JUMPS", 0)
    with pytest.raises(CyclingError, match="Stopped_Cycling"):
        fit(LAG, ds, vehicle=load_vehicle(), options=FitOptions(stop_cycling=True))
    assert fit(LAG, ds, vehicle=load_vehicle(), options=FitOptions()).success


def test_covariance_block_equals_a_dense_solve_of_the_kkt_matrix(simulated_log, monkeypatch):
    """The parameters' block of the inverse KKT matrix, by the constraints' null space,
    equals numpy's pivoted LU of the whole matrix [[H, A^T], [A, 0]] at the optimum."""
    import casadi as ca

    import driveline_id.estimate.driver as driver
    from driveline_id.estimate.covariance import _reduced_inverse

    path, _ = simulated_log("cov", model=LAG, gear=3, duration=8.0, seed=1414)
    veh = load_vehicle()
    ds = dataset(prepare_logs([path], Settings(model=LAG), veh)[0].estimation)
    seen = {}
    kkt_covariance = driver.kkt_covariance

    def keep(deriv, wopt, layout, logs, yhat):
        seen.update(deriv=deriv, w=np.asarray(wopt).copy(), layout=layout)
        return kkt_covariance(deriv, wopt, layout, logs, yhat)

    monkeypatch.setattr(driver, "kkt_covariance", keep)
    assert fit(LAG, [ds], vehicle=veh).success
    deriv, w, layout = seen["deriv"], seen["w"], seen["layout"]
    n_w, n_g = layout.n_w, layout.n_g
    Hu = deriv["hess_lag"](w, [], 1.0, np.zeros(n_g))
    H = np.asarray(ca.densify(Hu + Hu.T - ca.diag(ca.diag(Hu))))
    A = np.asarray(ca.densify(deriv["jac_g"](w, [])[1]))
    K = np.block([[H, A.T], [A, np.zeros((n_g, n_g))]])
    idx = layout.covariance_index()
    rhs = np.zeros((n_w + n_g, len(idx)))
    rhs[idx, np.arange(len(idx))] = 1.0
    dense = np.linalg.solve(K, rhs)[idx, :]
    C = _reduced_inverse(deriv, w, n_g, idx)
    assert C.shape == (len(idx), len(idx)) == (layout.n_theta + 5, layout.n_theta + 5)
    np.testing.assert_allclose(C, dense, rtol=1e-7, atol=1e-9 * np.max(np.abs(dense)))


def test_a_search_fit_gives_up_where_its_cost_runs_away_with_the_constraints_unmet():
    """stop_diverging: 10 successive iterations with the cost at least 30 times its start
    and the violation above a tenth of the start's stop the fit as diverging; a shorter
    excursion (as a cold Model 3 fit that converged after 3 such iterations), a cost that
    rises while the constraints are met, and the option off, do not."""
    from driveline_id.estimate.progress import DIVERGING_ITERATIONS

    n = 80
    # the exact curvature on Model 3 in gear 12: the cost 0.26 -> 90 per sample, the
    # violation 0.48 -> 0.26
    costs = [0.26 * 1.2 ** i for i in range(n)]
    viols = [0.48 * 0.99 ** i for i in range(n)]
    first_worse = next(i for i, c in enumerate(costs) if c >= 30 * 0.26)
    at, check = _first_stop(costs, viols, stop_diverging=True)
    assert check.diverging and check.reached and not check.cycling
    assert at == first_worse + DIVERGING_ITERATIONS - 1
    assert _first_stop(costs, viols)[0] is None
    # three iterations far out, then back: not diverging
    spike = [0.17] + [0.17 * (1e25 if 5 <= i < 8 else 1.0) for i in range(1, n)]
    assert _first_stop(spike, [0.5] * n, stop_diverging=True)[0] is None
    # ... but ten in a row are, and an iteration back under the start counts anew
    long_spike = [0.17] + [0.17 * (1e3 if 5 <= i < 15 else 1.0) for i in range(1, n)]
    assert _first_stop(long_spike, [0.5] * n, stop_diverging=True)[0] == 14
    broken = [0.17] + [0.17 * (1e3 if 5 <= i < 25 and i != 10 else 1.0)
                       for i in range(1, n)]
    assert _first_stop(broken, [0.5] * n, stop_diverging=True)[0] == 20
    # the cost rises a hundredfold while the constraints are met: convergence (which the
    # flat-cost floor may end, not the divergence)
    at, check = _first_stop([0.01 * min(1.5 ** i, 100.0) for i in range(n)],
                            [0.5 * 0.7 ** i for i in range(n)], stop_diverging=True)
    assert not check.diverging and (at is None or check.reached)


def test_a_fit_stopped_as_diverging_fails_with_its_own_status(gear1, monkeypatch):
    """A fit given up as diverging is a failure that names it and advises, not a result."""
    import driveline_id.estimate.progress as progress
    from driveline_id.errors import CyclingError, SolverError

    path, _ = gear1
    lg = prepare_logs([path], Settings(model=LAG), load_vehicle())
    ds = [dataset(lg[0].estimation)]
    # every iteration counts as worse than the start
    monkeypatch.setattr(progress._FlatCost, "_diverges", lambda self, cost, viol: True)
    with pytest.raises(SolverError, match="Stopped_Diverging.*start closer") as err:
        fit(LAG, ds, vehicle=load_vehicle(), options=FitOptions(stop_diverging=True))
    assert not isinstance(err.value, CyclingError)
    assert fit(LAG, ds, vehicle=load_vehicle(), options=FitOptions()).success
