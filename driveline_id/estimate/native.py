"""SX functions evaluated many times as compiled C: the shooting intervals' derivative
blocks and the Kalman predictor's step.

CasADi evaluates an SX function in its virtual machine at about 5 ns per instruction;
the same algorithm compiled by a C compiler runs several times faster. A fit evaluates
the interval Jacobian, gradient and Gauss-Newton Hessian once per IPOPT iteration over
every interval, and a noise fit the predictor's step and its reverse sweep once per
likelihood over every grid step, so these are compiled when a C compiler is found.

A compiled function is reused for every log whose interval has the same algorithm: each
numeric constant of the algorithm (the log's scales and weights, the gear ratios, the
step length, a fixed parameter's value) is lifted into an input, so the C code depends
only on the sequence of operations (the model's structure, its integrator sub-steps and
samples per interval) and is compiled once per structure, then cached on disk
(:func:`cache_dir`). The lifted function performs the same operations in the same order,
and the compiler is told not to fuse or reorder floating-point operations, so a fit gives
the same result bit for bit as in the virtual machine; a library enters the cache only
after giving the virtual machine's numbers bit for bit at a test point (:func:`_agrees`).

A library is optimised (-O2) when its functions are small enough for the optimiser to be
quick (:data:`OPTIMISE_MAX_INSTRUCTIONS`), lightly optimised (-O1) up to
:data:`LIGHT_OPTIMISE_MAX_INSTRUCTIONS`, its functions' bodies split into pieces that
the optimiser takes in linear time (:mod:`.codesplit`), else compiled unoptimised
(:func:`optimisation`); until a lightly optimised library has paid for its compilation,
the unoptimised one, two to four times cheaper to compile, serves in its place. A compilation
costs far more than one evaluation (0.06-0.15 ms per instruction against 5 ns per
instruction and interval), so a structure is compiled once the virtual-machine
time spent on it, summed over the runs that used it (kept beside the cache), would have
paid for its compilation: a renting-or-buying rule that never spends more than twice the
better of the two (given the costs' estimates). A 60 s log at 100 Hz compiles its
derivative blocks on its structure's second fit (its simulation, evaluated twice per
iteration, on the first), a 600 s log on its first; a diagnosis, which refits each
candidate many times, early.

A structure compiled before is recognised without printing its algorithm
(:func:`_recognise`): the library recorded for its signature must give its numbers bit
for bit at random inputs.

Without a compiler (or with ``DRVID_NATIVE=0``), or when a compilation fails, the virtual
machine evaluates the blocks as before.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import platform
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

import casadi as ca
import numpy as np

from .codesplit import split_functions

_log = logging.getLogger(__name__)

#: the compiler's flags: position independent, and no floating-point contraction (an FMA
#: rounds once where the virtual machine rounds twice) ...
BASE_FLAGS = ("-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")
#: ... optimised (-O2) for a library whose largest function has at most this many
#: instructions: the optimiser's time grows faster than the function (at -O2
#: model1 with the sensor lag's Hessian block, 6 847 instructions, compiled in 0.9 s and
#: runs 5x faster than the virtual machine; the propeller shaft's Jacobian, 46 755, took
#: 65 s, at -O0 4.1 s, and then runs 2-3x faster)
OPTIMISE_MAX_INSTRUCTIONS = 8000
#: ... and lightly optimised (-O1), in pieces (:mod:`.codesplit`), up to this many: -O1
#: keeps the values in registers, which is most of -O2's gain; in one piece its register
#: allocation grew about quadratically with the function (12 288 instructions compiled in
#: 2.3 s, 27 186 in 13.8 s, 77 025 in 26.5 s), in pieces linearly (77 025 in 6.6-7.0 s,
#: 46 773 in 8.6 s, 66 413 in 7.6 s; each 2.4-3.0x faster than at -O0); beyond this
#: many the compiler's memory, not its time, is the limit
LIGHT_OPTIMISE_MAX_INSTRUCTIONS = 400000
#: a compilation that takes longer is abandoned (the virtual machine is used) [s]
COMPILE_TIMEOUT_S = 300.0
#: functions with fewer instructions stay in the virtual machine: too small to gain
MIN_INSTRUCTIONS = 500
#: the virtual machine's time per SX instruction, and the compiler's per instruction of
#: the functions compiled, optimised and not [s] (measured; they time a compilation
#: against the evaluations it saves, and change no result)
VM_S_PER_INSTRUCTION = 5e-9
#: ... and unoptimised compiled code's (2.0-2.6 ns measured on Hessian blocks of
#: 12 000-64 000 instructions)
UNOPTIMISED_S_PER_INSTRUCTION = 2.4e-9
COMPILE_S_PER_INSTRUCTION = 1.5e-4
COMPILE_S_PER_INSTRUCTION_UNOPTIMISED = 6e-5
#: block evaluations a fit is expected to make (one per IPOPT iteration)
EXPECTED_CALLS = 15

_loaded: dict[str, ca.Function] = {}         # key -> compiled function, this process
#: the compiled functions this process uses, found again without their printout
#: (:func:`_recognise`): signature -> [(key, positions of the constants, function)]
_recognised: dict[tuple, list[tuple[str, list[int], ca.Function]]] = {}
#: structures kept per signature (a diagnosis meets 1-3)
RECOGNISED_KEPT = 4
#: the ranges of the inputs at which a recognised function must give its compiled
#: function's numbers bit for bit: both signs, and near zero (the branches of a
#: backlash or a clutch knee)
RECOGNISE_RANGES = ((0.5, 1.5), (-1.5, -0.5), (-1e-3, 1e-3))
_failed: set[str] = set()                    # keys whose compilation failed here
_rent: dict[str, float] = {}                 # key -> virtual-machine seconds, this process
_lock = threading.Lock()


def native_enabled() -> bool:
    """Whether compiled blocks are used: ``DRVID_NATIVE`` is not ``0`` and a C compiler
    is found (:func:`compiler`)."""
    if os.environ.get("DRVID_NATIVE", "").strip().lower() in ("0", "no", "false", "off"):
        return False
    return compiler() is not None


def compiler() -> str | None:
    """The C compiler: ``CC`` if set, else ``cc`` or ``gcc`` on the PATH (None: none)."""
    cc = os.environ.get("CC", "").strip()
    if cc:
        return shutil.which(cc)
    return shutil.which("cc") or shutil.which("gcc")


def cache_dir() -> Path:
    """Where compiled blocks are kept: ``DRVID_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/drvid/native`` (``~/.cache/drvid/native``)."""
    env = os.environ.get("DRVID_CACHE_DIR", "").strip()
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base) / "drvid" / "native"


#: a line of CasADi's printout of an SX algorithm that sets a constant ("@3 = 0.25;"),
#: not an input ("@1 = input[0][2];")
_CONSTANT_LINE = re.compile(r"@\d+ = [^@\[\]]*;")


class _Algorithm:
    """An SX function's instructions: operation codes, operands and results, and the
    numeric constants in the order they occur.

    The cache key and the constants come from CasADi's printout of the algorithm (one
    call, one line per instruction naming its operation and operands): reading the
    instructions one by one costs about 1 us per call, three calls per instruction, a
    diagnosis about 4 million. The instructions are read one by one only to compile
    (:func:`lift_constants`), which checks that the printout placed the constants where
    the instructions have them."""

    def __init__(self, fn: ca.Function) -> None:
        self._fn = fn
        self._ops: list[int] | None = None
        self._operands: tuple[list, list] | None = None
        lines = fn.str(True).splitlines()
        head = lines.index("Algorithm:") + 1 if "Algorithm:" in lines else 0
        body = lines[head:] if head else []
        if len(body) == fn.n_instructions():
            # (the string tests first: they pass over most lines faster than the pattern)
            self.constant_at = [k for k, line in enumerate(body)
                                if "[" not in line and line.count("@") == 1
                                and _CONSTANT_LINE.fullmatch(line)]
            for k in self.constant_at:
                body[k] = ""
            self._structure = "\n".join(body).encode()
        else:                    # a printout of another form: the instructions themselves
            self.constant_at = [k for k, op in enumerate(self.ops) if op == ca.OP_CONST]
            self._structure = repr((self.ops, self.args, self.res)).encode()
        self.constants = np.array([fn.instruction_constant(k) for k in self.constant_at],
                                  dtype=float)

    @property
    def ops(self) -> list[int]:
        if self._ops is None:
            self._ops = [self._fn.instruction_id(k) for k in range(self._fn.n_instructions())]
        return self._ops

    @property
    def args(self) -> list:
        return self._read_operands()[0]

    @property
    def res(self) -> list:
        return self._read_operands()[1]

    def _read_operands(self) -> tuple[list, list]:
        if self._operands is None:
            fn = self._fn
            n = fn.n_instructions()
            self._operands = ([fn.instruction_input(k) for k in range(n)],
                              [fn.instruction_output(k) for k in range(n)])
        return self._operands

    def key(self) -> str:
        """A digest of everything the lifted function's C code depends on: the algorithm
        without its constants' values (the printout, each constant's line emptied)."""
        fn = self._fn
        h = hashlib.sha256()
        for part in (ca.__version__, platform.machine(), " ".join(BASE_FLAGS), fn.name(),
                     str(fn.sz_w()), str(fn.n_instructions())):
            h.update(part.encode())
        for i in range(fn.n_in()):
            h.update(fn.sparsity_in(i).serialize().encode())
        for i in range(fn.n_out()):
            h.update(fn.sparsity_out(i).serialize().encode())
        h.update(self._structure)
        return h.hexdigest()[:32]


def lift_constants(fn: ca.Function, alg: _Algorithm | None = None) -> ca.Function:
    """``fn`` with its numeric constants as a last input ``c``: the same operations in
    the same order, so ``lifted(*args, constants)`` equals ``fn(*args)`` bit for bit.

    Raises
    ------
    ValueError
        An instruction this rewrite does not know (more than two operands), or the
        printout's constants are not where the instructions have them.
    """
    alg = alg or _Algorithm(fn)
    if alg.constant_at != [k for k, op in enumerate(alg.ops) if op == ca.OP_CONST]:
        raise ValueError(f"{fn.name()}: its printout does not show the constants where "
                         "its instructions have them")
    c = ca.SX.sym("c", len(alg.constants))
    ins = [ca.SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    outs = [[ca.SX(0.0)] * fn.nnz_out(i) for i in range(fn.n_out())]
    w: list = [None] * fn.sz_w()
    n_const = 0
    for op, a, r in zip(alg.ops, alg.args, alg.res, strict=True):
        if op == ca.OP_CONST:
            w[r[0]] = c[n_const]
            n_const += 1
        elif op == ca.OP_INPUT:
            w[r[0]] = ins[a[0]].nz[a[1]]
        elif op == ca.OP_OUTPUT:
            outs[r[0]][r[1]] = w[a[0]]
        elif len(a) == 1:
            w[r[0]] = ca.SX.unary(op, w[a[0]])
        elif len(a) == 2:
            w[r[0]] = ca.SX.binary(op, w[a[0]], w[a[1]])
        else:
            raise ValueError(f"{fn.name()}: operation {op} with {len(a)} operands")
    res = [ca.SX(fn.sparsity_out(i), ca.vertcat(*outs[i])) if outs[i]
           else ca.SX(fn.sparsity_out(i)) for i in range(fn.n_out())]
    return ca.Function(fn.name(), [*ins, c], res, [*fn.name_in(), "c"], fn.name_out())


#: the part of a library's cache key that names its optimisation (-O2 and -O0 keep the
#: tags they had when they were the only two, so that their cached libraries stay valid)
_LEVEL_TAG = {"-O2": "True", "-O1": "-O1", "-O0": "False"}


def optimisation(n_instructions: int) -> str:
    """The compiler's optimisation flag for a library whose largest function has
    ``n_instructions``: -O2, -O1 or -O0 (:data:`OPTIMISE_MAX_INSTRUCTIONS`,
    :data:`LIGHT_OPTIMISE_MAX_INSTRUCTIONS`)."""
    if n_instructions <= OPTIMISE_MAX_INSTRUCTIONS:
        return "-O2"
    return "-O1" if n_instructions <= LIGHT_OPTIMISE_MAX_INSTRUCTIONS else "-O0"


def compile_seconds(n_instructions: int, level: str) -> float:
    """The estimated time [s] to compile ``n_instructions`` at optimisation ``level``
    (-O1 in pieces: in proportion to the instructions, like the others)."""
    if level == "-O0":
        return n_instructions * COMPILE_S_PER_INSTRUCTION_UNOPTIMISED
    return n_instructions * COMPILE_S_PER_INSTRUCTION


def _library_key(digest: str, level: str) -> str:
    return hashlib.sha256(f"{digest}{_LEVEL_TAG[level]}".encode()).hexdigest()[:32]


def _cached(key: str, name: str) -> ca.Function | None:
    """The compiled function ``key``, loaded in this process or from the cache."""
    with _lock:
        ext = _loaded.get(key)
    return ext if ext is not None else _load(key, name)


def _unavailable(key: str) -> bool:
    """Whether library ``key`` is not to be compiled: its compilation failed in this
    process, or timed out in any (:data:`COMPILE_TIMEOUT_S`; it would again)."""
    return key in _failed or _timeout_mark(key).is_file()


def _timeout_mark(key: str) -> Path:
    return cache_dir() / f"drvid_{key}.timeout"


def native_functions(fns: Sequence[ca.Function], n_intervals: int,
                     calls: int | Sequence[int] = EXPECTED_CALLS, reverse: bool = False
                     ) -> list[tuple[ca.Function, np.ndarray] | None]:
    """Per SX function of ``fns``: its compiled lifted form and the constants to pass as
    its last input, or None where the virtual machine evaluates it (compiled blocks
    disabled or unavailable, the function too small or not yet worth compiling, its
    compilation failed).

    Each function is to be evaluated ``calls`` times (one count, or one per function)
    over ``n_intervals`` intervals.
    One not in the cache is compiled when the virtual-machine time spent on its
    structure so far, this use included, reaches its compilation time (module
    docstring), and a lightly optimised one when that time, the unoptimised library's
    included, reaches its own; those compiled run in parallel. With ``reverse`` each is
    compiled with its reverse derivative (one adjoint; :func:`_with_reverse`), which
    CasADi then uses to differentiate it.
    """
    out: list[tuple[ca.Function, np.ndarray] | None] = [None] * len(fns)
    if not native_enabled():
        return out
    todo: list[tuple[int, str, list[ca.Function], np.ndarray, str]] = []
    final: dict[int, _Algorithm] = {}       # the functions compiled at their own level
    per_fn = [calls] * len(fns) if isinstance(calls, int) else list(calls)
    for i, fn in enumerate(fns):
        if fn.n_instructions() < MIN_INSTRUCTIONS:
            continue
        if not reverse:
            out[i] = _recognise(fn)
            if out[i] is not None:
                continue
        parts = [fn, fn.reverse(1)] if reverse else [fn]
        algs = [_Algorithm(f) for f in parts]
        n = sum(f.n_instructions() for f in parts)
        level = optimisation(max(f.n_instructions() for f in parts))
        digest = "".join(a.key() for a in algs)
        constants = np.concatenate([a.constants for a in algs])
        key, key_o0 = _library_key(digest, level), _library_key(digest, "-O0")
        blocked = _unavailable(key)
        ext = None if blocked else _cached(key, fn.name())
        if ext is not None:
            out[i] = (ext, constants)
            if not reverse:
                _remember(fn, algs[0], key, ext)
            continue
        # until a lightly optimised library has paid for its compilation, the
        # unoptimised one (several times cheaper to compile: 2-8x, against 2.5x at the
        # sizes -O2 takes) serves, and its time counts towards it
        staged = level == "-O1" and not _unavailable(key_o0)
        fallback = _cached(key_o0, fn.name()) if staged else None
        uses = per_fn[i] * n_intervals * n
        spent = uses * (UNOPTIMISED_S_PER_INSTRUCTION if fallback is not None
                        else VM_S_PER_INSTRUCTION)
        if not blocked and _add_rent(key, spent) >= compile_seconds(n, level):
            buy = (key, level)
        elif fallback is not None:
            out[i] = (fallback, constants)
            continue
        elif staged and \
                _add_rent(key_o0, uses * VM_S_PER_INSTRUCTION) >= compile_seconds(n, "-O0"):
            buy = (key_o0, "-O0")
        else:
            continue
        try:
            lifted = [lift_constants(f, a) for f, a in zip(parts, algs, strict=True)]
            if buy[0] == key and not reverse:
                final[i] = algs[0]
            todo.append((i, buy[0], _with_reverse(*lifted) if reverse else lifted,
                         constants, buy[1]))
        except ValueError as exc:         # not an algorithm this rewrite knows
            _log.info("%s stays in the virtual machine: %s", fn.name(), exc)
            _failed.update((key, key_o0))
    if todo:
        _compile_into(out, todo, fns, reverse, final)
    return out


def _compile_into(out: list, todo: list, fns: Sequence[ca.Function], reverse: bool,
                  final: dict[int, _Algorithm]) -> None:
    """Compile :func:`native_functions`'s ``todo`` and enter each library that compiled
    into ``out``; those at their own level (``final``) are kept for :func:`_recognise`."""
    compiled = _compile([(key, lib, fns[i].name(), opt,
                          partial(_agrees, fns[i], consts, reverse))
                         for i, key, lib, consts, opt in todo])
    for (i, todo_key, _, consts, _), ext in zip(todo, compiled, strict=True):
        if ext is not None:
            out[i] = (ext, consts)
            if i in final:                 # not the unoptimised stand-in
                _remember(fns[i], final[i], todo_key, ext)


def _signature(fn: ca.Function) -> tuple:
    """What :func:`_recognise` tells structures apart by before it evaluates them: the
    name, the instructions, the work vector, the inputs' and outputs' shapes."""
    return (fn.name(), fn.n_instructions(), fn.sz_w(),
            tuple((fn.size1_in(j), fn.size2_in(j), fn.nnz_in(j)) for j in range(fn.n_in())),
            tuple((fn.size1_out(j), fn.size2_out(j), fn.nnz_out(j))
                  for j in range(fn.n_out())))


def _recognise(fn: ca.Function) -> tuple[ca.Function, np.ndarray] | None:
    """A compiled function already used for ``fn``'s structure, with ``fn``'s
    constants, found without printing ``fn``'s algorithm (the printout, about 1.5 us per
    instruction, was a tenth of a diagnosis's NLP construction): one of the same
    signature, in this process or recorded beside the cache (:func:`_remember`), whose
    constants' positions are constants in ``fn`` too and which, given their values,
    gives ``fn``'s outputs bit for bit at random inputs in each of
    :data:`RECOGNISE_RANGES` (finite in the first). None: not recognised (the cache key
    is computed from the printout)."""
    sig = _signature(fn)
    with _lock:
        known = list(_recognised.get(sig, ()))
    for _, constant_at, ext in reversed(known):
        hit = _given_constants(fn, constant_at, ext)
        if hit is not None:
            return hit
    in_process = {key for key, _, _ in known}
    for key, constant_at in reversed(_records(sig)):
        ext = None if key in in_process or _unavailable(key) else _cached(key, fn.name())
        hit = _given_constants(fn, constant_at, ext) if ext is not None else None
        if hit is not None:
            _keep(sig, key, constant_at, ext)
            return hit
    return None


def _given_constants(fn: ca.Function, constant_at: list[int], ext: ca.Function
                     ) -> tuple[ca.Function, np.ndarray] | None:
    """(``ext``, ``fn``'s constants at ``constant_at``) if ``ext`` given them is ``fn``
    (:func:`_recognise`), else None."""
    if any(fn.instruction_id(k) != ca.OP_CONST for k in constant_at):
        return None
    constants = np.array([fn.instruction_constant(k) for k in constant_at], dtype=float)
    if all(_agrees(fn, constants, False, ext, low, high, finite=n == 0)
           for n, (low, high) in enumerate(RECOGNISE_RANGES)):
        return ext, constants
    return None


def _remember(fn: ca.Function, alg: _Algorithm, key: str, ext: ca.Function) -> None:
    """Keep ``ext``, library ``key`` compiled for ``fn``'s structure, for
    :func:`_recognise`: in this process, and recorded beside the cache."""
    sig = _signature(fn)
    _keep(sig, key, list(alg.constant_at), ext)
    records = _records(sig)
    if any(k == key for k, _ in records):
        return
    records = [*records, (key, list(alg.constant_at))][-RECOGNISED_KEPT:]
    _write_beside_cache(_record_path(sig),
                        "".join(f"{k} {' '.join(map(str, at))}\n" for k, at in records))


def _keep(sig: tuple, key: str, constant_at: list[int], ext: ca.Function) -> None:
    with _lock:
        known = [k for k in _recognised.get(sig, []) if k[0] != key]
        known.append((key, constant_at, ext))
        _recognised[sig] = known[-RECOGNISED_KEPT:]


def _record_path(sig: tuple) -> Path:
    digest = hashlib.sha256(f"{ca.__version__} {platform.machine()} {sig!r}".encode())
    return cache_dir() / f"drvid_{digest.hexdigest()[:32]}.structures"


def _records(sig: tuple) -> list[tuple[str, list[int]]]:
    """The libraries recorded for signature ``sig``: (key, positions of the constants)."""
    try:
        lines = _record_path(sig).read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        with contextlib.suppress(ValueError):        # a line of another form: skipped
            key, *at = line.split()
            out.append((key, [int(k) for k in at]))
    return out


def _agrees(fn: ca.Function, constants: np.ndarray, reverse: bool,
            compiled: ca.Function, low: float = 0.5, high: float = 1.5,
            finite: bool = False) -> bool:
    """Whether ``compiled`` (its constants last) gives ``fn``'s outputs, and with
    ``reverse`` its reverse derivative's, bit for bit at a point of random inputs in
    [``low``, ``high``] (with ``finite``, and finite ones)."""
    args, rng = _random_inputs(fn, low, high)
    c = ca.DM(constants)
    ref = fn.call(args)
    got = compiled.call([*args, c])
    if finite and not all(np.all(np.isfinite(np.asarray(r.nonzeros()))) for r in ref):
        return False
    if reverse:
        seeds = [ca.DM(fn.sparsity_out(j), rng.uniform(0.5, 1.5, fn.nnz_out(j)))
                 for j in range(fn.n_out())]
        ref = [*ref, *fn.reverse(1).call([*args, *ref, *seeds])]
        got = [*got, *compiled.reverse(1).call([*args, c, *got, *seeds])[:fn.n_in()]]
    return len(ref) == len(got) and all(
        np.array_equal(np.asarray(a.nonzeros()), np.asarray(b.nonzeros()), equal_nan=True)
        for a, b in zip(ref, got, strict=True))


def _random_inputs(fn: ca.Function, low: float, high: float
                   ) -> tuple[list[ca.DM], np.random.Generator]:
    """``fn``'s inputs drawn in [``low``, ``high``] by a generator of a fixed seed, and
    the generator after them; dense inputs of shapes drawn before are not converted
    again (CasADi's conversion, 60 us per input, was most of a recognition's check)."""
    rng = np.random.default_rng(2024)
    shapes = tuple((fn.size1_in(j), fn.size2_in(j), fn.nnz_in(j)) for j in range(fn.n_in()))
    key = (shapes, low, high)
    dense = all(a * b == nnz for a, b, nnz in shapes)
    values = [rng.uniform(low, high, nnz) for _, _, nnz in shapes]
    with _lock:
        hit = _inputs_drawn.get(key) if dense else None
    if hit is None:
        hit = [ca.DM(fn.sparsity_in(j), v) for j, v in enumerate(values)]
        if dense:
            with _lock:
                _inputs_drawn[key] = hit
    return hit, rng


#: the random inputs of :func:`_agrees` by shapes and range (the generator's seed fixed)
_inputs_drawn: dict[tuple, list[ca.DM]] = {}


def _with_reverse(lifted: ca.Function, lifted_reverse: ca.Function) -> list[ca.Function]:
    """A lifted function F(x, c) and ``adj1_F``, its reverse derivative as CasADi looks
    for it in a library: c holds the constants of F and then those of F's own reverse
    derivative (``lifted_reverse``, lifted from the reverse CasADi builds for the
    original function), so that the reverse sweep too performs the original's
    operations, bit for bit; the adjoint of c is zero (the constants are data)."""
    n_in, n_out = lifted.n_in() - 1, lifted.n_out()
    c_f = lifted.sparsity_in(n_in).nnz()
    c_r = lifted_reverse.sparsity_in(lifted_reverse.n_in() - 1).nnz()
    ins = [ca.SX.sym(lifted.name_in(j), lifted.sparsity_in(j)) for j in range(n_in)]
    c = ca.SX.sym("c", c_f + c_r)
    fwd = ca.Function(lifted.name(), [*ins, c], lifted(*ins, c[:c_f]),
                      [*lifted.name_in()], lifted.name_out())
    tmpl = fwd.reverse(1)
    args = [ca.SX.sym(tmpl.name_in(j), tmpl.sparsity_in(j)) for j in range(tmpl.n_in())]
    # the template's inputs: F's inputs, c, F's outputs, their adjoint seeds; the
    # original's reverse takes the same without c
    orig_args = [*args[:n_in], *args[n_in + 1: n_in + 1 + 2 * n_out]]
    for j, a in enumerate(orig_args):
        if a.sparsity() != lifted_reverse.sparsity_in(j):
            raise ValueError(f"{lifted.name()}: reverse input {j} has another shape")
    adj = lifted_reverse(*orig_args, args[n_in][c_f:])
    adj = adj if isinstance(adj, (list, tuple)) else [adj]
    outs = [*adj, ca.SX(tmpl.sparsity_out(n_in))]
    rev = ca.Function(tmpl.name(), args, outs, tmpl.name_in(), tmpl.name_out())
    return [fwd, rev]


def _library(key: str) -> Path:
    return cache_dir() / f"drvid_{key}.so"


def _add_rent(key: str, seconds: float) -> float:
    """Add ``seconds`` of virtual-machine time to structure ``key``'s account (kept in
    the cache folder; in this process only when it cannot be written) and return the
    total."""
    path = cache_dir() / f"drvid_{key}.rent"
    with _lock:
        try:
            spent = float(path.read_text())
        except (OSError, ValueError):
            spent = _rent.get(key, 0.0)
        spent += seconds
        _rent[key] = spent
        _write_beside_cache(path, repr(spent))
    return spent


def _write_beside_cache(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a file of this process and thread renamed over
    it (a reader never sees half a file); a cache that cannot be written stays as it is."""
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}")
        part.write_text(text)
        os.replace(part, path)


