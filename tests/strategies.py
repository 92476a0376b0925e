"""Hypothesis strategies: random DT-STL formula ASTs over signals x, y and traces for them.

Formulas are built directly as ASTs in the form the parser produces (constant sub-expressions
folded, n-ary and/or flat as written), so `parse_formula(to_text(f)) == f` is meaningful.
Bounds are small (0..4) so brute force stays cheap; trace values come from a small discrete set
by default so that ties (equal candidate values) are frequent.
"""

from __future__ import annotations

from hypothesis import strategies as st

from stlsynth.spec import ast as A

from . import reference as ref

SIGNALS = ("x", "y")
CONSTS = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)
DISCRETE_VALUES = (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0)
OPS = (">", ">=", "<", "<=")

X, Y = A.Var("x"), A.Var("y")

#: predicate left-hand sides: linear in x, y (so torch and Python agree bit for bit)
LINEAR_LHS = (
    X,
    Y,
    A.BinOp("-", X, Y),
    A.BinOp("+", A.BinOp("*", A.Num(2.0), X), Y),
    A.Neg(X),
    A.BinOp("+", X, A.BinOp("*", A.Num(0.5), Y)),
)

#: extra left-hand sides with nonlinear functions (compared with a 1e-12 tolerance)
NONLINEAR_LHS = (
    A.Call("abs", (X,)),
    A.Call("max", (X, Y)),
    A.Call("min", (A.BinOp("-", X, Y), Y)),
    A.BinOp("*", X, Y),
    A.BinOp("^", Y, A.Num(2.0)),
    A.Call("tanh", (X,)),
    A.Call("sin", (Y,)),
    A.Call("exp", (A.BinOp("/", X, A.Num(4.0)),)),
    A.Call("floor", (X,)),
    A.Call("ceil", (Y,)),
)


def predicates(nonlinear: bool = False):
    lhs = LINEAR_LHS + (NONLINEAR_LHS if nonlinear else ())
    return st.builds(lambda l, op, c: A.Pred(l, op, A.Num(c)),
                     st.sampled_from(lhs), st.sampled_from(OPS), st.sampled_from(CONSTS))


@st.composite
def intervals(draw, max_b: int = 4):
    a = draw(st.integers(0, max_b))
    b = draw(st.integers(a, max_b))
    return a, b


def formulas(*, constants: bool = True, release: bool = True, implies: bool = True,
             negation: bool = True, nonlinear: bool = False, max_b: int = 4,
             max_leaves: int = 7, past: bool = False, trigger: bool = True):
    """Random formulas: predicates (and true/false), not, n-ary and/or (2-4 children), implies,
    always/eventually, until/release with 0 <= a <= b <= max_b, nested arbitrarily; with `past`
    also once/historically/since (and trigger, since's dual, unless `trigger=False`).
    """
    leaf = predicates(nonlinear)
    if constants:
        leaf = st.one_of(leaf, leaf, leaf, st.builds(A.Const, st.booleans()))
    def extend(sub):
        options = [
            st.builds(lambda xs: A.And(tuple(xs)), st.lists(sub, min_size=2, max_size=4)),
            st.builds(lambda xs: A.Or(tuple(xs)), st.lists(sub, min_size=2, max_size=4)),
            st.builds(lambda ab, p: A.Always(ab[0], ab[1], p), intervals(max_b), sub),
            st.builds(lambda ab, p: A.Eventually(ab[0], ab[1], p), intervals(max_b), sub),
            st.builds(lambda ab, p, q: A.Until(ab[0], ab[1], p, q), intervals(max_b), sub, sub),
        ]
        if release:
            options.append(st.builds(lambda ab, p, q: A.Release(ab[0], ab[1], p, q),
                                     intervals(max_b), sub, sub))
        if past:
            options += [
                st.builds(lambda ab, p: A.Once(ab[0], ab[1], p), intervals(max_b), sub),
                st.builds(lambda ab, p: A.Historically(ab[0], ab[1], p), intervals(max_b), sub),
                st.builds(lambda ab, p, q: A.Since(ab[0], ab[1], p, q), intervals(max_b), sub, sub),
            ]
            if trigger:
                options.append(st.builds(lambda ab, p, q: A.Trigger(ab[0], ab[1], p, q),
                                         intervals(max_b), sub, sub))
        if implies:
            options.append(st.builds(A.Implies, sub, sub))
        if negation:
            options.append(st.builds(A.Not, sub))
        return st.one_of(options)

    return st.recursive(leaf, extend, max_leaves=max_leaves)


def _values(discrete: bool, magnitude: float = 3.0):
    if discrete:
        return st.sampled_from(DISCRETE_VALUES)
    return st.floats(-magnitude, magnitude, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def traces_for(draw, f, *, discrete: bool = True, max_extra: int = 3, batch: int = 1,
               magnitude: float = 3.0):
    """A batch of traces (list of dicts name -> list of floats) of one length horizon+1+extra."""
    length = ref.horizon(f) + 1 + draw(st.integers(0, max_extra))
    vals = _values(discrete, magnitude)
    out = []
    for _ in range(batch):
        out.append({s: draw(st.lists(vals, min_size=length, max_size=length)) for s in SIGNALS})
    return out


@st.composite
def formula_and_trace(draw, *, discrete: bool | None = None, batch: int = 1, **formula_kw):
    """(formula, [trace dicts]); `discrete=None` mixes discrete and float traces."""
    f = draw(formulas(**formula_kw))
    if discrete is None:
        discrete = draw(st.booleans())
    return f, draw(traces_for(f, discrete=discrete, batch=batch))


def to_tensor(traces, dtype=None):
    """[batch, time, signal] tensor from trace dicts, columns in SIGNALS order."""
    import torch

    dtype = dtype or torch.float64
    return torch.tensor([[list(step) for step in zip(*(t[s] for s in SIGNALS))] for t in traces],
                        dtype=dtype)
