"""Compiled interval blocks (``driveline_id.estimate.native``): the same numbers as the
virtual machine, one compilation per structure, and the virtual machine whenever a
compiler is missing or fails."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from driveline_id.estimate import fit, native
from driveline_id.pipeline import Settings, dataset, prepare_logs
from driveline_id.vehicle import load_vehicle

LAG = "model1+transmission_sensor_lag"
BACKLASH = "model1+transmission_sensor_lag+drive_shaft_backlash"

needs_compiler = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache, compiled blocks on, a structure compiled on its first use."""
    monkeypatch.setenv("DRVID_CACHE_DIR", str(tmp_path / "native"))
    monkeypatch.delenv("DRVID_NATIVE", raising=False)
    monkeypatch.setattr(native, "COMPILE_S_PER_INSTRUCTION", 0.0)
    monkeypatch.setattr(native, "COMPILE_S_PER_INSTRUCTION_UNOPTIMISED", 0.0)
    monkeypatch.setattr(native, "_loaded", {})
    monkeypatch.setattr(native, "_failed", set())
    monkeypatch.setattr(native, "_rent", {})
    monkeypatch.setattr(native, "_recognised", {})
    return tmp_path / "native"


def _function(scale: float, offset: float) -> ca.Function:
    """An SX function with constants in products, a branch, a power and a quotient."""
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p")
    y = scale * x[0] * p + ca.sin(x[1]) / offset
    z = ca.if_else(x[2] > offset, ca.tanh(y) ** 3, ca.sqrt(x[1] ** 2 + scale))
    return ca.Function("blk", [x, p], [ca.vertcat(y, z, ca.jacobian(z, x).T)])


def test_lifted_constants_give_the_function_bit_for_bit():
    fn = _function(1.2345678, 0.3)
    alg = native._Algorithm(fn)
    lifted = native.lift_constants(fn, alg)
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, p = rng.normal(size=3), rng.normal()
        assert np.array_equal(np.asarray(fn(x, p)), np.asarray(lifted(x, p, alg.constants)))


def test_the_key_names_the_structure_not_the_constants():
    a, b = _function(1.5, 0.3), _function(2.5, 0.7)
    key_a = native._Algorithm(a).key()
    assert key_a == native._Algorithm(b).key()
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p")
    other = ca.Function("blk", [x, p], [ca.vertcat(1.5 * x[0] * p, x[1], x[2], x[0], x[1])])
    assert native._Algorithm(other).key() != key_a
    # the same operations on other operands: another key
    swapped = ca.Function("blk", [x, p], [ca.vertcat(1.5 * x[1] * p, x[0], x[2], x[0], x[1])])
    same_ops = ca.Function("blk", [x, p], [ca.vertcat(1.5 * x[0] * p, x[1], x[2], x[0], x[1])])
    alg_swapped, alg_same = native._Algorithm(swapped), native._Algorithm(same_ops)
    assert alg_swapped.key() != alg_same.key()
    # ... read from the algorithm's printout, not instruction by instruction
    assert all(a._ops is None and a._operands is None for a in (alg_swapped, alg_same))
    assert alg_swapped.ops == alg_same.ops
    assert alg_same.constant_at == [k for k, op in enumerate(alg_same.ops)
                                    if op == ca.OP_CONST]


