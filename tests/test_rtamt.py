"""Exact robustness at time 0 against rtamt's discrete-time offline monitor on random formulas;
with past operators (once, historically, since; trigger through its definition) over every
defined step, since at step 0 a past operator sees almost nothing.

rtamt has no `release` and no `true`/`false` literals: release is given to rtamt through its
definition `not ((not p) until[a,b] (not q))`, and constants are not generated.  rtamt has no
unary minus on signals either, so `-e` is written `(0 - e)`.  Traces are at least horizon + 1
steps long, so rtamt's padding at the end of the trace never reaches the value at time 0.
"""

from __future__ import annotations

import math

from hypothesis import given, settings

from stlsynth.spec import ast as A
from stlsynth.spec.printer import formula as to_text
from stlsynth.semantics import compile_spec, robustness, robustness_signal

from . import reference as ref
from .deps import dev_dependency
from . import strategies as S

rtamt = dev_dependency("rtamt")  # a dev dependency: missing fails CI

NAMES = list(S.SIGNALS)


def rt_expr(e) -> str:
    if isinstance(e, A.Num):
        v = float(e.value)
        return repr(v) if v >= 0 else f"(0 - {repr(-v)})"
    if isinstance(e, A.Var):
        return e.name
    if isinstance(e, A.Neg):
        return f"(0 - {rt_expr(e.arg)})"
    if isinstance(e, A.BinOp):
        if e.op == "^":
            return f"pow({rt_expr(e.left)}, {rt_expr(e.right)})"
        return f"({rt_expr(e.left)} {e.op} {rt_expr(e.right)})"
    if isinstance(e, A.Call) and e.fn == "abs":
        return f"abs({rt_expr(e.args[0])})"
    raise NotImplementedError(e)


def rt_formula(f) -> str:
    if isinstance(f, A.Pred):
        return f"({rt_expr(f.lhs)} {f.op} {rt_expr(f.rhs)})"
    if isinstance(f, A.Not):
        return f"(not {rt_formula(f.arg)})"
    if isinstance(f, (A.And, A.Or)):
        word = " and " if isinstance(f, A.And) else " or "
        out = rt_formula(f.args[0])
        for g in f.args[1:]:
            out = f"({out}{word}{rt_formula(g)})"
        return out
    if isinstance(f, A.Implies):
        return f"({rt_formula(f.left)} implies {rt_formula(f.right)})"
    if isinstance(f, A.Always):
        return f"(always[{f.a},{f.b}] {rt_formula(f.arg)})"
    if isinstance(f, A.Eventually):
        return f"(eventually[{f.a},{f.b}] {rt_formula(f.arg)})"
    if isinstance(f, A.Until):
        return f"({rt_formula(f.left)} until[{f.a},{f.b}] {rt_formula(f.right)})"
    if isinstance(f, A.Release):
        return (f"(not ((not {rt_formula(f.left)}) until[{f.a},{f.b}] "
                f"(not {rt_formula(f.right)})))")
    if isinstance(f, A.Once):
        return f"(once[{f.a},{f.b}] {rt_formula(f.arg)})"
    if isinstance(f, A.Historically):
        return f"(historically[{f.a},{f.b}] {rt_formula(f.arg)})"
    if isinstance(f, A.Since):
        return f"({rt_formula(f.left)} since[{f.a},{f.b}] {rt_formula(f.right)})"
    if isinstance(f, A.Trigger):  # rtamt has no trigger: its definition
        return (f"(not ((not {rt_formula(f.left)}) since[{f.a},{f.b}] "
                f"(not {rt_formula(f.right)})))")
    raise NotImplementedError(f)


def rtamt_signal(f, tr) -> list[float]:
    """rtamt's robustness at every step of the trace."""
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = rt_formula(f)
    spec.parse()
    xs, ys = list(tr["x"]), list(tr["y"])
    if len(xs) < 2:
        xs, ys = xs + xs[-1:], ys + ys[-1:]
    out = spec.evaluate({"time": list(range(len(xs))), "x": xs, "y": ys})
    return [float(v) for _, v in out]


def rtamt_rob0(f, tr) -> float:
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = rt_formula(f)
    spec.parse()
    xs, ys = list(tr["x"]), list(tr["y"])
    if len(xs) < 2:  # rtamt needs two samples to infer the period; step 1 is beyond the horizon
        xs, ys = xs + xs[-1:], ys + ys[-1:]
    out = spec.evaluate({"time": list(range(len(xs))), "x": xs, "y": ys})
    assert out[0][0] == 0
    return float(out[0][1])


def test_rtamt_agrees_on_the_paper_until_example():
    f = A.Until(1, 2, A.Pred(A.Var("x"), ">=", A.Num(0.0)), A.Pred(A.Var("y"), ">=", A.Num(0.0)))
    tr = {"x": [1.0, -3.0, 1.0], "y": [0.0, 2.0, -5.0]}
    assert rtamt_rob0(f, tr) == 1.0


@settings(max_examples=60)
@given(S.formula_and_trace(discrete=None, constants=False, max_leaves=6))
def test_exact_robustness_matches_rtamt(ft):
    f, (tr,) = ft
    assert len(tr["x"]) >= ref.horizon(f) + 1
    ours = robustness(compile_spec(f), S.to_tensor([tr]), NAMES).item()
    theirs = rtamt_rob0(f, tr)
    assert math.isclose(ours, theirs, rel_tol=1e-12, abs_tol=1e-12), (to_text(f), rt_formula(f), tr)


def test_rtamt_agrees_on_since():
    f = A.Since(1, 3, A.Pred(A.Var("x"), ">", A.Num(0.0)), A.Pred(A.Var("y"), ">", A.Num(0.0)))
    tr = {"x": [0.0, 4.0, 2.0, 3.0], "y": [5.0, -1.0, -1.0, -1.0]}
    assert rtamt_signal(f, tr)[3] == 2.0


@settings(max_examples=60, deadline=None)
@given(S.formula_and_trace(discrete=None, constants=False, max_leaves=6, past=True))
def test_past_operators_match_rtamt_at_every_step(ft):
    """rtamt pads steps before 0 as stlsynth does (-inf for once, +inf for historically)."""
    f, (tr,) = ft
    n = len(tr["x"]) - ref.horizon(f)  # rtamt truncates future windows past the end
    ours = robustness_signal(compile_spec(f), S.to_tensor([tr]), NAMES)[0, :n].tolist()
    theirs = rtamt_signal(f, tr)[:n]
    for k, (a, b) in enumerate(zip(ours, theirs)):
        assert a == b or math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12), (k, to_text(f), rt_formula(f), tr)
