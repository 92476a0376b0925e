"""A formula (positive normal form) -> the tables the fixed interpreter (interp.py) runs: exact
robustness at time 0 with its critical predicate and time, for a batch of traces.

Same semantics as the torch traversal with the critical algebra (semantics/robustness.py): a
meet keeps the smaller value, a join the larger; ties go to the earliest time, then the lowest
predicate id.  That selection is a total order, so a plain loop over a window gives the same
answer as the torch reduction tree; until/release are evaluated as the table brackets them.

Nothing here is generated code, so a new spec costs no compilation:

* the temporal structure is a post-order *node table*; work is demand-driven (each node is
  evaluated only on the times its parent reads, the root only at time 0);
* every predicate is a small postfix *program* over signal vectors (`lhs - rhs` or `rhs - lhs`),
  executed with the same IEEE operations in the same order as the torch evaluation, so the values
  are bit for bit those of `semantics.robustness` (elementary functions such as sin or tanh come
  from libm here and may differ from torch's in the last ulp).
"""

from __future__ import annotations

import numpy as np

from ..errors import Unsupported
from ..spec import ast as A

KIND = {A.Pred: 0, A.Const: 1, A.And: 2, A.Or: 3, A.Always: 4, A.Eventually: 5, A.Until: 6,
        A.Release: 7, A.Once: 8, A.Historically: 9, A.Since: 10, A.Trigger: 11}

# predicate program opcodes (interp.pred_matrix)
SIG, CONST, NEG, ADD, SUB, MUL, DIV, SQUARE, POW, MIN, MAX = range(11)
FUNCS = ("abs", "sqrt", "exp", "log", "sin", "cos", "tan", "tanh", "floor", "ceil", "sign",
         "wrap")  # opcode 11 + i
ATAN2, MOD = 40, 41  # binary functions (interp: op >= 40)
BINOPS = {"+": ADD, "-": SUB, "*": MUL, "/": DIV}


def node_table(formula: A.Formula):
    """(table arrays, predicates in id order, buffer size) for `formula`'s post-order traversal.

    Row fields: kind, arg (predicate id / constant sign / until's and the past operators' a), win
    (window width / until's and the past operators' b), start and length (the times the node is
    evaluated on), off (its slice of the buffers) and its children.  A past operator's children
    start at step max(0, start - b): steps before 0 do not exist.
    """
    rows: list[dict] = []
    preds: list[A.Pred] = []
    total = [0]

    def visit(f, start: int, length: int) -> int:
        if type(f) not in KIND:
            raise Unsupported(f"no compiled evaluator for {type(f).__name__}")
        row = {"kind": KIND[type(f)], "arg": 0, "win": 1, "start": start, "length": length, "kids": []}
        if isinstance(f, A.Pred):
            row["arg"] = len(preds)  # ids in traversal order, as the torch traversal numbers them
            preds.append(f)
        elif isinstance(f, A.Const):
            row["arg"] = 1 if f.value else -1
        elif isinstance(f, (A.And, A.Or)):
            row["kids"] = [visit(c, start, length) for c in f.args]
        elif isinstance(f, (A.Until, A.Release)):
            row["arg"], row["win"] = f.a, f.b
            row["kids"] = [visit(f.left, start, length + f.b), visit(f.right, start, length + f.b)]
        elif isinstance(f, A.PAST):
            row["arg"], row["win"] = f.a, f.b
            lo = max(0, start - f.b)
            upto = max(lo, start + length - f.a)  # the operand is read on [lo, upto)
            if isinstance(f, (A.Once, A.Historically)):
                row["kids"] = [visit(f.arg, lo, upto - lo)]
            else:  # left on [k-b, k], right on [k-b, k-a]
                row["kids"] = [visit(f.left, lo, start + length - lo), visit(f.right, lo, upto - lo)]
        else:
            w = f.b - f.a + 1
            row["win"] = w
            row["kids"] = [visit(f.arg, start + f.a, length + w - 1)]
        row["off"] = total[0]
        total[0] += length
        rows.append(row)
        return len(rows) - 1

    visit(formula, 0, 1)
    children, cstart, ccount = [], [], []
    for r in rows:
        cstart.append(len(children))
        ccount.append(len(r["kids"]))
        children.extend(r["kids"])
    i64 = lambda xs: np.array(xs, dtype=np.int64)  # noqa: E731
    table = (i64([r["kind"] for r in rows]), i64([r["arg"] for r in rows]), i64([r["win"] for r in rows]),
             i64([r["start"] for r in rows]), i64([r["length"] for r in rows]), i64([r["off"] for r in rows]),
             i64(cstart), i64(ccount), i64(children or [0]))
    return table, preds, total[0]


