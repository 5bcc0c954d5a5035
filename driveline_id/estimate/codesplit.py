"""CasADi's generated C for an SX function, its body split into small functions, so that
the compiler's optimiser takes time in proportion to the function's length.

CasADi writes an SX algorithm as one C function: a list of local variables and one
statement per instruction. An optimising compiler's register allocation grows faster
than such a straight-line body: at -O1 the propeller shaft's Hessian block (77 025
instructions) took 26.5 s to compile in one piece, 6.6 s in pieces of 500 statements,
and ran as fast (46 ms against 49 ms over 1 199 intervals; 153 ms unoptimised).

Each piece is a function of its own (not inlined) that reads the locals it needs from
a work array, computes its statements on locals, and writes back those a later piece
reads. The statements keep their order and their operations, so the split function
gives the same numbers bit for bit. A body of any other form than CasADi's
straight-line one is left as it is.
"""

from __future__ import annotations

import re

#: statements per piece (measured on the propeller shaft's Hessian block at -O1:
#: 500 compiled in 6.6 s, 1 000 in 7.0 s, 2 000 in 8.3 s, run times within 8 %)
STATEMENTS_PER_PIECE = 500

#: the head of a function CasADi generates for an SX algorithm
_HEAD = re.compile(r"static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
                   r"casadi_int\* iw, casadi_real\* w, int mem\) \{\n")
_END = "\n  return 0;\n}\n"
_DECLARATION = re.compile(r"  casadi_real a\d+(, a\d+)*;")
#: a statement: a local set from an expression of locals, inputs and numbers, or an
#: output set from a local
_ASSIGN = re.compile(r"  (a\d+)=([^;{}]*);")
_OUTPUT = re.compile(r"  if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=(a\d+);")
_LOCAL = re.compile(r"\ba\d+\b")


def split_functions(code: str, per_piece: int = STATEMENTS_PER_PIECE) -> str:
    """``code`` (a file CasADi generated) with the body of every straight-line function
    longer than ``per_piece`` statements split into pieces of that many (module
    docstring); other functions unchanged."""
    out, pos = [], 0
    for head in _HEAD.finditer(code):
        end = code.find(_END, head.end())
        if end < 0 or head.start() < pos:
            continue
        split = _split_body(head.group(1), code[head.end():end], per_piece)
        if split is None:
            continue
        pieces, body = split
        out += [code[pos:head.start()], pieces, code[head.start():head.end()], body]
        pos = end
    out.append(code[pos:])
    return "".join(out)


def _split_body(name: str, body: str, per_piece: int) -> tuple[str, str] | None:
    """The pieces of one function body and the body that calls them, or None (not a
    straight-line body, or short enough as it is)."""
    statements: list[str] = []
    defined: list[str | None] = []          # the local each statement sets (None: output)
    reads: list[list[str]] = []
    for line in body.split("\n"):
        if not line.strip() or _DECLARATION.fullmatch(line):
            continue
        m = _ASSIGN.fullmatch(line)
        if m is not None:
            defined.append(m.group(1))
            reads.append(_LOCAL.findall(m.group(2)))
        else:
            m = _OUTPUT.fullmatch(line)
            if m is None:
                return None                 # another form: compiled as generated
            defined.append(None)
            reads.append([m.group(1)])
        statements.append(line)
    n = len(statements)
    if n <= per_piece:
        return None
    bounds = [*range(0, n, per_piece), n]
    # the locals live at each boundary: read after it before being set again
    live_at: dict[int, set[str]] = {n: set()}
    live: set[str] = set()
    boundary = len(bounds) - 2
    for i in range(n - 1, -1, -1):
        if defined[i] is not None:
            live.discard(defined[i])
        live.update(reads[i])
        if i == bounds[boundary]:
            live_at[i] = set(live)
            boundary -= 1
    # each local its slot in the work array (CasADi's own numbering)
    n_locals = 1 + max(int(v[1:]) for r in [defined, *reads] for v in r if v is not None)
    pieces, calls = [], []
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        used, setting = set(), set()
        for i in range(a, b):
            used.update(reads[i])
            if defined[i] is not None:
                used.add(defined[i])
                setting.add(defined[i])
        piece = f"{name}_piece{k}"
        local = ", ".join(sorted(used))
        loads = "".join(f"  {v}=work[{int(v[1:])}];\n" for v in sorted(live_at[a] & used))
        stores = "".join(f"  work[{int(v[1:])}]={v};\n" for v in sorted(live_at[b] & setting))
        pieces.append(
            f"static __attribute__((noinline)) void {piece}(const casadi_real** arg, "
            f"casadi_real** res, casadi_real* restrict work) {{\n"
            f"  casadi_real {local};\n{loads}" + "\n".join(statements[a:b]) + f"\n{stores}}}\n\n")
        calls.append(f"  {piece}(arg, res, work);")
    return "".join(pieces), f"  casadi_real work[{n_locals}];\n" + "\n".join(calls)
