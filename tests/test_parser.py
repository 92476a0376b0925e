"""Tests of the DT-STL spec language: grammar, resolver, errors, NNF, horizon, printer.

Only the library is exercised here (no subprocesses); the command line is covered by
tests/test_cli_check_monitor.py.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from stlsynth.errors import StlsynthError
from stlsynth.spec import load_spec, parse_expression, parse_formula, parse_spec
from stlsynth.spec.ast import (Always, And, BinOp, Call, Const, Eventually, Implies, Neg, Not, Num,
                               Or, Pred, Release, Until, Var, children)
from stlsynth.spec.printer import formula as print_formula
from stlsynth.spec.rewrite import evaluation_form, horizon, nnf, predicates, signals, simplify

DATA = Path(__file__).with_name("data")


# --------------------------------------------------------------------------- helpers

def v(name: str) -> Var:
    return Var(name)


def n(value: float) -> Num:
    return Num(float(value))


def p(lhs, op: str, rhs) -> Pred:
    """Predicate with str -> Var and number -> Num conveniences."""
    conv = lambda e: v(e) if isinstance(e, str) else n(e) if isinstance(e, (int, float)) else e
    return Pred(conv(lhs), op, conv(rhs))


A_ = p("a", ">", 0)
B_ = p("b", ">", 0)
C_ = p("c", ">", 0)
D_ = p("d", ">", 0)


def F(text: str):
    return parse_formula(text)


def parse_error(text: str, file: str = "spec.stl", **kw) -> StlsynthError:
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, file, **kw)
    return info.value


def assert_located(err: StlsynthError, text: str, line: int, col: int, fragment: str,
                   file: str = "spec.stl") -> None:
    """`FILE:LINE:COL: error: ...` then the offending line and a caret under column COL."""
    rendered = str(err).splitlines()
    head = rendered[0]
    assert head.startswith(f"{file}:{line}:{col}: error: "), head
    assert fragment in head, head
    source_line = text.splitlines()[line - 1]
    assert len(rendered) == 3, rendered
    assert rendered[1] == "    " + source_line
    assert rendered[2] == "    " + " " * (col - 1) + "^"
    assert err.span is not None and (err.span.line, err.span.col) == (line, col)


def walk(f):
    yield f
    for c in children(f):
        yield from walk(c)


# ------------------------------------------------------------------- the issue's example

def test_issue_example_file():
    spec = load_spec(DATA / "example.stl")
    K = 1000
    goal = And((And((p("x", ">=", 0.0875 * K), p("x", "<=", 0.0925 * K))),
                And((p("y", ">=", 0.0875 * K), p("y", "<=", 0.0925 * K)))))
    obstacle = And((And((p("x", ">=", 0.03 * K), p("x", "<=", 0.07 * K))),
                    And((p("y", ">=", 0.03 * K), p("y", "<=", 0.07 * K)))))
    assert spec.formula == And((Eventually(900, 1000, goal), Always(0, 1000, Not(obstacle))))
    assert spec.params == {"K": 1000.0}
    assert spec.horizon == 1000
    assert spec.signals == ["x", "y"]
    assert spec.declared_signals is None
    assert spec.file == str(DATA / "example.stl")
    assert [(d.name, d.kind, d.line) for d in spec.definitions] == [
        ("K", "param", 2), ("goal", "formula", 3), ("obstacle", "formula", 4)]
    assert spec.definitions[0].value == 1000.0
    assert spec.definitions[1].value == goal
    assert spec.warnings == ()


def test_issue_example_param_override():
    spec = load_spec(DATA / "example.stl", params={"K": 500})
    assert spec.params == {"K": 500.0}
    ev, alw = spec.formula.args
    assert (ev.a, ev.b) == (450, 500)
    assert (alw.a, alw.b) == (0, 500)
    assert ev.arg.args[0].args[0] == p("x", ">=", 0.0875 * 500)
    assert spec.horizon == 500


def test_param_override_recomputes_dependent_params():
    spec = parse_spec("param K = 10\nparam H = K / 2\nalways[0, H] x > 0", params={"K": 4})
    assert spec.params == {"K": 4.0, "H": 2.0}
    assert spec.formula == Always(0, 2, p("x", ">", 0))


def test_unknown_param_override_is_an_error():
    err = parse_error("param K = 1\nx > K", params={"Q": 2})
    assert str(err).startswith("spec.stl")
    assert "unknown parameter `Q`" in str(err)
    assert "K" in str(err)  # names what the spec does define


def test_param_override_making_a_bound_invalid_points_at_the_bound():
    text = "param K = 10\nalways[0, K] x > 0"
    err = parse_error(text, params={"K": 2.5})
    assert_located(err, text, 2, 11, "not an integer")


# ---------------------------------------------------------------------------- predicates

@pytest.mark.parametrize("op", ["<", "<=", ">", ">="])
def test_comparison_operators(op):
    assert F(f"x {op} 3") == p("x", op, 3)


@pytest.mark.parametrize("op", ["==", "!="])
def test_equality_is_rejected_with_a_hint(op):
    text = f"always[0, 2] (x {op} 3)"
    err = parse_error(text)
    assert_located(err, text, 1, 17, f"`{op}` is not supported")
    assert "hint:" in str(err)


def test_single_equals_in_formula_is_a_syntax_error_with_hint():
    text = "x = 3"
    err = parse_error(text)
    assert_located(err, text, 1, 3, "syntax error")
    assert "hint:" in str(err)


def test_chained_comparison_is_rejected():
    text = "0 < x < 1"
    assert_located(parse_error(text), text, 1, 7, "syntax error")


def test_in_interval_desugars_to_two_predicates():
    assert F("x in [1, 2]") == And((p("x", ">=", 1), p("x", "<=", 2)))
    assert F("x + y in [1:2*3]") == And((Pred(BinOp("+", v("x"), v("y")), ">=", n(1)),
                                         Pred(BinOp("+", v("x"), v("y")), "<=", n(6))))


def test_in_with_empty_constant_interval_is_an_error():
    assert "empty interval" in str(parse_error("x in [3, 1]"))


# ---------------------------------------------------------------------------- arithmetic

@pytest.mark.parametrize("text, expected", [
    ("x + y * z > 0", BinOp("+", v("x"), BinOp("*", v("y"), v("z")))),
    ("(x + y) * z > 0", BinOp("*", BinOp("+", v("x"), v("y")), v("z"))),
    ("x - y - z > 0", BinOp("-", BinOp("-", v("x"), v("y")), v("z"))),
    ("x / y / z > 0", BinOp("/", BinOp("/", v("x"), v("y")), v("z"))),
    ("x - y / z > 0", BinOp("-", v("x"), BinOp("/", v("y"), v("z")))),
    ("x ^ y ^ z > 0", BinOp("^", v("x"), BinOp("^", v("y"), v("z")))),
    ("x ** y > 0", BinOp("^", v("x"), v("y"))),
    ("x * y ^ z > 0", BinOp("*", v("x"), BinOp("^", v("y"), v("z")))),
    ("-x ^ y > 0", Neg(BinOp("^", v("x"), v("y")))),
    ("(-x) ^ y > 0", BinOp("^", Neg(v("x")), v("y"))),
    ("x ^ -y > 0", BinOp("^", v("x"), Neg(v("y")))),
    ("-x * y > 0", BinOp("*", Neg(v("x")), v("y"))),
    ("x - -y > 0", BinOp("-", v("x"), Neg(v("y")))),
    ("--x > 0", Neg(Neg(v("x")))),
    ("+x > 0", v("x")),
    ("((x)) > 0", v("x")),
])
def test_arithmetic_precedence(text, expected):
    assert F(text) == Pred(expected, ">", n(0))


@pytest.mark.parametrize("fn", ["abs", "sqrt", "exp", "log", "sin", "cos", "tan", "tanh", "floor", "ceil"])
def test_unary_functions(fn):
    assert F(f"{fn}(x) < 1") == Pred(Call(fn, (v("x"),)), "<", n(1))


@pytest.mark.parametrize("fn", ["min", "max"])
def test_variadic_functions(fn):
    assert F(f"{fn}(x, y) < 1") == Pred(Call(fn, (v("x"), v("y"))), "<", n(1))
    assert F(f"{fn}(x, y, 2) < 1") == Pred(Call(fn, (v("x"), v("y"), n(2))), "<", n(1))


def test_constant_expressions_are_folded():
    f = F("x > floor(2.5) + ceil(2.5) + sqrt(4) + abs(-3) + min(1, 2, 3) + max(1, 2) + 2^3 + log(exp(1))")
    assert f == p("x", ">", 2 + 3 + 2 + 3 + 1 + 2 + 8 + 1)
    assert F("x > -(3)") == p("x", ">", -3)
    assert F("x > 1.5e1 + .5 + 2.") == p("x", ">", 17.5)


@pytest.mark.parametrize("text, col, fragment", [
    ("x > 1/0", 5, "division by zero"),
    ("x > sqrt(-1)", 5, "invalid arithmetic"),
    ("x > log(0)", 5, "invalid arithmetic"),
    ("10^400 > x", 1, "invalid arithmetic"),
])
def test_constant_arithmetic_faults_are_located(text, col, fragment):
    assert_located(parse_error(text), text, 1, col, fragment)


# ------------------------------------------------------------------------------- boolean

@pytest.mark.parametrize("text", ["not a > 0", "!a > 0", "not (a > 0)", "!(a > 0)"])
def test_negation_spellings(text):
    assert F(text) == Not(A_)


@pytest.mark.parametrize("op", ["and", "&", "&&", "/\\"])
def test_and_spellings(op):
    assert F(f"a > 0 {op} b > 0 {op} c > 0") == And((A_, B_, C_))


@pytest.mark.parametrize("op", ["or", "|", "||", "\\/"])
def test_or_spellings(op):
    assert F(f"a > 0 {op} b > 0 {op} c > 0") == Or((A_, B_, C_))


@pytest.mark.parametrize("op", ["implies", "->", "=>"])
def test_implies_spellings(op):
    assert F(f"a > 0 {op} b > 0") == Implies(A_, B_)


def test_true_false():
    assert F("true") == Const(True)
    assert F("false") == Const(False)
    assert F("true and not false") == And((Const(True), Not(Const(False))))


def test_parentheses_group():
    assert F("a > 0 and (b > 0 or c > 0)") == And((A_, Or((B_, C_))))
    assert F("(a > 0 and b > 0) and c > 0") == And((And((A_, B_)), C_))


# ------------------------------------------------------------------------------ temporal

@pytest.mark.parametrize("text", [
    "always[1, 4] a > 0", "G[1, 4] a > 0", "G_[1, 4] a > 0", "[]_[1, 4] a > 0", "[][1, 4] a > 0",
    "alw_[1, 4] a > 0", "always[1:4] a > 0", "G [1 , 4] a > 0", "always [1:4] (a > 0)",
    "always\n[1,\n4]\na > 0",
])
def test_always_spellings(text):
    assert F(text) == Always(1, 4, A_)


@pytest.mark.parametrize("text", [
    "eventually[1, 4] a > 0", "F[1, 4] a > 0", "F_[1, 4] a > 0", "<>_[1, 4] a > 0", "<>[1, 4] a > 0",
    "ev_[1, 4] a > 0", "eventually[1:4] a > 0",
])
def test_eventually_spellings(text):
    assert F(text) == Eventually(1, 4, A_)


@pytest.mark.parametrize("kw", ["until", "U", "U_"])
def test_until_spellings(kw):
    assert F(f"a > 0 {kw}[1, 4] b > 0") == Until(1, 4, A_, B_)
    assert F(f"a > 0 {kw}[1:4] b > 0") == Until(1, 4, A_, B_)


@pytest.mark.parametrize("kw", ["release", "R", "R_"])
def test_release_spellings(kw):
    assert F(f"a > 0 {kw}[1, 4] b > 0") == Release(1, 4, A_, B_)


def test_interval_bounds_are_constant_expressions():
    spec = parse_spec("param K = 10\nalways[floor(K / 3), 2 * K - 1] x > 0")
    assert spec.formula == Always(3, 19, p("x", ">", 0))
    assert F("always[0, 0] x > 0") == Always(0, 0, p("x", ">", 0))
    assert F("always[2.0, 3e0] x > 0") == Always(2, 3, p("x", ">", 0))
    assert isinstance(F("always[2.0, 3e0] x > 0").a, int)


def test_signals_may_be_named_like_short_keywords():
    assert F("G > 0 and F < 1") == And((p("G", ">", 0), p("F", "<", 1)))
    assert F("U > 0 until[0, 1] R > 0") == Until(0, 1, p("U", ">", 0), p("R", ">", 0))
    assert F("U > 0 U[0, 1] R > 0") == Until(0, 1, p("U", ">", 0), p("R", ">", 0))
    assert F("G[0, 1] F > 0") == Always(0, 1, p("F", ">", 0))
    assert F("F[0, 3] G > 1") == Eventually(0, 3, p("G", ">", 1))
    assert F("G in [0, 1]") == And((p("G", ">=", 0), p("G", "<=", 1)))
    assert F("max(G, F) > 0") == Pred(Call("max", (v("G"), v("F"))), ">", n(0))
    spec = parse_spec("signal G, F\nG > F")
    assert spec.formula == p("G", ">", "F")
    assert spec.signals == ["G", "F"]


def test_lets_may_be_named_like_short_keywords():
    assert parse_spec("let G = x > 0\nG and y > 0").formula == And((p("x", ">", 0), p("y", ">", 0)))
    assert parse_spec("let F = x > 0\nalways[0, 1] F").formula == Always(0, 1, p("x", ">", 0))


@pytest.mark.parametrize("name", ["truex", "android", "order", "notx", "input", "always_on", "until_x",
                                  "Fx", "Gx", "G_x", "ev_x", "alw_1", "release2", "eventually_", "inx"])
def test_names_that_start_with_keywords(name):
    assert F(f"{name} > 0") == p(name, ">", 0)


# ---------------------------------------------------------------------------- precedence

@pytest.mark.parametrize("text, expected", [
    # unary (not, always, eventually) binds tighter than until/release and the connectives
    ("not a > 0 and b > 0", And((Not(A_), B_))),
    ("not a > 0 or b > 0", Or((Not(A_), B_))),
    ("always[0, 1] a > 0 and b > 0", And((Always(0, 1, A_), B_))),
    ("eventually[0, 1] a > 0 or b > 0", Or((Eventually(0, 1, A_), B_))),
    ("always[0, 1] a > 0 -> b > 0", Implies(Always(0, 1, A_), B_)),
    ("not a > 0 until[0, 1] b > 0", Until(0, 1, Not(A_), B_)),
    ("always[0, 1] a > 0 until[0, 2] b > 0", Until(0, 2, Always(0, 1, A_), B_)),
    ("a > 0 until[0, 2] always[0, 1] b > 0", Until(0, 2, A_, Always(0, 1, B_))),
    ("a > 0 until[0, 2] not b > 0", Until(0, 2, A_, Not(B_))),
    ("not always[0, 1] eventually[2, 3] a > 0", Not(Always(0, 1, Eventually(2, 3, A_)))),
    ("always[0, 1] not eventually[2, 3] a > 0", Always(0, 1, Not(Eventually(2, 3, A_)))),
    # until / release: right-associative, tighter than and
    ("a > 0 until[0, 1] b > 0 until[0, 2] c > 0", Until(0, 1, A_, Until(0, 2, B_, C_))),
    ("a > 0 release[0, 1] b > 0 release[0, 2] c > 0", Release(0, 1, A_, Release(0, 2, B_, C_))),
    ("a > 0 until[0, 1] b > 0 release[0, 2] c > 0", Until(0, 1, A_, Release(0, 2, B_, C_))),
    ("a > 0 until[0, 1] b > 0 and c > 0", And((Until(0, 1, A_, B_), C_))),
    ("a > 0 and b > 0 until[0, 1] c > 0", And((A_, Until(0, 1, B_, C_)))),
    ("a > 0 or b > 0 release[0, 1] c > 0", Or((A_, Release(0, 1, B_, C_)))),
    ("(a > 0 until[0, 1] b > 0) until[0, 2] c > 0", Until(0, 2, Until(0, 1, A_, B_), C_)),
    # and before or
    ("a > 0 or b > 0 and c > 0", Or((A_, And((B_, C_))))),
    ("a > 0 and b > 0 or c > 0 and d > 0", Or((And((A_, B_)), And((C_, D_))))),
    # implies loosest, right-associative
    ("a > 0 -> b > 0 -> c > 0", Implies(A_, Implies(B_, C_))),
    ("(a > 0 -> b > 0) -> c > 0", Implies(Implies(A_, B_), C_)),
    ("a > 0 or b > 0 -> c > 0 and d > 0", Implies(Or((A_, B_)), And((C_, D_)))),
    ("a > 0 -> b > 0 or c > 0", Implies(A_, Or((B_, C_)))),
    # comparisons bind tighter than every logical operator
    ("x + 1 > y * 2 and z < 3", And((Pred(BinOp("+", v("x"), n(1)), ">", BinOp("*", v("y"), n(2))),
                                    p("z", "<", 3)))),
    ("not x - 1 >= 0", Not(Pred(BinOp("-", v("x"), n(1)), ">=", n(0)))),
    ("always[0, 1] x in [0, 1] and y > 0", And((Always(0, 1, And((p("x", ">=", 0), p("x", "<=", 1)))),
                                                p("y", ">", 0)))),
])
def test_precedence(text, expected):
    assert F(text) == expected


# --------------------------------------------------------------------------- definitions

def test_let_formula_and_expression():
    spec = parse_spec("let e = x * 2\nlet g = e > 1\nalways[0, 3] g")
    assert spec.formula == Always(0, 3, Pred(BinOp("*", v("x"), n(2)), ">", n(1)))
    assert [(d.name, d.kind, d.line) for d in spec.definitions] == [("e", "expression", 1),
                                                                   ("g", "formula", 2)]


def test_walrus_definitions():
    spec = parse_spec("e := x * 2\ng := e > 1\nalways[0, 3] g")
    assert spec.formula == Always(0, 3, Pred(BinOp("*", v("x"), n(2)), ">", n(1)))
    assert [d.kind for d in spec.definitions] == ["expression", "formula"]


def test_let_of_a_param_or_signal_is_an_expression():
    spec = parse_spec("param K = 3\nlet k = K\nlet s = x\ns > k")
    assert spec.formula == p("x", ">", 3)
    assert [d.kind for d in spec.definitions] == ["param", "expression", "expression"]


def test_let_may_alias_a_let():
    assert parse_spec("let g = x > 0\nlet h = g\nlet i = (h)\nnot i").formula == Not(p("x", ">", 0))


def test_param_may_be_a_constant_expression():
    spec = parse_spec("param K = 2\nparam H = max(K * 3, 1) - 1\nalways[0, H] x > K")
    assert spec.params == {"K": 2.0, "H": 5.0}
    assert spec.formula == Always(0, 5, p("x", ">", 2))


def test_params_are_not_signals():
    spec = parse_spec("param K = 2\nx + K > y")
    assert spec.signals == ["x", "y"]


def test_signal_declaration():
    spec = parse_spec("signal x, y\nsignals z\nx > 0 and y > z")
    assert spec.declared_signals == ("x", "y", "z")
    assert [(d.name, d.kind, d.line) for d in spec.definitions] == [
        ("x", "signal", 1), ("y", "signal", 1), ("z", "signal", 2)]


def test_declared_signal_need_not_be_used():
    spec = parse_spec("signal x, y\nx > 0")
    assert spec.signals == ["x"]
    assert spec.declared_signals == ("x", "y")


def test_signals_argument_restricts_names():
    assert parse_spec("x > 0 and y > 0", signals=["x", "y"]).signals == ["x", "y"]
    text = "x > 0 and y > 0"
    assert_located(parse_error(text, signals=["x"]), text, 1, 11, "unknown name `y`")


def test_signals_argument_adds_to_declarations():
    spec = parse_spec("signal x\nx > 0 and y > 0", signals=["y"])
    assert spec.signals == ["x", "y"]
    assert set(spec.declared_signals) == {"x", "y"}
    text = "signal x\nx > 0 and z > 0"
    assert_located(parse_error(text, signals=["y"]), text, 2, 11, "unknown name `z`")


def test_comments_and_semicolons():
    text = ("# header comment\n"
            "param K = 2;   # trailing comment\n"
            "\n"
            "let g = x > K; # another\n"
            "   # indented comment\n"
            "always[0, K] g;  # done\n"
            "# trailing comment line\n")
    spec = parse_spec(text)
    assert spec.formula == Always(0, 2, p("x", ">", 2))
    assert parse_spec("param K = 2; let g = x > K; g").formula == p("x", ">", 2)


def test_spans_of_inlined_lets_point_at_the_definition():
    spec = parse_spec("param K = 1\n\nlet g = x > K\nalways[0, 1] g and y < 2")
    preds = predicates(spec.formula)
    assert [q.span.line for q in preds] == [3, 4]
    assert preds[0].span.col == 9
    assert preds[1].span.col == 20


def test_parse_expression():
    e = parse_expression("x + 2 * K", constants={"K": 3.0}, names={"x"})
    assert e == BinOp("+", v("x"), BinOp("*", n(2), n(3))) or e == BinOp("+", v("x"), n(6))
    with pytest.raises(StlsynthError, match="unknown name `y`"):
        parse_expression("x + y", names={"x"})


# ------------------------------------------------------------------------------- errors

@pytest.mark.parametrize("text, line, col, fragment", [
    # syntax errors
    ("x > 0\ny > 0", 2, 1, "syntax error: unexpected `y`"),
    ("x > 0 and", 1, 10, "unexpected end of input"),
    ("always[0, 5]\n  x > 0 and", 2, 12, "unexpected end of input"),
    ("x > 3 and (y > 1", 1, 17, "unexpected end of input"),
    ("x > 0 @ y > 0", 1, 7, "unexpected character `@`"),
    ("always x > 0", 1, 8, "expected an interval"),
    ("eventually (x > 0)", 1, 12, "expected an interval"),
    ("always[0] x > 0", 1, 9, "syntax error"),
    ("always[] x > 0", 1, 8, "syntax error"),
    ("always[0, 1, 2] x > 0", 1, 12, "syntax error"),
    ("x > 0 until y > 0", 1, 13, "expected an interval"),
    ("max() > 0", 1, 5, "syntax error"),
    ("param K = 1", 1, 12, "unexpected end of input"),
    ("let g = x > 0", 1, 14, "unexpected end of input"),
    # bad bounds
    ("always[5, 2] x > 0", 1, 7, "empty interval [5, 2]"),
    ("always[-1, 2] x > 0", 1, 8, "negative"),
    ("eventually[0, -3] x > 0", 1, 15, "negative"),
    ("always[0, 2.5] x > 0", 1, 11, "not an integer"),
    ("param K = 1000\nalways[0, K/3] x > 0", 2, 11, "not an integer"),
    ("a > 0 until[0.5, 1] b > 0", 1, 13, "not an integer"),
    ("always[0, x] y > 0", 1, 11, "must be a constant"),
    ("always[0, 1/0] y > 0", 1, 11, "division by zero"),
    ("param K = 3\nalways[K, 1] x > 0", 2, 7, "empty interval [3, 1]"),
    # ==, unknown functions, arity
    ("x == 3", 1, 3, "`==` is not supported"),
    ("always[0,1] (x != 3)", 1, 16, "`!=` is not supported"),
    ("foo(x) > 0", 1, 1, "unknown function `foo`"),
    ("y > 1 and mx(x, 1) > 0", 1, 11, "unknown function `mx`"),
    ("abs(x, 1) > 0", 1, 1, "`abs` takes 1 argument(s), got 2"),
    ("x > 1 + min(x)", 1, 9, "`min` takes at least 2 argument(s), got 1"),
    ("sqrt() > 0", 1, 6, "syntax error"),
    # expressions where formulas are expected, and the other way round
    ("x + 1", 1, 1, "expected a formula, found an arithmetic expression"),
    ("always[0, 5] (x + 1)", 1, 15, "expected a formula"),
    ("always[0, 5] 3", 1, 14, "expected a formula"),
    ("always[0, 5] x", 1, 14, "`x` is a signal, not a formula"),
    ("x > 0 and y", 1, 11, "`y` is a signal, not a formula"),
    ("not x", 1, 5, "`x` is a signal, not a formula"),
    ("let e = x * 2\ne", 2, 1, "`e` is an expression, not a formula"),
    ("let e = x + 1\ne and y > 0", 2, 1, "`e` is an expression, not a formula"),
    ("param K = 3\nK and x > 0", 2, 1, "`K` is a parameter, not a formula"),
    ("(x > 0) + 1 > 0", 1, 2, "expected an arithmetic expression, found a formula"),
    ("let g = x > 0\ng + 1 > 0", 2, 1, "`g` is a formula, not an expression"),
    ("let g = x > 0\nalways[0, g] y > 0", 2, 11, "`g` is a formula, not an expression"),
    ("let f = not x\nf", 1, 13, "`x` is a signal, not a formula"),
    # undefined / recursive / out-of-order lets
    ("let goal = x > 0\nalways[0, 1] gaol", 2, 14, "`gaol` is a signal, not a formula"),
    ("let a = a > 0\na", 1, 9, "recursive definition"),
    ("let a = x > 0 and eventually[0, 2] a\na", 1, 36, "recursive definition"),
    ("let a = b > 0\nlet b = x > 0\na", 1, 9, "`b` is used before its definition on line 2"),
    ("let g = x > K\nparam K = 3\ng", 1, 13, "`K` is used before its definition on line 2"),
    ("param H = 2 * K\nparam K = 3\nx > H", 1, 15, "`K` is used before its definition on line 2"),
    # declared signals
    ("signal x, y\nx > 0 and z > 0", 2, 11, "unknown name `z`"),
    ("signal x, y\nx > 0 and yy > 0", 2, 11, "unknown name `yy`"),
    ("signal x\nlet goal = x > 0\nalways[0, 1] gaol", 3, 14, "unknown name `gaol`"),
    # params
    ("param K = x\nx > K", 1, 11, "must be a constant"),
    ("param K = 1/0\nx > K", 1, 11, "division by zero"),
    # duplicates and reserved names
    ("param K = 1\nparam K = 2\nx > K", 2, 7, "`K` is already defined on line 1"),
    ("param K = 1\nlet K = x > 0\nK", 2, 5, "`K` is already defined on line 1"),
    ("let g = x > 0\ng := x > 1\ng", 2, 1, "`g` is already defined on line 1"),
    ("signal x, x\nx > 0", 1, 11, "`x` is already defined on line 1"),
    ("signal x\nlet x = 1\nx > 0", 2, 5, "`x` is already defined on line 1"),
    ("let and = x > 0\nx > 0", 1, 5, "reserved"),
    ("param in = 3\nx > in", 1, 7, "reserved"),
    ("signal always\nx > 0", 1, 8, "reserved"),
    ("let max = x > 0\nx > 0", 1, 5, "reserved"),
])
def test_errors_are_located(text, line, col, fragment):
    assert_located(parse_error(text), text, line, col, fragment)


def test_self_referential_param_is_a_located_error():
    # (currently reported as "must be a constant (signals are not allowed)")
    text = "param K = K + 1\nx > K"
    err = parse_error(text)
    assert str(err).startswith("spec.stl:1:11: error: ")


def test_unknown_name_hints():
    assert "did you mean `y`?" in str(parse_error("signal x, y\nx > 0 and yy > 0"))
    assert "signal z" in str(parse_error("signal x, y\nx > 0 and z > 0"))
    assert "did you mean `floor`?" in str(parse_error("flor(x) > 0"))


def test_empty_and_comment_only_files_are_errors():
    err = parse_error("")
    assert str(err).startswith("spec.stl:1:1: error: syntax error: unexpected end of input")
    err = parse_error("# nothing here\n")
    assert str(err).startswith("spec.stl:1:")
    assert "unexpected end of input" in str(err)


def test_error_without_file_says_input():
    with pytest.raises(StlsynthError) as info:
        parse_formula("x ==")
    assert str(info.value).startswith("<input>:1:")


def test_load_spec_file_errors(tmp_path):
    with pytest.raises(StlsynthError) as info:
        load_spec(tmp_path / "missing.stl")
    assert str(info.value) == f"{tmp_path / 'missing.stl'}: error: no such file"
    (tmp_path / "dir.stl").mkdir()
    with pytest.raises(StlsynthError, match="cannot read spec"):
        load_spec(tmp_path / "dir.stl")
    (tmp_path / "bin.stl").write_bytes(b"\xff\xfe x > 0")
    with pytest.raises(StlsynthError, match="cannot read spec"):
        load_spec(tmp_path / "bin.stl")


def test_load_spec_error_names_the_file():
    text = (DATA / "syntax_error.stl").read_text()
    with pytest.raises(StlsynthError) as info:
        load_spec(DATA / "syntax_error.stl")
    assert_located(info.value, text, 3, 5, "`==` is not supported", file=str(DATA / "syntax_error.stl"))


def test_name_both_let_and_signal_is_an_error():
    # whichever statement is blamed, it is a located error that names `a`
    text = "signal x\nlet a = x > 0\nsignal a\na"
    err = parse_error(text)
    head = str(err).splitlines()[0]
    assert re.match(r"spec\.stl:[23]:\d+: error: `a` ", head), head
    assert "already defined" in head or "declared as a signal" in head
    assert len(str(err).splitlines()) == 3


def test_let_then_signal_duplicate_points_at_the_later_statement():
    text = "signal x\nlet a = x > 0\nsignal a\na"
    err = str(parse_error(text)).splitlines()[0]
    assert err.startswith("spec.stl:3:8: error: "), err


# ----------------------------------------------------------------------------- warnings

def _warnings(text: str) -> list[str]:
    return [w.render("w.stl") for w in parse_spec(text, "w.stl").warnings]


@pytest.mark.parametrize("text, line, col, op", [
    ("always[0,5] a > 0 and b > 0", 1, 1, "and"),
    ("eventually[0,5] a > 0 or b > 0", 1, 1, "or"),
    ("x > 0 and\n  G[0,5] a > 0 and b > 0", 2, 3, "and"),
    ("not always[0,5] a > 0 or b > 0", 1, 5, "or"),
    ("always[0,5] a in [0, 1] and b > 0", 1, 1, "and"),
    ("always[0,5] a > 0 and eventually[0,1] b > 0 and c > 0", 1, 1, "and"),
    ("let g = always[0,5] a > 0 and b > 0\ng", 1, 9, "and"),
])
def test_unparenthesised_temporal_operand_warns(text, line, col, op):
    ws = _warnings(text)
    assert ws, text
    assert ws[0].startswith(f"w.stl:{line}:{col}: warning: ")
    assert f"`{op}`" in ws[0]


def test_warning_for_nested_prefix_operators():
    # the warning points at one of the two prefix operators (the outer at col 1 or the inner at col 13)
    ws = _warnings("always[0,5] eventually[0,1] a > 0 and b > 0")
    assert len(ws) == 1
    assert re.match(r"w\.stl:1:(1|13): warning: .*`and`", ws[0]), ws[0]


def test_warning_count_for_two_ambiguous_operands():
    assert len(_warnings("always[0,5] a > 0 and eventually[0,1] b > 0 and c > 0")) == 2


@pytest.mark.parametrize("text", [
    "(always[0,5] a > 0) and b > 0",
    "always[0,5] (a > 0) and b > 0",
    "always[0,5] (a > 0 and b > 0)",
    "b > 0 and always[0,5] a > 0",
    "always[0,5] a > 0",
    "let g = a > 0\nalways[0,5] g and b > 0",
    "always[0,5] not (a > 0) and b > 0",
    "x > 0 and y > 0 or z > 0",
])
def test_no_warning_when_scope_is_explicit(text):
    assert _warnings(text) == []


def test_warnings_do_not_change_the_reading():
    assert F("always[0,5] a > 0 and b > 0") == And((Always(0, 5, A_), B_))


def test_warning_for_temporal_at_the_end_of_a_conjunction_followed_by_or():
    # read `(c > 0 and always[0,5] a > 0) or b > 0`: the operand `a > 0` is followed by `or`
    ws = _warnings("c > 0 and always[0,5] a > 0 or b > 0")
    assert len(ws) == 1
    assert ws[0].startswith("w.stl:1:11: warning: ") and "`or`" in ws[0]


def test_warning_for_temporal_in_until_right_operand_followed_by_and():
    ws = _warnings("p > 0 until[0,5] always[0,2] a > 0 and b > 0")
    assert len(ws) == 1
    assert ws[0].startswith("w.stl:1:18: warning: ") and "`and`" in ws[0]


def test_warning_for_negated_temporal_followed_by_implies():
    ws = _warnings("x > 0 and not always[0,1] a > 0 -> b > 0")
    assert len(ws) == 1
    assert ws[0].startswith("w.stl:1:15: warning: ")


@pytest.mark.parametrize("text", [
    "c > 0 and always[0,5] (a > 0) or b > 0",
    "x > 0 or always[0,5] a > 0",
    "p > 0 until[0,5] always[0,2] (a > 0) and b > 0",
    "(c > 0 and eventually[0,5] (a > 0)) or b > 0",
])
def test_no_warning_for_nested_explicit_scope(text):
    assert _warnings(text) == []


# -------------------------------------------------------------------------------- NNF

@pytest.mark.parametrize("text, expected", [
    ("not x > 0", p("x", "<=", 0)),
    ("not x >= 0", p("x", "<", 0)),
    ("not x < 0", p("x", ">=", 0)),
    ("not x <= 0", p("x", ">", 0)),
    ("not not x > 0", p("x", ">", 0)),
    ("not true", Const(False)),
    ("not false", Const(True)),
    ("not (a > 0 and b > 0)", Or((p("a", "<=", 0), p("b", "<=", 0)))),
    ("not (a > 0 or b > 0)", And((p("a", "<=", 0), p("b", "<=", 0)))),
    ("a > 0 -> b > 0", Or((p("a", "<=", 0), B_))),
    ("not (a > 0 -> b > 0)", And((A_, p("b", "<=", 0)))),
    ("not always[1, 3] a > 0", Eventually(1, 3, p("a", "<=", 0))),
    ("not eventually[1, 3] a > 0", Always(1, 3, p("a", "<=", 0))),
    ("not (a > 0 until[1, 3] b > 0)", Release(1, 3, p("a", "<=", 0), p("b", "<=", 0))),
    ("not (a > 0 release[1, 3] b > 0)", Until(1, 3, p("a", "<=", 0), p("b", "<=", 0))),
    ("not (x in [1, 2])", Or((p("x", "<", 1), p("x", ">", 2)))),
    ("always[0, 2] (a > 0 -> eventually[1, 2] b > 0)",
     Always(0, 2, Or((p("a", "<=", 0), Eventually(1, 2, B_))))),
    ("not always[0, 2] (a > 0 -> not eventually[1, 2] b > 0)",
     Eventually(0, 2, And((A_, Eventually(1, 2, B_))))),
])
def test_nnf(text, expected):
    f = F(text)
    assert nnf(f) == expected
    assert parse_spec(text).nnf == expected


def test_nnf_keeps_predicate_expressions():
    f = F("not (x + sin(y) >= 2 * z)")
    assert nnf(f) == Pred(BinOp("+", v("x"), Call("sin", (v("y"),))), "<", BinOp("*", n(2), v("z")))


def test_evaluation_form_folds_constants():
    assert evaluation_form(F("not (x > 0 and true)")) == p("x", "<=", 0)
    assert evaluation_form(F("x > 0 or true")) == Const(True)
    assert simplify(F("always[0, 3] (x > 0 and not false)")) == Always(0, 3, p("x", ">", 0))


# ----------------------------------------------------------------------------- horizon

@pytest.mark.parametrize("text, h", [
    ("x > 0", 0),
    ("true", 0),
    ("always[0, 5] x > 0", 5),
    ("always[2, 5] x > 0", 5),
    ("always[0, 5] eventually[1, 3] x > 0", 8),
    ("not always[0, 5] eventually[1, 3] x > 0", 8),
    ("a > 0 until[2, 4] always[0, 3] b > 0", 7),
    ("always[0, 6] a > 0 release[1, 2] b > 0", 8),
    ("always[0, 2] a > 0 and eventually[0, 10] b > 0", 10),
    ("always[0, 2] a > 0 -> eventually[3, 3] b > 0", 3),
    ("x in [0, 1] or eventually[4, 4] (y > 0 until[0, 2] z > 0)", 6),
])
def test_horizon(text, h):
    assert horizon(F(text)) == h
    assert parse_spec(text).horizon == h


def test_signals_in_order_of_first_appearance():
    assert signals(F("y > 0 and always[0, 1] x + y > z or w < sin(x)")) == ["y", "x", "z", "w"]
    assert parse_spec("param K = 1\nlet g = b > K\na < 0 until[0, 1] g").signals == ["a", "b"]
    assert parse_spec("true").signals == []


def test_predicates_in_traversal_order():
    f = F("a > 0 and (b > 0 or always[0, 1] c > 0)")
    assert predicates(f) == [A_, B_, C_]


# ----------------------------------------------------------------------------- printer

ROUND_TRIP_CASES = [
    "x > 0",
    "x >= -1 and x < -1.5 and -2 <= x",
    "not (x > 0)",
    "not not x > 0",
    "x - (y - z) > x / (y * z)",
    "(x + y) * z ^ 2 >= x ^ y ^ z",
    "(x ^ y) ^ z < 1",
    "-x ^ 2 > (-x) ^ 2",
    "x ^ -y > x - -y",
    "(-2) ^ x > 2 ^ -x",
    "abs(x - 3) <= 0.01",
    "min(x, y, z) < max(x, 1e-7, 1.5e20, 0.1)",
    "x > 0.30000000000000004 + y",
    "x > 12345678901234567890",
    "x in [1, 2] and y in [-1, 1]",
    "a > 0 and (b > 0 or c > 0)",
    "(a > 0 and b > 0) and c > 0",
    "a > 0 and (b > 0 and c > 0)",
    "(a > 0 or b > 0) or c > 0",
    "a > 0 -> b > 0 -> c > 0",
    "(a > 0 -> b > 0) -> c > 0",
    "always[0, 5] a > 0 and b > 0",
    "always[0, 5] (a > 0 and b > 0)",
    "always[0, 5] not eventually[1, 2] (a > 0 or b > 0)",
    "not always[0, 5] a > 0",
    "a > 0 until[1, 2] b > 0 until[0, 3] c > 0",
    "(a > 0 until[1, 2] b > 0) until[0, 3] c > 0",
    "(a > 0 or b > 0) until[1, 2] (c > 0 and d > 0)",
    "not (a > 0 until[1, 2] b > 0)",
    "always[0, 1] a > 0 until[0, 2] b > 0",
    "always[0, 1] (a > 0 until[0, 2] b > 0)",
    "a > 0 release[0, 2] eventually[1, 1] b > 0",
    "true and not false or eventually[0, 1] true",
    "G > 0 and F[0, 1] U > 0 until[0, 1] R > 0",
]


@pytest.mark.parametrize("text", ROUND_TRIP_CASES)
def test_printer_round_trip(text):
    f = F(text)
    printed = print_formula(f)
    assert F(printed) == f, printed
    assert print_formula(F(printed)) == printed


def test_printer_round_trips_the_example_and_its_nnf():
    spec = load_spec(DATA / "example.stl")
    for f in (spec.formula, spec.nnf, evaluation_form(spec.formula)):
        assert F(print_formula(f)) == f


def test_printer_parenthesises_predicates_under_prefix_operators():
    assert print_formula(F("always[0,5] x > 0")) == "always[0, 5] (x > 0)"
    assert print_formula(F("not x > 0")) == "not (x > 0)"
    assert print_formula(F("a > 0 U[1,2] b > 0")) == "a > 0 until[1, 2] b > 0"


@pytest.mark.parametrize("text, col", [("x > 1e400", 5), ("always[0, 1e400] x > 0", 11)])
def test_overflowing_literal_is_rejected(text, col):
    # accepting it as +inf would print as `inf`, which re-parses as a signal
    assert_located(parse_error(text), text, 1, col, "1e400")


# ------------------------------------------------ property: random specs round-trip

NAMES = ["x", "y", "z", "G", "F", "speed_1"]


def _numbers():
    return st.one_of(st.integers(0, 50).map(str),
                     st.sampled_from(["0.5", "1.25", "3e2", "1e-3", ".75", "2.", "0.1"]))


def _exprs():
    leaf = st.one_of(st.sampled_from(NAMES), _numbers())

    def extend(sub):
        return st.one_of(
            st.tuples(sub, st.sampled_from(["+", "-", "*", "/", "^"]), sub).map(lambda t: f"{t[0]} {t[1]} {t[2]}"),
            sub.map(lambda e: f"-{e}"),
            sub.map(lambda e: f"({e})"),
            st.tuples(st.sampled_from(["abs", "sin", "tanh", "floor", "exp"]), sub).map(lambda t: f"{t[0]}({t[1]})"),
            st.tuples(st.sampled_from(["min", "max"]), sub, sub).map(lambda t: f"{t[0]}({t[1]}, {t[2]})"),
        )
    return st.recursive(leaf, extend, max_leaves=4)


def _intervals():
    return st.tuples(st.integers(0, 4), st.integers(0, 4)).map(lambda t: f"[{min(t)}, {max(t)}]")


def _formulas():
    pred = st.one_of(
        st.tuples(_exprs(), st.sampled_from(["<", "<=", ">", ">="]), _exprs()).map(" ".join),
        st.tuples(st.sampled_from(NAMES), st.integers(-3, 0), st.integers(0, 3)).map(
            lambda t: f"{t[0]} in [{t[1]}, {t[2]}]"),
        st.sampled_from(["true", "false"]),
    )

    def extend(sub):
        return st.one_of(
            sub.map(lambda f: f"({f})"),
            st.tuples(st.sampled_from(["not", "!"]), sub).map(lambda t: f"{t[0]} {t[1]}"),
            st.tuples(st.sampled_from(["always", "eventually", "G", "F", "[]_", "<>_"]), _intervals(), sub).map(
                lambda t: f"{t[0]}{t[1]} {t[2]}"),
            st.tuples(sub, st.sampled_from(["until", "release", "U", "R"]), _intervals(), sub).map(
                lambda t: f"{t[0]} {t[1]}{t[2]} {t[3]}"),
            st.tuples(sub, st.sampled_from(["and", "&&", "or", "||", "->", "implies", "/\\", "\\/"]), sub).map(
                " ".join),
        )
    return st.recursive(pred, extend, max_leaves=6)


def _parse_or_discard(text: str):
    try:
        return F(text)
    except StlsynthError:
        assume(False)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_formulas())
def test_property_print_parse_round_trip(text):
    f = _parse_or_discard(text)
    printed = print_formula(f)
    g = F(printed)
    assert g == f, (text, printed)
    assert print_formula(g) == printed


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_formulas())
def test_property_nnf(text):
    f = _parse_or_discard(text)
    g = nnf(f)
    assert not any(isinstance(node, (Not, Implies)) for node in walk(g))
    assert nnf(g) == g
    assert nnf(Not(f)) == nnf(f, negate=True)
    assert nnf(Not(Not(f))) == g
    assert horizon(g) == horizon(f)
    assert sorted(signals(g)) == sorted(signals(f))
    assert F(print_formula(g)) == g


def test_caret_lines_up_under_tabs():
    """Regression: a source line indented with tabs had its caret shifted left."""
    from stlsynth.errors import StlsynthError
    from stlsynth.spec import parse_spec
    try:
        parse_spec("\t\talways[0, 2] (x >= @)\n", file="t.stl")
    except StlsynthError as exc:
        lines = str(exc).splitlines()
        src, caret = lines[-2], lines[-1]
        assert caret.startswith("    \t\t")
        assert src[len(caret) - 1] == "@"
    else:
        raise AssertionError("expected a parse error")
