"""Pure AST rewrites and queries: positive normal form, constant folding, horizon, signals,
predicates, top-level conjuncts.

* `nnf` pushes negations down to predicates (`not (x >= 3)` becomes `x < 3`, whose robustness
  `3 - x` is exactly the negation), eliminates `implies`, and swaps always/eventually and
  until/release (`not (p U q) = (not p) R (not q)`).  Robustness is unchanged, bit for bit.
* `simplify` removes `true`/`false` operands (so smooth semantics never see infinities).
* `horizon(f)` is the number of steps after k that f at k reads: pred 0, G/F[a,b] p = b + hor(p),
  p U[a,b] q = b + max(hor p, hor q).  A trace must have horizon + 1 steps.  Past operators read
  backwards: O/H[a,b] p = max(0, hor p - a), p S[a,b] q = max(hor p, hor q - a).
"""

from __future__ import annotations

from .ast import (NEGATED_OP, Always, And, Const, Eventually, Formula, Historically, Implies,
                  Not, Once, Or, Pred, Release, Since, Trigger, Until, children)
from .expr import variables


def nnf(f: Formula, negate: bool = False) -> Formula:
    """Positive normal form of `f` (of `not f` when `negate`)."""
    if isinstance(f, Pred):
        return Pred(f.lhs, NEGATED_OP[f.op], f.rhs, f.span) if negate else f
    if isinstance(f, Const):
        return Const(f.value != negate, f.span)
    if isinstance(f, Not):
        return nnf(f.arg, not negate)
    if isinstance(f, (And, Or)):
        cls = (Or if isinstance(f, And) else And) if negate else type(f)
        return cls(tuple(nnf(a, negate) for a in f.args), f.span)
    if isinstance(f, Implies):
        return nnf(Or((Not(f.left, f.span), f.right), f.span), negate)
    if type(f) in _DUAL:
        cls = _DUAL[type(f)] if negate else type(f)
        if isinstance(f, (Always, Eventually, Once, Historically)):
            return cls(f.a, f.b, nnf(f.arg, negate), f.span)
        return cls(f.a, f.b, nnf(f.left, negate), nnf(f.right, negate), f.span)
    raise TypeError(f)


#: each temporal operator's dual under negation
_DUAL = {Always: Eventually, Eventually: Always, Until: Release, Release: Until,
         Once: Historically, Historically: Once, Since: Trigger, Trigger: Since}


def simplify(f: Formula) -> Formula:
    """Fold `true`/`false` away; the result is a `Const` or contains none (semantics unchanged)."""
    if isinstance(f, (Pred, Const)):
        return f
    if isinstance(f, Not):
        arg = simplify(f.arg)
        return Const(not arg.value, f.span) if isinstance(arg, Const) else Not(arg, f.span)
    if isinstance(f, (And, Or)):
        unit = isinstance(f, And)  # the neutral element: true for and, false for or
        args = []
        for a in map(simplify, f.args):
            if isinstance(a, Const):
                if a.value != unit:
                    return Const(not unit, f.span)
                continue
            args.append(a)
        if not args:
            return Const(unit, f.span)
        return args[0] if len(args) == 1 else type(f)(tuple(args), f.span)
    if isinstance(f, Implies):
        return simplify(Or((Not(f.left, f.span), f.right), f.span))
    if isinstance(f, (Always, Eventually)):
        arg = simplify(f.arg)
        return arg if isinstance(arg, Const) else type(f)(f.a, f.b, arg, f.span)
    if isinstance(f, (Until, Release)):
        left, right = simplify(f.left), simplify(f.right)
        until = isinstance(f, Until)
        # `until` is an or of ands, `release` an and of ors: fold with that polarity.
        strong = until  # the value of `right` that settles the formula at k' = k + a
        if isinstance(right, Const):
            if right.value != strong:
                return Const(not strong, f.span)
            if f.a == 0:
                return Const(strong, f.span)
            cls = Always if until else Eventually
            return simplify(cls(0, f.a - 1, left, f.span))
        if isinstance(left, Const):
            if left.value == strong:
                return (Eventually if until else Always)(f.a, f.b, right, f.span)
            return right if f.a == 0 else Const(not strong, f.span)
        return type(f)(f.a, f.b, left, right, f.span)
    if isinstance(f, (Once, Historically)):
        return _simplify_past_unary(f, simplify(f.arg))
    if isinstance(f, (Since, Trigger)):
        return _simplify_since(f, simplify(f.left), simplify(f.right))
    raise TypeError(f)


