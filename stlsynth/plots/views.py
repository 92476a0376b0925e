"""What the plots draw, read off the spec (no matplotlib here): predicate views for the time plot
(signal, threshold, satisfying side, absolute step window, let name, role) and the spec's regions
in a plane (boolean sub-formulas over the plotted states, with let name and role).

Roles come from polarity: a sub-formula under an odd number of negations (in the positive normal
form: a predicate the rewrite negated) is *avoided*, otherwise *reached*.  Let names come from
spans: the parser inlines a `let` by reusing its node, so a node whose span is a let body's span
is that definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import Span
from ..spec import ast as A
from ..spec.expr import constant_value, variables
from ..spec.printer import expr as expr_text, formula as formula_text
from ..spec.rewrite import predicates

REACH, AVOID = "reach", "avoid"


# ------------------------------------------------------------------------------------ names

def let_names(spec) -> tuple[dict[Span, str], dict[Span, tuple[str, A.Expr]]]:
    """(formula let spans -> name, expression let spans -> (name, value)); first definition wins."""
    forms: dict[Span, str] = {}
    exprs: dict[Span, tuple[str, A.Expr]] = {}
    for d in getattr(spec, "definitions", ()):
        span = getattr(d.value, "span", None)
        if span is None:
            continue
        if d.kind == "formula":
            forms.setdefault(span, d.name)
        elif d.kind == "expression" and not isinstance(d.value, (A.Num, A.Var)):
            exprs.setdefault(span, (d.name, d.value))
    return forms, exprs


def _formula_of(spec) -> A.Formula:
    return getattr(spec, "formula", spec)


# --------------------------------------------------------------------------------- windows

def _shift(w, a: int, b: int):
    return None if w is None else (w[0] + a, w[1] + b)


def _past(w, a: int, b: int):
    """Where `once/historically[a,b]` at steps w reads: [lo - b, hi - a], steps >= 0."""
    if w is None or w[1] - a < 0:
        return None
    return max(0, w[0] - b), w[1] - a


def predicate_windows(f: A.Formula) -> list[tuple[int, int] | None]:
    """Per predicate of `f` (traversal order, i.e. predicate id): the absolute steps [lo, hi] at
    which its value can matter to f at step 0, or None when f at 0 never reads it.

    G/F[a,b]: the operand on [lo + a, hi + b].  p U/R[a,b] q: q on [lo + a, hi + b], p on
    [lo, hi + b - 1] (p is read on [k, k') with k' <= k + b).  O/H[a,b]: the operand on
    [lo - b, hi - a].  p S/T[a,b] q: q on [lo - b, hi - a], p on (k', k], i.e. [lo - b + 1, hi];
    steps before 0 do not exist.
    """
    out: list[tuple[int, int] | None] = []

    def walk(g, w):
        if isinstance(g, A.Pred):
            out.append(w)
        elif isinstance(g, (A.Always, A.Eventually)):
            walk(g.arg, _shift(w, g.a, g.b))
        elif isinstance(g, (A.Until, A.Release)):
            walk(g.left, None if w is None or g.b == 0 else (w[0], w[1] + g.b - 1))
            walk(g.right, _shift(w, g.a, g.b))
        elif isinstance(g, (A.Once, A.Historically)):
            walk(g.arg, _past(w, g.a, g.b))
        elif isinstance(g, (A.Since, A.Trigger)):
            right = _past(w, g.a, g.b)
            left = None if right is None or g.b == 0 else (right[0] + 1, w[1])
            walk(g.left, left if left is not None and left[0] <= left[1] else None)
            walk(g.right, right)
        else:
            for c in A.children(g):
                walk(c, w)

    walk(f, (0, 0))
    return out


# ------------------------------------------------------------------------ time-plot views

@dataclass(frozen=True)
class PredView:
    """One predicate as the time plot shows it: `signal >= threshold` (above) or `<=`."""

    pid: int
    text: str  # the predicate as the evaluation reads it
    signal: A.Expr
    threshold: float
    above: bool
    window: tuple[int, int] | None
    name: str | None  # the let definition it came from
    role: str


def _pi_named(e: A.Expr) -> A.Expr:
    """`e` with the number pi shown as `pi` (the parser substitutes the constant's value)."""
    if isinstance(e, A.Num):
        return A.Var("pi") if e.value == math.pi else e
    if isinstance(e, A.Neg):
        return A.Neg(_pi_named(e.arg))
    if isinstance(e, A.BinOp):
        return A.BinOp(e.op, _pi_named(e.left), _pi_named(e.right))
    if isinstance(e, A.Call):
        return A.Call(e.fn, tuple(_pi_named(a) for a in e.args))
    return e


def show_expr(e: A.Expr) -> str:
    return expr_text(_pi_named(e), digits=6)


def show_pred(p: A.Pred) -> str:
    return formula_text(A.Pred(_pi_named(p.lhs), p.op, _pi_named(p.rhs)), digits=6)


def _is_const(e: A.Expr) -> bool:
    return not variables(e)


def _signal_form(p: A.Pred) -> tuple[A.Expr, float, bool] | None:
    """(signal, threshold, satisfied above) with a constant on one side, else lhs - rhs vs 0."""
    ge = p.op in (">=", ">")
    if _is_const(p.rhs) and not _is_const(p.lhs):
        return p.lhs, constant_value(p.rhs), ge
    if _is_const(p.lhs) and not _is_const(p.rhs):
        return p.rhs, constant_value(p.lhs), not ge
    if _is_const(p.lhs):
        return None
    return A.BinOp("-", p.lhs, p.rhs), 0.0, ge


def _names_by_pred(f: A.Formula, forms: dict[Span, str]) -> list[str | None]:
    """The innermost let name above each predicate of f (traversal order)."""
    out: list[str | None] = []

    def walk(g, name):
        name = forms.get(g.span, name) if g.span is not None else name
        if isinstance(g, A.Pred):
            out.append(name)
        for c in A.children(g):
            walk(c, name)

    walk(f, None)
    return out


def predicate_views(cs, spec=None) -> list[PredView]:
    """Views of `cs.predicates` (ids as in the critical algebra), roles from `cs.source`."""
    forms, _ = let_names(spec)
    positive = {id(p) for p in predicates(cs.source)}  # nnf keeps un-negated predicates as they are
    windows = predicate_windows(cs.formula)
    names = _names_by_pred(cs.formula, forms)
    out = []
    for pid, p in enumerate(cs.predicates):
        form = _signal_form(p)
        if form is None:
            continue
        sig, thr, above = form
        out.append(PredView(pid, show_pred(p), sig, thr, above, windows[pid], names[pid],
                            REACH if id(p) in positive else AVOID))
    return out


def signal_label(e: A.Expr, spec=None) -> str:
    """The panel's name: an expression let's name with its body, else the expression's text."""
    _, exprs = let_names(spec)
    hit = exprs.get(e.span) if e.span is not None else None
    text = show_expr(e)
    return f"{hit[0]} = {text}" if hit is not None and hit[1] == e else text


# ------------------------------------------------------------------------- plane regions

@dataclass(frozen=True)
class Region:
    """A boolean sub-formula over the plotted states; `node` is drawn where it holds."""

    node: A.Formula
    name: str | None
    role: str
    others: tuple[str, ...]  # states besides x and y it reads (held at a fixed value)


_BOOLEAN = (A.Pred, A.Not, A.And, A.Or, A.Implies)


def _drawable(f: A.Formula, x: str, y: str, states: set[str]) -> bool:
    """Boolean only, every predicate reading x or y and nothing but states."""
    if not isinstance(f, _BOOLEAN):
        return False
    if isinstance(f, A.Pred):
        used = set(variables(f.lhs)) | set(variables(f.rhs))
        return bool(used & {x, y}) and used <= states
    return all(_drawable(c, x, y, states) for c in A.children(f))


def _has_name(f: A.Formula, forms: dict[Span, str]) -> bool:
    return (f.span is not None and f.span in forms) or any(_has_name(c, forms) for c in A.children(f))


def plane_regions(spec, x: str, y: str, states: list[str]) -> list[Region]:
    """The maximal drawable boolean sub-formulas, split where they combine named ones, each
    once (by name and set); role by polarity, name the innermost let around it."""
    forms, _ = let_names(spec)
    known = set(states)
    out: list[Region] = []

    def walk(g, negated: bool, name: str | None):
        own = forms.get(g.span) if g.span is not None else None
        name = own or name
        if _drawable(g, x, y, known):
            split = own is None and any(_has_name(c, forms) for c in A.children(g))
            if not split:
                used = {v for p in predicates(g) for v in variables(p.lhs) + variables(p.rhs)}
                reg = Region(g, name, AVOID if negated else REACH, tuple(sorted(used - {x, y})))
                if not any(r.name == reg.name and r.node == reg.node for r in out):
                    out.append(reg)
                return
        if isinstance(g, A.Not):
            walk(g.arg, not negated, name)
        elif isinstance(g, A.Implies):
            walk(g.left, not negated, name)
            walk(g.right, negated, name)
        else:
            for c in A.children(g):
                walk(c, negated, name)

    walk(_formula_of(spec), False, None)
    return out


def bare_constants(f: A.Formula, var: str) -> list[float]:
    """Constants c of predicates `var op c` / `c op var` (to extend a plot's view to them)."""
    out = []
    for p in predicates(f):
        for a, b in ((p.lhs, p.rhs), (p.rhs, p.lhs)):
            if isinstance(a, A.Var) and a.name == var and _is_const(b):
                out.append(constant_value(b))
    return out
