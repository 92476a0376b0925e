"""Pretty-printer: AST -> spec text that parses back to an equal AST.

Parentheses are added only where precedence requires them, plus around predicates under
prefix operators (`always[0, 5] (x > 0)`) so the scope is unambiguous to readers of any tool.
"""

from __future__ import annotations

from .ast import (Always, And, BinOp, Call, Const, Eventually, Expr, Formula, Implies, Neg, Not,
                  Num, Or, Pred, Release, Until, Var)

_EXPR_PREC = {"+": 1, "-": 1, "*": 2, "/": 2, "^": 4}


def number(v: float) -> str:
    if float(v).is_integer() and abs(v) < 1e16:
        return str(int(v))
    return repr(float(v))


def expr(e: Expr, need: int = 0) -> str:
    text, prec = _expr(e)
    return f"({text})" if prec < need else text


def _expr(e: Expr) -> tuple[str, int]:
    if isinstance(e, Num):
        return number(e.value), (3 if e.value < 0 else 5)
    if isinstance(e, Var):
        return e.name, 5
    if isinstance(e, Call):
        return f"{e.fn}({', '.join(expr(a) for a in e.args)})", 5
    if isinstance(e, Neg):
        return "-" + expr(e.arg, 3), 3
    if isinstance(e, BinOp):
        p = _EXPR_PREC[e.op]
        if e.op == "^":
            return f"{expr(e.left, 5)}^{expr(e.right, 3)}", 4
        return f"{expr(e.left, p)} {e.op} {expr(e.right, p + 1)}", p
    raise TypeError(e)


def formula(f: Formula, need: int = 0) -> str:
    text, prec = _formula(f)
    return f"({text})" if prec < need else text


def _prefix_arg(f: Formula) -> str:
    return formula(f, 7 if isinstance(f, Pred) else 5)


def _formula(f: Formula) -> tuple[str, int]:
    if isinstance(f, Pred):
        return f"{expr(f.lhs)} {f.op} {expr(f.rhs)}", 6
    if isinstance(f, Const):
        return ("true" if f.value else "false"), 6
    if isinstance(f, Not):
        return "not " + _prefix_arg(f.arg), 5
    if isinstance(f, (Always, Eventually)):
        word = "always" if isinstance(f, Always) else "eventually"
        return f"{word}[{f.a}, {f.b}] {_prefix_arg(f.arg)}", 5
    if isinstance(f, (Until, Release)):
        word = "until" if isinstance(f, Until) else "release"
        return f"{formula(f.left, 5)} {word}[{f.a}, {f.b}] {formula(f.right, 4)}", 4
    if isinstance(f, And):
        return " and ".join(formula(a, 4) for a in f.args), 3
    if isinstance(f, Or):
        return " or ".join(formula(a, 3) for a in f.args), 2
    if isinstance(f, Implies):
        return f"{formula(f.left, 2)} -> {formula(f.right, 1)}", 1
    raise TypeError(f)