def test_every_operation_prints_apart():
    """The cache key reads operations from the algorithm's printout: two operations
    printed alike would share a compiled library."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    printed: dict[str, tuple[int, ...]] = {}
    n_ops = 0
    for name in dir(ca):
        if not name.startswith("OP_"):
            continue
        for make in (lambda op: ca.SX.unary(op, x), lambda op: ca.SX.binary(op, x, y)):
            try:
                fn = ca.Function("f", [x, y], [make(getattr(ca, name))])
                body = "|".join(fn.str(True).splitlines()[2:])
            except RuntimeError:
                continue
            ops = tuple(fn.instruction_id(k) for k in range(fn.n_instructions()))
            assert printed.setdefault(body, ops) == ops, (name, body)
            n_ops += 1
    assert n_ops > 40


def _dataset(simulated_log, name: str, model: str, seed: int, duration: float = 20.0):
    path, _ = simulated_log(name, model=model, gear=1, duration=duration, seed=seed)
    veh = load_vehicle()
    return dataset(prepare_logs([path], Settings(model=model), veh)[0].estimation), veh


def _same_fit(a, b) -> None:
    assert a.iterations == b.iterations
    for n in a.free_names:
        assert b.theta[n] == a.theta[n], n
        assert b.theta_std[n] == a.theta_std[n], n
    assert b.cost == a.cost


def _virtual_machine_fit(ds, veh, monkeypatch):
    """The fit of LAG with every block in the virtual machine (the reference)."""
    monkeypatch.setenv("DRVID_NATIVE", "0")
    vm = fit(LAG, [ds], vehicle=veh)
    monkeypatch.delenv("DRVID_NATIVE")
    return vm


def _fake_compiler(folder, monkeypatch, script: str) -> None:
    """``CC``: a shell script of these lines instead of a compiler."""
    cc = folder / "cc"
    cc.write_text(f"#!/bin/sh\n{script}\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))


def _spy_compile(monkeypatch) -> list[str]:
    """The optimisation flag of every library compiled from here on."""
    flags: list[str] = []
    compile_ = native._compile

    def spy(items):
        flags.extend(item[3] for item in items)
        return compile_(items)

    monkeypatch.setattr(native, "_compile", spy)
    return flags


@needs_compiler
@pytest.mark.parametrize("model", [LAG, BACKLASH])
def test_compiled_blocks_give_the_virtual_machines_fit_bit_for_bit(
        simulated_log, cache, monkeypatch, model):
    ds, veh = _dataset(simulated_log, f"nat-{model}", model, seed=2024)
    monkeypatch.setenv("DRVID_NATIVE", "0")
    vm = fit(model, [ds], vehicle=veh)
    assert not list(cache.glob("*.so"))
    monkeypatch.delenv("DRVID_NATIVE")
    compiled = fit(model, [ds], vehicle=veh)
    # the intervals' evaluation, Jacobian, gradient and Hessian
    assert len(list(cache.glob("*.so"))) == 4
    _same_fit(vm, compiled)


@needs_compiler
@pytest.mark.parametrize("level", ["-O0", "-O1"])
def test_every_optimisation_level_gives_the_virtual_machines_fit_bit_for_bit(
        simulated_log, cache, monkeypatch, level):
    ds, veh = _dataset(simulated_log, "nat-level", LAG, seed=2024)
    vm = _virtual_machine_fit(ds, veh, monkeypatch)
    # every block of this model at the level under test
    monkeypatch.setattr(native, "OPTIMISE_MAX_INSTRUCTIONS", 0)
    monkeypatch.setattr(native, "LIGHT_OPTIMISE_MAX_INSTRUCTIONS",
                        10 ** 9 if level == "-O1" else 0)
    flags = _spy_compile(monkeypatch)
    compiled = fit(LAG, [ds], vehicle=veh)
    assert flags == [level] * 4 and len(list(cache.glob("*.so"))) == 4
    _same_fit(vm, compiled)


@needs_compiler
def test_the_unoptimised_library_serves_until_the_lightly_optimised_one_pays(
        simulated_log, cache, monkeypatch):
    ds, veh = _dataset(simulated_log, "nat-stage", LAG, seed=2025)
    vm = _virtual_machine_fit(ds, veh, monkeypatch)
    monkeypatch.setattr(native, "OPTIMISE_MAX_INSTRUCTIONS", 0)
    monkeypatch.setattr(native, "LIGHT_OPTIMISE_MAX_INSTRUCTIONS", 10 ** 9)
    flags = _spy_compile(monkeypatch)
    monkeypatch.setattr(native, "COMPILE_S_PER_INSTRUCTION", 1e9)     # -O1 not yet
    _same_fit(vm, fit(LAG, [ds], vehicle=veh))
    assert flags == ["-O0"] * 4
    monkeypatch.setattr(native, "COMPILE_S_PER_INSTRUCTION", 0.0)     # now it pays
    _same_fit(vm, fit(LAG, [ds], vehicle=veh))
    assert flags == ["-O0"] * 4 + ["-O1"] * 4
    _same_fit(vm, fit(LAG, [ds], vehicle=veh))
    assert len(flags) == 8 and len(list(cache.glob("*.so"))) == 8


@needs_compiler
def test_a_compilation_that_timed_out_is_not_tried_again(simulated_log, cache, monkeypatch,
                                                         tmp_path):
    ds, veh = _dataset(simulated_log, "nat-timeout", LAG, seed=2026)
    vm = _virtual_machine_fit(ds, veh, monkeypatch)
    _fake_compiler(tmp_path, monkeypatch, "sleep 30")
    monkeypatch.setattr(native, "COMPILE_TIMEOUT_S", 0.2)
    flags = _spy_compile(monkeypatch)
    _same_fit(vm, fit(LAG, [ds], vehicle=veh))
    assert flags == ["-O2"] * 4
    assert len(list(cache.glob("*.timeout"))) == 4 and not list(cache.glob("*.so"))
    monkeypatch.setattr(native, "_failed", set())            # a new process
    _same_fit(vm, fit(LAG, [ds], vehicle=veh))
    assert flags == ["-O2"] * 4


def test_the_optimisation_level_follows_the_size_and_names_the_cache_key():
    assert [native.optimisation(n) for n in (500, native.OPTIMISE_MAX_INSTRUCTIONS,
                                             native.OPTIMISE_MAX_INSTRUCTIONS + 1,
                                             native.LIGHT_OPTIMISE_MAX_INSTRUCTIONS,
                                             native.LIGHT_OPTIMISE_MAX_INSTRUCTIONS + 1)] \
        == ["-O2", "-O2", "-O1", "-O1", "-O0"]
    # each level its own library: a structure compiled at one is not loaded for another
    assert len(set(native._LEVEL_TAG.values())) == 3
    # -O1 compiles in pieces: its price in proportion to the instructions, above -O0's
    n = native.OPTIMISE_MAX_INSTRUCTIONS * 10
    assert native.compile_seconds(3 * n, "-O1") == pytest.approx(
        3 * native.compile_seconds(n, "-O1"))
    assert native.compile_seconds(n, "-O1") > native.compile_seconds(n, "-O0")


@needs_compiler
def test_one_compilation_serves_every_log_of_the_structure(simulated_log, cache):
    first, veh = _dataset(simulated_log, "nat-a", LAG, seed=31)
    second, _ = _dataset(simulated_log, "nat-b", LAG, seed=32)
    fit(LAG, [first], vehicle=veh)
    libs = sorted(p.name for p in cache.glob("*.so"))
    assert len(libs) == 4
    fit(LAG, [second], vehicle=veh)
    assert sorted(p.name for p in cache.glob("*.so")) == libs


@needs_compiler
def test_a_compiled_block_is_mapped_once_per_interval_count_and_threads(
        simulated_log, cache, monkeypatch):
    from driveline_id.estimate import interval_threads, shooting

    monkeypatch.setattr(shooting, "_mapped_native", {})
    ds, veh = _dataset(simulated_log, "nat-map", LAG, seed=41)
    fit(LAG, [ds], vehicle=veh)                     # compiles the four blocks
    first = fit(LAG, [ds], vehicle=veh)
    maps = {k: v[1] for k, v in shooting._mapped_native.items()}
    assert len(maps) == 4
    again = fit(LAG, [ds], vehicle=veh)
    assert {k: v[1] for k, v in shooting._mapped_native.items()} == maps
    assert all(shooting._mapped_native[k][1] is m for k, m in maps.items())
    _same_fit(first, again)
    # another number of threads maps them again, to the same fit
    threads = interval_threads()
    monkeypatch.setattr(shooting, "_interval_threads", 1 if threads > 1 else 2)
    other = fit(LAG, [ds], vehicle=veh)
    assert len(shooting._mapped_native) == 8
    _same_fit(first, other)
    # shorter data: other interval counts, mapped beside the others
    fit(LAG, [ds.head(len(ds.t) // 2)], vehicle=veh)
    assert len(shooting._mapped_native) == 12


@needs_compiler
def test_a_compiled_structure_is_recognised_without_its_printout(simulated_log, cache,
                                                                 monkeypatch):
    first, veh = _dataset(simulated_log, "nat-rec-a", LAG, seed=51)
    second, _ = _dataset(simulated_log, "nat-rec-b", LAG, seed=52)
    fit(LAG, [first], vehicle=veh)                  # compiles and records the blocks
    assert len(list(cache.glob("*.so"))) == 4 and len(list(cache.glob("*.structures"))) == 4
    vm = _virtual_machine_fit(second, veh, monkeypatch)
    printed = []
    algorithm = native._Algorithm

    def counted(fn):
        printed.append(fn.name())
        return algorithm(fn)

    monkeypatch.setattr(native, "_Algorithm", counted)
    for fresh_process in (False, True):
        if fresh_process:       # only the records beside the cache
            monkeypatch.setattr(native, "_recognised", {})
            monkeypatch.setattr(native, "_loaded", {})
        _same_fit(vm, fit(LAG, [second], vehicle=veh))
        assert not [n for n in printed if n.startswith("interval_")]
    assert len(list(cache.glob("*.so"))) == 4
    # records that name no library, or cannot be read, leave it to the printout
    for n, record in enumerate(sorted(cache.glob("*.structures"))):
        record.write_text(["no-such-library 1 2 3\n", "garbage\n\n", "k x\n", ""][n])
    monkeypatch.setattr(native, "_recognised", {})
    monkeypatch.setattr(native, "_loaded", {})
    _same_fit(vm, fit(LAG, [second], vehicle=veh))
    assert sorted(n for n in printed if n.startswith("interval_")) == \
        ["interval_eval", "interval_grad", "interval_hess", "interval_jac"]
    assert len(list(cache.glob("*.so"))) == 4


def _branch_function(other, scale: float = 1.7) -> ca.Function:
    x = ca.SX.sym("x", 2)
    y = ca.if_else(x[0] > 0.2, ca.sin(x[1]) * scale, other(x[1]) * scale)
    return ca.Function("blk", [x], [y, x[0] * 0.3])


@needs_compiler
def test_a_function_of_another_structure_with_the_same_signature_is_not_recognised(
        cache, monkeypatch):
    monkeypatch.setattr(native, "MIN_INSTRUCTIONS", 0)
    a, b = _branch_function(ca.cos), _branch_function(ca.tan)
    assert native._signature(a) == native._signature(b)
    x = np.array([0.9, 0.4])
    # equal where the branch both take is the same: only the negative inputs tell them
    assert float(a(x)[0]) == float(b(x)[0])
    (ext_a, c_a), = native.native_functions([a], 1)
    assert native._recognise(a) is not None
    assert native._recognise(b) is None
    (ext_b, c_b), = native.native_functions([b], 1)
    assert ext_b is not ext_a
    for v in (x, -x):
        assert float(ext_b(v, c_b)[0]) == float(b(v)[0])
        assert float(ext_a(v, c_a)[0]) == float(a(v)[0])
    # other constants, the same structure: recognised, with its constants
    c = _branch_function(ca.cos, 2.3)
    (ext_c, c_c), = native.native_functions([c], 1)
    assert ext_c is ext_a and not np.array_equal(c_c, c_a)
    for v in (x, -x):
        assert float(ext_c(v, c_c)[0]) == float(c(v)[0])


@needs_compiler
def test_a_structure_is_compiled_once_its_virtual_machine_time_would_pay_for_it(
        simulated_log, cache, monkeypatch):
    ds, veh = _dataset(simulated_log, "nat-rent", LAG, seed=77)
    from driveline_id.estimate.shooting import NODE_SPACING_S
    n_intervals = (len(ds.t) - 1) // max(1, int(round(NODE_SPACING_S / ds.dt)))
    # a compilation priced at two and a half fits' virtual-machine time of a derivative
    # block: the evaluation, used twice per iteration, pays for itself on the second fit
    monkeypatch.setattr(native, "COMPILE_S_PER_INSTRUCTION",
                        2.5 * native.EXPECTED_CALLS * n_intervals * native.VM_S_PER_INSTRUCTION)
    for expected in (0, 1, 4, 4):
        fit(LAG, [ds], vehicle=veh)
        assert len(list(cache.glob("*.so"))) == expected


def test_without_a_compiler_the_virtual_machine_fits(simulated_log, cache, monkeypatch):
    ds, veh = _dataset(simulated_log, "nat-none", LAG, seed=5)
    monkeypatch.setenv("CC", "no-such-compiler-drvid")
    assert native.compiler() is None and not native.native_enabled()
    res = fit(LAG, [ds], vehicle=veh)
    assert res.iterations > 0 and not cache.exists()


@needs_compiler
def test_a_failing_compiler_leaves_no_library_and_the_same_fit(
        simulated_log, cache, monkeypatch, tmp_path):
    ds, veh = _dataset(simulated_log, "nat-fail", LAG, seed=6)
    vm = _virtual_machine_fit(ds, veh, monkeypatch)
    _fake_compiler(tmp_path, monkeypatch, "echo 'cc: internal error' >&2\nexit 1")
    res = fit(LAG, [ds], vehicle=veh)
    assert not list(cache.glob("*.so")) and not list(cache.glob(".*.so"))
    _same_fit(vm, res)


@needs_compiler
def test_the_compiled_kalman_predictor_gives_the_same_noise_fit_bit_for_bit(
        simulated_log, cache, monkeypatch):
    """The predictor's step and its reverse sweep compiled: the noise intensities found
    by maximum likelihood, the predictions and their variances all equal."""
    from driveline_id.validate import logged_readings

    path, truth = simulated_log("nat-kf", model=LAG, gear=1, duration=20.0, seed=909)
    veh = load_vehicle()
    prep = prepare_logs([path], Settings(model=LAG), veh)[0]
    res = fit(LAG, [dataset(prep.estimation)], vehicle=veh)
    ratios = {"i_t": res.models[0].i_t, "i_f": res.models[0].i_f}
    x0 = res.states[0][-1]
    libs = len(list(cache.glob("*.so")))
    runs = []
    for setting in ("0", "1"):
        monkeypatch.setenv("DRVID_NATIVE", setting)
        runs.append(logged_readings(LAG, res.values[0], prep.validation, x0, veh, ratios))
    vm, compiled = runs
    assert len(list(cache.glob("*.so"))) > libs          # the predictor's step
    assert np.array_equal(vm.noise.vector(), compiled.noise.vector())
    assert np.array_equal(vm.prediction, compiled.prediction)
    assert np.array_equal(vm.variance, compiled.variance)


def test_the_predictors_grid_steps_grouped_per_call_give_the_same_predictions(
        simulated_log, monkeypatch):
    """Several grid steps per call of the Kalman predictor's body (the last call padded
    with masked steps): the predictions and variances of a given noise model equal bit
    for bit to one step per call, the noise fitted by maximum likelihood to 1e-9."""
    from driveline_id import innovations

    monkeypatch.setenv("DRVID_NATIVE", "0")
    path, _ = simulated_log("kf-group", model=LAG, gear=1, duration=20.0, seed=911)
    veh = load_vehicle()
    prep = prepare_logs([path], Settings(model=LAG), veh)[0]
    res = fit(LAG, [dataset(prep.estimation)], vehicle=veh)
    m, raw = res.models[0], prep.validation.raw
    t0, t1 = float(prep.validation.t[0]), float(prep.validation.t[-1])
    x0 = res.states[0][-1]
    steps = innovations.kalman_step(m, 0.02, 1, 1).n_instructions()
    assert innovations.kalman_group(steps) > 1
    runs = {}
    for group in (1, 3, 4):
        monkeypatch.setattr(innovations, "KF_GROUP_MAX", group)
        fitted = innovations.predict_readings(m, res.values[0], raw, x0, t0, t1)
        given = innovations.predict_readings(m, res.values[0], raw, x0, t0, t1,
                                             noise=runs[1][0].noise if runs else None)
        runs[group] = (fitted, given)
    one = runs[1][0]
    for group in (3, 4):
        fitted, given = runs[group]
        assert np.array_equal(given.prediction, one.prediction)
        assert np.array_equal(given.variance, one.variance)
        assert np.allclose(fitted.noise.vector(), one.noise.vector(), rtol=1e-9, atol=0)


@needs_compiler
def test_a_library_whose_numbers_differ_is_not_cached(simulated_log, cache, monkeypatch):
    """Each library is checked against the virtual machine before it enters the cache."""
    ds, veh = _dataset(simulated_log, "nat-check", LAG, seed=8)
    checked = []

    def differs(fn, constants, reverse, compiled):
        checked.append(fn.name())
        return False

    monkeypatch.setattr(native, "_agrees", differs)
    res = fit(LAG, [ds], vehicle=veh)
    assert sorted(checked) == ["interval_eval", "interval_grad", "interval_hess", "interval_jac"]
    assert not list(cache.glob("*.so")) and not list(cache.glob(".*.so"))
    monkeypatch.setenv("DRVID_NATIVE", "0")
    _same_fit(fit(LAG, [ds], vehicle=veh), res)


def test_the_check_tells_a_different_function():
    a, b = _function(1.5, 0.3), _function(1.5, 0.30000000000000004)
    alg = native._Algorithm(a)
    lifted = native.lift_constants(a, alg)
    assert native._agrees(a, alg.constants, False, lifted)
    assert not native._agrees(b, alg.constants, False, lifted)


@needs_compiler
def test_a_cache_that_cannot_be_created_leaves_the_fit_to_the_virtual_machine(
        simulated_log, cache, monkeypatch, tmp_path):
    ds, veh = _dataset(simulated_log, "nat-nodir", LAG, seed=9)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("DRVID_CACHE_DIR", str(blocker / "native"))
    res = fit(LAG, [ds], vehicle=veh)
    assert blocker.read_text() == "not a folder"
    monkeypatch.setenv("DRVID_NATIVE", "0")
    _same_fit(fit(LAG, [ds], vehicle=veh), res)