def _load(key: str, name: str) -> ca.Function | None:
    """The cached compiled function ``key`` (None: not in the cache)."""
    lib = _library(key)
    if not lib.is_file():
        return None
    try:
        ext = ca.external(name, str(lib))
    except RuntimeError as exc:               # a library this CasADi cannot use
        _log.info("compiled block %s not loaded (%s); it is compiled again", lib, exc)
        return None
    with _lock:
        _loaded[key] = ext
    return ext


def _compile(items: Sequence[tuple[str, list[ca.Function], str, str,
                                   Callable[[ca.Function], bool]]]
             ) -> list[ca.Function | None]:
    """Compile each library (key, its lifted functions, the name of the one returned,
    its optimisation flag, the check it must pass) into the cache, the compilers running at
    once. A library enters the cache only once its function has given the original's
    numbers bit for bit (:func:`_agrees`)."""
    cc = compiler()
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _log.info("no compiled blocks: cannot create %s (%s)", folder, exc)
        _failed.update(k for k, *_ in items)
        return [None] * len(items)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="drvid-cc-") as tmp:
        jobs = []
        for key, functions, name, level, check in items:
            src = Path(tmp) / f"drvid_{key}.c"
            gen = ca.CodeGenerator(src.name, {"with_header": False})
            for fn in functions:
                gen.add(fn)
            code = gen.dump()
            # -O1's optimiser in linear time: the long bodies in pieces (the same numbers)
            src.write_text(split_functions(code) if level == "-O1" else code)
            # written beside its final name, then renamed: a reader never sees half a file
            part = folder / f".drvid_{key}.{os.getpid()}.{threading.get_ident()}.so"
            flags = (level, *BASE_FLAGS)
            # in a session of its own: a timed-out compiler is stopped with the compiler
            # proper it runs (cc1), which otherwise holds the pipe open until it ends
            proc = subprocess.Popen([cc, *flags, "-o", str(part), str(src), "-lm"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    start_new_session=True)
            jobs.append((key, name, part, proc, check))
        results: list[ca.Function | None] = []
        for key, name, part, proc, check in jobs:
            try:
                _, err = proc.communicate(timeout=COMPILE_TIMEOUT_S)
                ok = proc.returncode == 0
            except subprocess.TimeoutExpired:
                if hasattr(os, "killpg"):
                    with contextlib.suppress(OSError):
                        os.killpg(proc.pid, signal.SIGKILL)
                else:
                    proc.kill()
                proc.communicate()
                ok, err = False, b"timed out"
                with contextlib.suppress(OSError):
                    _timeout_mark(key).touch()
            ext = None
            if ok:
                try:
                    ext = ca.external(name, str(part))
                    if check(ext):
                        os.replace(part, _library(key))
                        with _lock:
                            _loaded[key] = ext
                    else:
                        ext, err = None, b"its numbers differ from the virtual machine's"
                except (OSError, RuntimeError) as exc:
                    ext, err = None, str(exc).encode()
            if ext is None:
                part.unlink(missing_ok=True)
                _failed.add(key)
                _log.info("compiling %s failed (%s); the virtual machine evaluates it",
                          name, err.decode(errors="replace").strip()[:200])
            results.append(ext)
    _log.info("compiled %d libraries in %.2f s", len(items), time.perf_counter() - t0)
    return results
