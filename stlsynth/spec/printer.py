"""Pretty-printer: AST -> spec text that parses back to an equal AST.

Parentheses are added only where precedence requires them, plus around predicates under
prefix operators (`always[0, 5] (x > 0)`) so the scope is unambiguous to readers of any tool.
"""

from __future__ import annotations

from .ast import (Always, And, BinOp, Call, Const, Eventually, Expr, Formula, Historically,
                  Implies, Neg, Not, Num, Once, Or, Pred, Release, Since, Trigger, Until, Var)

_WORDS = {Always: "always", Eventually: "eventually", Once: "once", Historically: "historically",
          Until: "until", Release: "release", Since: "since", Trigger: "trigger"}

_EXPR_PREC = {"+": 1, "-": 1, "*": 2, "/": 2, "^": 4}


def number(v: float, digits: int | None = None) -> str:
    """Exact (round-trip) text of a number, or `digits` significant digits for display."""
    if float(v).is_integer() and abs(v) < 1e16:
        return str(int(v))
    return repr(float(v)) if digits is None else f"{v:.{digits}g}"


def expr(e: Expr, need: int = 0, digits: int | None = None) -> str:
    text, prec = _expr(e, digits)
    return f"({text})" if prec < need else text


def _expr(e: Expr, d: int | None = None) -> tuple[str, int]:
    if isinstance(e, Num):
        return number(e.value, d), (3 if e.value < 0 else 5)
    if isinstance(e, Var):
        return e.name, 5
    if isinstance(e, Call):
        return f"{e.fn}({', '.join(expr(a, 0, d) for a in e.args)})", 5
    if isinstance(e, Neg):
        return "-" + expr(e.arg, 3, d), 3
    if isinstance(e, BinOp):
        p = _EXPR_PREC[e.op]
        if e.op == "^":
            return f"{expr(e.left, 5, d)}^{expr(e.right, 3, d)}", 4
        return f"{expr(e.left, p, d)} {e.op} {expr(e.right, p + 1, d)}", p
    raise TypeError(e)


def formula(f: Formula, need: int = 0, digits: int | None = None) -> str:
    """Spec text of `f`; `digits` rounds numbers for display (then it may not parse back equal)."""
    text, prec = _formula(f, digits)
    return f"({text})" if prec < need else text


def _prefix_arg(f: Formula, d) -> str:
    return formula(f, 7 if isinstance(f, Pred) else 5, d)


def _formula(f: Formula, d: int | None = None) -> tuple[str, int]:
    if isinstance(f, Pred):
        return f"{expr(f.lhs, 0, d)} {f.op} {expr(f.rhs, 0, d)}", 6
    if isinstance(f, Const):
        return ("true" if f.value else "false"), 6
    if isinstance(f, Not):
        return "not " + _prefix_arg(f.arg, d), 5
    if isinstance(f, (Always, Eventually, Once, Historically)):
        return f"{_WORDS[type(f)]}[{f.a}, {f.b}] {_prefix_arg(f.arg, d)}", 5
    if isinstance(f, (Until, Release, Since, Trigger)):
        word = _WORDS[type(f)]
        return f"{formula(f.left, 5, d)} {word}[{f.a}, {f.b}] {formula(f.right, 4, d)}", 4
    if isinstance(f, And):
        return " and ".join(formula(a, 4, d) for a in f.args), 3
    if isinstance(f, Or):
        return " or ".join(formula(a, 3, d) for a in f.args), 2
    if isinstance(f, Implies):
        return f"{formula(f.left, 2, d)} -> {formula(f.right, 1, d)}", 1
    raise TypeError(f)