# Past operators fold less than future ones: before step a their window is empty, so
# `once[a,b] true` is false at k < a -- a constant only when a == 0.

def _simplify_past_unary(f, arg: Formula) -> Formula:
    strong = isinstance(f, Once)  # the value of the operand that settles it
    if isinstance(arg, Const) and (arg.value != strong or f.a == 0):
        return Const(arg.value, f.span)
    return type(f)(f.a, f.b, arg, f.span)


def _simplify_since(f, left: Formula, right: Formula) -> Formula:
    since = isinstance(f, Since)
    strong = since  # since is an or of ands, trigger an and of ors
    if isinstance(right, Const) and (right.value != strong or f.a == 0):
        return Const(right.value, f.span)
    if isinstance(left, Const):
        if left.value == strong:  # left never constrains: once / historically of right
            return simplify((Once if since else Historically)(f.a, f.b, right, f.span))
        # left settles every candidate with d >= 1; only d = 0 (when a == 0) is right itself
        return right if f.a == 0 else Const(not strong, f.span)
    return type(f)(f.a, f.b, left, right, f.span)


def horizon(f: Formula) -> int:
    """Steps beyond k read by f at k."""
    if isinstance(f, (Pred, Const)):
        return 0
    if isinstance(f, (Always, Eventually, Until, Release)):
        return f.b + max(horizon(c) for c in children(f))
    if isinstance(f, (Once, Historically)):
        return max(0, horizon(f.arg) - f.a)
    if isinstance(f, (Since, Trigger)):  # left is read up to k, right up to k - a
        return max(horizon(f.left), horizon(f.right) - f.a)
    return max(horizon(c) for c in children(f))


def predicates(f: Formula) -> list[Pred]:
    """Predicate leaves in traversal order (their index is the predicate id)."""
    if isinstance(f, Pred):
        return [f]
    out: list[Pred] = []
    for c in children(f):
        out.extend(predicates(c))
    return out


def signals(f: Formula) -> list[str]:
    """Signal names read by f, in order of first appearance."""
    out: list[str] = []
    for p in predicates(f):
        for name in variables(p.lhs) + variables(p.rhs):
            if name not in out:
                out.append(name)
    return out


def evaluation_form(f: Formula) -> Formula:
    """What the robustness traversal evaluates: positive normal form with constants folded.

    Predicate ids everywhere (monitor, check, training) index `predicates(evaluation_form(f))`.
    """
    return simplify(nnf(f))


def conjuncts(f: Formula) -> list[Formula]:
    """The top-level conjuncts of f, with `always` distributed over `and`:

        conjuncts(a and b) = conjuncts(a) + conjuncts(b),
        conjuncts(G[a,b] (p and q)) = [G[a,b] c for c in conjuncts(p and q)],

    so that rho(f) = min over the conjuncts (exact semantics, bit for bit).  The trainer's tie
    mode climbs the near-minimal conjuncts together (train/minnorm.py).
    """
    if isinstance(f, And):
        return [c for arg in f.args for c in conjuncts(arg)]
    if isinstance(f, Always) and isinstance(f.arg, (And, Always)):
        inner = conjuncts(f.arg)
        if len(inner) > 1:
            return [Always(f.a, f.b, c, f.span) for c in inner]
    return [f]
