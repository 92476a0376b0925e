"""Immutable AST of DT-STL formulas and the arithmetic expressions inside their predicates.

Nodes are frozen dataclasses; equality ignores source positions (`span`), so
`parse(print(ast)) == ast` is a structural statement.  Temporal bounds are resolved integers
(steps, both ends inclusive); numbers are floats; parameters and `let` definitions are already
substituted by the resolver (`parser.py`), so a formula is self-contained.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

from ..errors import Span


def _span() -> Span | None:
    return field(default=None, compare=False, repr=False)


# ---------------------------------------------------------------- expressions

@dataclass(frozen=True, slots=True)
class Num:
    value: float
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Var:
    """A signal (trace column or model state/input)."""
    name: str
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Neg:
    arg: "Expr"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class BinOp:
    op: str  # one of + - * / ^
    left: "Expr"
    right: "Expr"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Call:
    fn: str  # see expr.FUNCTIONS
    args: tuple["Expr", ...]
    span: Span | None = _span()


Expr = Union[Num, Var, Neg, BinOp, Call]

# ------------------------------------------------------------------- formulas

#: comparison operators, and the operator of the negated predicate
NEGATED_OP = {">=": "<", ">": "<=", "<=": ">", "<": ">="}


@dataclass(frozen=True, slots=True)
class Pred:
    """`lhs op rhs`; robustness lhs - rhs for >= and >, rhs - lhs for <= and <."""
    lhs: Expr
    op: str
    rhs: Expr
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Const:
    """`true` (robustness +inf) or `false` (-inf)."""
    value: bool
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Not:
    arg: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class And:
    args: tuple["Formula", ...]
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Or:
    args: tuple["Formula", ...]
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Implies:
    left: "Formula"
    right: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Always:
    a: int
    b: int
    arg: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Eventually:
    a: int
    b: int
    arg: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Until:
    """`left until[a,b] right`: right holds at some k' in [k+a, k+b], left on [k, k')."""
    a: int
    b: int
    left: "Formula"
    right: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Release:
    """Dual of until: `not (not left until[a,b] not right)`."""
    a: int
    b: int
    left: "Formula"
    right: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Once:
    """Past eventually: p held at some k' in [k-b, k-a] (steps before 0 do not exist)."""
    a: int
    b: int
    arg: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Historically:
    """Past always: p held at every k' in [k-b, k-a] that exists (none: true)."""
    a: int
    b: int
    arg: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Since:
    """`left since[a,b] right`: right held at some k' in [k-b, k-a], k' >= 0, left on (k', k]."""
    a: int
    b: int
    left: "Formula"
    right: "Formula"
    span: Span | None = _span()


@dataclass(frozen=True, slots=True)
class Trigger:
    """Dual of since: `not (not left since[a,b] not right)` (positive normal form needs it)."""
    a: int
    b: int
    left: "Formula"
    right: "Formula"
    span: Span | None = _span()


Formula = Union[Pred, Const, Not, And, Or, Implies, Always, Eventually, Until, Release, Once,
                Historically, Since, Trigger]
TEMPORAL_UNARY = (Always, Eventually, Once, Historically)
TEMPORAL_BINARY = (Until, Release, Since, Trigger)
PAST = (Once, Historically, Since, Trigger)


def children(f: Formula) -> tuple[Formula, ...]:
    """Direct sub-formulas, in source order."""
    if isinstance(f, (Pred, Const)):
        return ()
    if isinstance(f, (Not, Always, Eventually, Once, Historically)):
        return (f.arg,)
    if isinstance(f, (And, Or)):
        return f.args
    return (f.left, f.right)