def _leaf(e: A.Expr, names: list[str], consts: list) -> tuple[int, int] | None:
    """(source, index) of an operand read in place -- 1: signal, 2: constant -- else None."""
    if isinstance(e, A.Var):
        return 1, names.index(e.name)
    if isinstance(e, A.Num):
        consts.append(float(e.value))
        return 2, len(consts) - 1
    return None


def _emit(e: A.Expr, names: list[str], code: list, consts: list) -> int:
    """Append e's postfix code; returns the stack depth it needs.  A binary operation whose right
    operand is a signal or a constant reads it in place (one pass over the vectors, not three)."""
    if isinstance(e, A.Num):
        consts.append(float(e.value))
        code.append((CONST, 0, len(consts) - 1))
        return 1
    if isinstance(e, A.Var):
        code.append((SIG, 0, names.index(e.name)))
        return 1
    if isinstance(e, A.Neg):
        d = _emit(e.arg, names, code, consts)
        code.append((NEG, 0, 0))
        return d
    if isinstance(e, A.BinOp):
        if e.op == "^" and isinstance(e.right, A.Num) and e.right.value == 2.0:
            d = _emit(e.left, names, code, consts)  # x * x, as torch.pow(x, 2) computes it
            code.append((SQUARE, 0, 0))
            return d
        return _binary(BINOPS.get(e.op, POW), e.left, e.right, names, code, consts)
    if isinstance(e, A.Call):
        if e.fn == "clip":  # min(max(x, lo), hi), as every backend computes it
            x, lo, hi = e.args
            return _emit(A.Call("min", (A.Call("max", (x, lo)), hi)), names, code, consts)
        if e.fn in ("atan2", "mod"):
            return _binary(ATAN2 if e.fn == "atan2" else MOD, e.args[0], e.args[1], names, code, consts)
        if e.fn in ("min", "max"):
            op = MIN if e.fn == "min" else MAX
            depth = _emit(e.args[0], names, code, consts)
            for a in e.args[1:]:  # left to right, as the torch backend reduces
                depth = max(depth, _operand(op, a, names, code, consts))
            return depth
        if e.fn not in FUNCS:
            raise Unsupported(f"no compiled evaluator for function {e.fn}")
        d = _emit(e.args[0], names, code, consts)
        code.append((11 + FUNCS.index(e.fn), 0, 0))
        return d
    raise Unsupported(f"no compiled evaluator for {type(e).__name__}")


def _operand(op: int, right: A.Expr, names, code, consts) -> int:
    """Apply `op` between the stack top and `right`; returns the extra depth needed."""
    leaf = _leaf(right, names, consts)
    if leaf is not None:
        code.append((op, *leaf))
        return 1
    d = _emit(right, names, code, consts)
    code.append((op, 0, 0))
    return 1 + d


def _binary(op: int, left, right, names, code, consts) -> int:
    d1 = _emit(left, names, code, consts)
    return max(d1, _operand(op, right, names, code, consts))


def predicate_programs(preds: list[A.Pred], names: list[str]):
    """(code [n_ops, 3] int64: opcode, operand source, index; constants float64; per-predicate
    start offsets; max stack depth)."""
    code: list[tuple[int, int, int]] = []
    consts: list[float] = []
    starts = [0]
    depth = 1
    for p in preds:
        first, second = (p.lhs, p.rhs) if p.op in (">=", ">") else (p.rhs, p.lhs)
        depth = max(depth, _binary(SUB, first, second, names, code, consts))
        starts.append(len(code))
    return (np.array(code or [(0, 0, 0)], dtype=np.int64).reshape(-1, 3), np.array(consts or [0.0]),
            np.array(starts, dtype=np.int64), depth)


def predicate_ranges(table, n_pred: int, steps: int):
    """[lo, hi) of the steps each predicate is read on (a leaf's start and length)."""
    kind, arg, _, start, length = table[:5]
    lo = np.full(max(n_pred, 1), steps, dtype=np.int64)
    hi = np.zeros(max(n_pred, 1), dtype=np.int64)
    for i in range(kind.shape[0]):
        if kind[i] == 0:
            lo[arg[i]] = min(lo[arg[i]], start[i])
            hi[arg[i]] = max(hi[arg[i]], start[i] + length[i])
    return lo, hi
