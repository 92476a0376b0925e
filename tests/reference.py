"""A deliberately naive reference for DT-STL robustness, written straight from the semantics table.

Nothing here imports `stlsynth.semantics` (or torch): expressions are evaluated by recursion over
the expression AST with Python floats and `math`, formulas by plain loops over the time windows,
exactly as the table reads:

* `e1 >= e2`, `e1 > e2`: e1 - e2;  `e1 <= e2`, `e1 < e2`: e2 - e1
* not: negation; and: min; or: max; a -> b: max(-a, b); true: +inf; false: -inf
* always[a,b] p at k:      min_{k' in [k+a, k+b]} p(k')
* eventually[a,b] p at k:  max_{k' in [k+a, k+b]} p(k')
* p until[a,b] q at k:     max_{k' in [k+a, k+b]} min(q(k'), min_{k'' in [k, k')} p(k''))   (empty min: +inf)
* p release[a,b] q at k:   min_{k' in [k+a, k+b]} max(q(k'), max_{k'' in [k, k')} p(k''))   (empty max: -inf)
* once[a,b] p at k:        max_{k' in [k-b, k-a], k' >= 0} p(k')      (no such k': -inf)
* historically[a,b] p at k: min_{k' in [k-b, k-a], k' >= 0} p(k')     (no such k': +inf)
* p since[a,b] q at k:     max_{k' in [k-b, k-a], k' >= 0} min(q(k'), min_{k'' in (k', k]} p(k''))
* p trigger[a,b] q at k:   min_{k' in [k-b, k-a], k' >= 0} max(q(k'), max_{k'' in (k', k]} p(k''))

Only the AST node classes are imported from stlsynth (they are the input format).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from stlsynth.spec import ast as A

INF = float("inf")

Trace = Mapping[str, Sequence[float]]

# ---------------------------------------------------------------- expressions

_FUNCS = {
    "abs": lambda v: abs(v),
    "sqrt": math.sqrt,
    "exp": math.exp,
    "log": math.log,
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "tanh": math.tanh,
    "floor": lambda v: float(math.floor(v)),
    "ceil": lambda v: float(math.ceil(v)),
    "sign": lambda v: float((v > 0) - (v < 0)),
    "wrap": lambda v: math.pi - (math.pi - v) % (2 * math.pi),
}


def expr_value(e, trace: Trace, k: int) -> float:
    """Value of an arithmetic expression AST at time step k (Python floats)."""
    if isinstance(e, A.Num):
        return float(e.value)
    if isinstance(e, A.Var):
        return float(trace[e.name][k])
    if isinstance(e, A.Neg):
        return -expr_value(e.arg, trace, k)
    if isinstance(e, A.BinOp):
        l = expr_value(e.left, trace, k)
        r = expr_value(e.right, trace, k)
        if e.op == "+":
            return l + r
        if e.op == "-":
            return l - r
        if e.op == "*":
            return l * r
        if e.op == "/":
            return l / r
        if e.op == "^":
            return math.pow(l, r)
        raise ValueError(f"unknown operator {e.op!r}")
    if isinstance(e, A.Call):
        args = [expr_value(a, trace, k) for a in e.args]
        if e.fn == "min":
            return min(args)
        if e.fn == "max":
            return max(args)
        if e.fn == "atan2":
            return math.atan2(*args)
        if e.fn == "mod":
            return args[0] % args[1]
        if e.fn == "clip":
            return min(max(args[0], args[1]), args[2])
        (arg,) = args
        return float(_FUNCS[e.fn](arg))
    raise TypeError(f"not an expression: {e!r}")


def pred_value(p: A.Pred, trace: Trace, k: int) -> float:
    lhs = expr_value(p.lhs, trace, k)
    rhs = expr_value(p.rhs, trace, k)
    if p.op in (">=", ">"):
        return lhs - rhs
    if p.op in ("<=", "<"):
        return rhs - lhs
    raise ValueError(f"unknown comparison {p.op!r}")


# ------------------------------------------------------------------- formulas

def rob(f, trace: Trace, k: int = 0, _memo: dict | None = None, known: int | None = None,
        _positive: bool = True) -> float:
    """Robustness of formula AST `f` on `trace` (dict name -> list of floats) at step k.

    `known` = n: predicate values at steps >= n are unknown, +inf under an even number of
    negations and -inf under an odd number (the optimistic bound of online monitoring, leaf by
    leaf).  `_memo` only caches (sub-formula, k, polarity) -> value so nested windows stay cheap.
    """
    memo = {} if _memo is None else _memo
    key = (id(f), k, _positive)
    if key in memo:
        return memo[key]

    def r(g, j, flip: bool = False):
        return rob(g, trace, j, memo, known, _positive != flip)

    if isinstance(f, A.Pred):
        if known is not None and k >= known:
            out = INF if _positive else -INF
        else:
            out = pred_value(f, trace, k)
    elif isinstance(f, A.Const):
        out = INF if f.value else -INF
    elif isinstance(f, A.Not):
        out = -r(f.arg, k, flip=True)
    elif isinstance(f, A.And):
        out = min(r(g, k) for g in f.args)
    elif isinstance(f, A.Or):
        out = max(r(g, k) for g in f.args)
    elif isinstance(f, A.Implies):
        out = max(-r(f.left, k, flip=True), r(f.right, k))
    elif isinstance(f, A.Always):
        out = min(r(f.arg, j) for j in range(k + f.a, k + f.b + 1))
    elif isinstance(f, A.Eventually):
        out = max(r(f.arg, j) for j in range(k + f.a, k + f.b + 1))
    elif isinstance(f, A.Until):
        out = -INF
        for j in range(k + f.a, k + f.b + 1):
            inner = r(f.right, j)
            for i in range(k, j):  # [k, j): excludes j
                inner = min(inner, r(f.left, i))
            out = max(out, inner)
    elif isinstance(f, A.Release):
        out = INF
        for j in range(k + f.a, k + f.b + 1):
            inner = r(f.right, j)
            for i in range(k, j):  # [k, j): excludes j
                inner = max(inner, r(f.left, i))
            out = min(out, inner)
    elif isinstance(f, A.Once):
        out = max((r(f.arg, j) for j in _past(k, f)), default=-INF)
    elif isinstance(f, A.Historically):
        out = min((r(f.arg, j) for j in _past(k, f)), default=INF)
    elif isinstance(f, (A.Since, A.Trigger)):
        since = isinstance(f, A.Since)
        out = -INF if since else INF
        for j in _past(k, f):
            inner = r(f.right, j)
            for i in range(j + 1, k + 1):  # (j, k]: excludes j
                inner = min(inner, r(f.left, i)) if since else max(inner, r(f.left, i))
            out = max(out, inner) if since else min(out, inner)
    else:
        raise TypeError(f"not a formula: {f!r}")
    memo[key] = out
    return out


def _past(k: int, f) -> range:
    """The steps k' in [k-b, k-a] that exist (k' >= 0)."""
    return range(max(0, k - f.b), k - f.a + 1)


def rob_signal(f, trace: Trace, length: int) -> list[float]:
    """[rob(f, trace, k) for k in range(length)] with one shared cache."""
    memo: dict = {}
    return [rob(f, trace, k, memo) for k in range(length)]


def horizon(f) -> int:
    """Independent horizon: pred/const 0; temporal [a,b] adds b; boolean ops take the max."""
    if isinstance(f, (A.Pred, A.Const)):
        return 0
    if isinstance(f, A.Not):
        return horizon(f.arg)
    if isinstance(f, (A.And, A.Or)):
        return max(horizon(g) for g in f.args)
    if isinstance(f, A.Implies):
        return max(horizon(f.left), horizon(f.right))
    if isinstance(f, (A.Always, A.Eventually)):
        return f.b + horizon(f.arg)
    if isinstance(f, (A.Until, A.Release)):
        return f.b + max(horizon(f.left), horizon(f.right))
    if isinstance(f, (A.Once, A.Historically)):  # reads p at k - a .. k - b only
        return max(0, horizon(f.arg) - f.a)
    if isinstance(f, (A.Since, A.Trigger)):
        return max(horizon(f.left), horizon(f.right) - f.a)
    raise TypeError(f)


def depth(f) -> int:
    """Number of formula nodes on the longest root-to-leaf path (a leaf has depth 1)."""
    if isinstance(f, (A.Pred, A.Const)):
        return 1
    if isinstance(f, (A.Not, A.Always, A.Eventually, A.Once, A.Historically)):
        return 1 + depth(f.arg)
    if isinstance(f, (A.And, A.Or)):
        return 1 + max(depth(g) for g in f.args)
    return 1 + max(depth(f.left), depth(f.right))


# ------------------------------------------------------------------ critical

def brute_critical(f, trace: Trace, k: int = 0, _ids=None):
    """(value, pred id, time) from the table, on a formula in positive normal form.

    Every min/max carries the predicate id (traversal order of the leaves, as
    `stlsynth.spec.rewrite.predicates`) and the time of the selected value; among equal values
    the earliest time wins, then the lowest predicate id.  Used for the *value* and for
    sanity checks; the exact provenance under ties depends on how the min/max are bracketed.
    """
    if _ids is None:
        _ids = {}
        counter = [0]

        def number(g):
            if isinstance(g, A.Pred):
                _ids[id(g)] = counter[0]
                counter[0] += 1
            else:
                for c in A.children(g):
                    number(c)

        number(f)

    def key_min(c):
        return (c[0], c[2], c[1])

    def key_max(c):
        return (-c[0], c[2], c[1])

    def go(g, j):
        if isinstance(g, A.Pred):
            return (pred_value(g, trace, j), _ids[id(g)], j)
        if isinstance(g, A.Const):
            return (INF if g.value else -INF, -1, j)
        if isinstance(g, A.And):
            return min((go(h, j) for h in g.args), key=key_min)
        if isinstance(g, A.Or):
            return min((go(h, j) for h in g.args), key=key_max)
        if isinstance(g, A.Always):
            return min((go(g.arg, i) for i in range(j + g.a, j + g.b + 1)), key=key_min)
        if isinstance(g, A.Eventually):
            return min((go(g.arg, i) for i in range(j + g.a, j + g.b + 1)), key=key_max)
        if isinstance(g, (A.Once, A.Historically)):
            cands = [go(g.arg, i) for i in _past(j, g)]
            if not cands:
                return (-INF if isinstance(g, A.Once) else INF, -1, j)
            return min(cands, key=key_max if isinstance(g, A.Once) else key_min)
        if isinstance(g, (A.Since, A.Trigger)):
            since = isinstance(g, A.Since)
            inner_key, outer_key = (key_min, key_max) if since else (key_max, key_min)
            cands = []
            for kp in _past(j, g):
                parts = [go(g.right, kp)] + [go(g.left, i) for i in range(kp + 1, j + 1)]
                cands.append(min(parts, key=inner_key))
            if not cands:
                return (-INF if since else INF, -1, j)
            return min(cands, key=outer_key)
        if isinstance(g, (A.Until, A.Release)):
            until = isinstance(g, A.Until)
            inner_key, outer_key = (key_min, key_max) if until else (key_max, key_min)
            cands = []
            for kp in range(j + g.a, j + g.b + 1):
                parts = [go(g.right, kp)] + [go(g.left, i) for i in range(j, kp)]
                cands.append(min(parts, key=inner_key))
            return min(cands, key=outer_key)
        raise TypeError(f"not in positive normal form: {g!r}")

    return go(f, k)
