"""Generated C split into pieces for the compiler (``driveline_id.estimate.codesplit``):
the same numbers as the function in one piece, and code of another form left alone."""

from __future__ import annotations

import subprocess

import casadi as ca
import numpy as np
import pytest

from driveline_id.estimate import native
from driveline_id.estimate.codesplit import split_functions

needs_compiler = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")


def _long_function(n_ops: int, seed: int) -> ca.Function:
    """A random straight-line SX algorithm: values made from earlier ones far back (so
    that locals live across many pieces and CasADi reuses their slots), several outputs."""
    rng = np.random.default_rng(seed)
    x = ca.SX.sym("x", 8)
    c = ca.SX.sym("c", 3)
    vals = [x[i] for i in range(8)] + [c[i] for i in range(3)]
    for k in range(n_ops):
        # the last value and one from anywhere before: every value is used
        a, b = vals[-1], vals[int(rng.integers(0, len(vals)))]
        op = k % 5
        vals.append(a + b if op == 0 else a * b if op == 1 else a - b if op == 2
                    else a / (1.5 + b * b) if op == 3 else ca.sin(a) * 0.5)
    outs = [ca.vertcat(*vals[-7:]), ca.vertcat(vals[20], vals[len(vals) // 2])]
    return ca.Function("long_fn", [x, c], outs)


def _compiled(code: str, name: str, folder, tag: str) -> ca.Function:
    src = folder / f"{tag}.c"
    src.write_text(code)
    lib = folder / f"{tag}.so"
    subprocess.run([native.compiler(), "-O1", *native.BASE_FLAGS, "-o", str(lib), str(src),
                    "-lm"], check=True, capture_output=True)
    return ca.external(name, str(lib))


def _code(fn: ca.Function) -> str:
    gen = ca.CodeGenerator("long_fn.c", {"with_header": False})
    gen.add(fn)
    return gen.dump()


@needs_compiler
@pytest.mark.parametrize("per_piece", [7, 100, 1000])
def test_a_split_function_gives_the_same_numbers_bit_for_bit(tmp_path, per_piece):
    fn = _long_function(3000, seed=per_piece)
    code = _code(fn)
    split = split_functions(code, per_piece=per_piece)
    pieces = split.count("static __attribute__((noinline)) void")
    n_statements = fn.n_instructions()
    assert pieces >= n_statements // per_piece - 1 and pieces > 1
    whole = _compiled(code, "long_fn", tmp_path, "whole")
    parts = _compiled(split, "long_fn", tmp_path, f"split{per_piece}")
    rng = np.random.default_rng(1)
    for _ in range(5):
        args = [rng.uniform(-2, 2, 8), rng.uniform(-2, 2, 3)]
        ref = [np.asarray(v) for v in fn.call(args)]
        for lib in (whole, parts):
            got = [np.asarray(v) for v in lib.call(args)]
            assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(ref, got,
                                                                            strict=True))


def test_a_short_or_unknown_body_is_left_as_generated():
    fn = _long_function(50, seed=3)
    code = _code(fn)
    assert split_functions(code, per_piece=10_000) == code        # short enough
    # a statement of another form (a loop): the function compiled as generated
    head = code.index("static int casadi_f0(")
    body = code.index("{", head) + 1
    odd = code[:body] + "\n  for (int i=0; i<1; ++i) {}" + code[body:]
    assert split_functions(odd, per_piece=5) == odd
    assert split_functions(code, per_piece=5) != code
