"""Indexed families: constant tables `param g = [...]` with `g[i]` (1-based), indexed signals
`x[i]` (the signal `x<i>`), parametric definitions `let f(i, j) = ...` and quantified
`and(i in a..b) ...` / `or(...)`, expanded at resolve time into the ordinary AST."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stlsynth.errors import StlsynthError
from stlsynth.spec import load_spec, parse_formula, parse_spec
from stlsynth.spec import ast as A
from stlsynth.spec.printer import formula as to_text
from stlsynth.semantics import compile_spec, critical, robustness

from .cli_util import invoke

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).with_name("data")


def located(text: str, line: int, col: int, fragment: str) -> StlsynthError:
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, "spec.stl")
    head = str(info.value).splitlines()[0]
    assert head.startswith(f"spec.stl:{line}:{col}: error: ") and fragment in head, head
    return info.value


def test_tables_indexed_signals_and_quantifiers():
    spec = parse_spec("param g = [1, 2.5, 3]\nlet above(i) = x[i] > g[i]\nand(i in 1..3) above(i)")
    assert spec.formula == parse_formula("x1 > 1 and x2 > 2.5 and x3 > 3")
    assert spec.compact == "and(i in 1..3) above(i)"


def test_nested_quantifier_with_dependent_bounds():
    spec = parse_spec("let apart(i, j) = abs(x[i] - x[j]) > 1\nand(i in 1..3, j in i+1..3) apart(i, j)")
    assert spec.formula == parse_formula("abs(x1 - x2) > 1 and abs(x1 - x3) > 1 and abs(x2 - x3) > 1")


def test_or_quantifier_over_time_offsets():
    """The issue's `or(i in 0..T-1)`: g1 at i, g2 later, both within T, written once."""
    spec = parse_spec("param T = 3\n"
                      "or(i in 0..T-1) (eventually[i, i] x > 0 and eventually[i+1, T] y > 0)")
    assert spec.formula == parse_formula(
        "(eventually[0, 0] x > 0 and eventually[1, 3] y > 0) or "
        "(eventually[1, 1] x > 0 and eventually[2, 3] y > 0) or "
        "(eventually[2, 2] x > 0 and eventually[3, 3] y > 0)")


def test_expression_family_and_one_element_range():
    spec = parse_spec("let d(i) = x[i] - x[i + 1]\nand(i in 2..2) d(i) > 0")
    assert spec.formula == parse_formula("x2 - x3 > 0")


@pytest.mark.parametrize("word, value", [("and", True), ("or", False)])
def test_empty_range_folds_with_a_warning(word, value):
    spec = parse_spec(f"param N = 0\n{word}(i in 1..N) x[i] > 0")
    assert spec.formula == A.Const(value)
    assert len(spec.warnings) == 1 and "ranges over nothing" in spec.warnings[0].message


def test_indexed_signals_obey_declarations():
    parse_spec("x[2] > 0", signals=["x1", "x2"])
    located("signal x1\nx[2] > 0", 2, 1, "unknown name `x2`")


@pytest.mark.parametrize("text, line, col, fragment", [
    ("param g = [1, 2]\nx > g[3]", 2, 7, "index 3 is out of range: table `g` has 2 entries"),
    ("param g = [1, 2]\nx > g[0]", 2, 7, "out of range"),
    ("param g = [1, 2]\nx > g[y]", 2, 7, "an index must be a constant integer"),
    ("param g = [1, 2]\nx > g[1.5]", 2, 7, "not an integer"),
    ("param g = [1, 2]\nx > g", 2, 5, "`g` is a table"),
    ("param c = 2\nx > c[1]", 2, 5, "cannot be indexed"),
    ("x[-1] > 0", 1, 3, "negative"),
    ("param g = [1, y]\nx > 0", 1, 15, "table `g` must hold constants"),
    ("let f(i) = x[i] > 0\nf(1, 2)", 2, 1, "`f` takes 1 argument(s), got 2"),
    ("let f(i) = x[i] > 0\nf(y)", 2, 3, "argument `i` of `f` must be a constant integer"),
    ("let f(i) = x[i] > 0\nf > 0", 2, 1, "`f` takes arguments"),
    ("let f(i) = x[i] > 0\nf(1) > 0", 2, 1, "is a formula, not an expression"),
    ("let f(i, i) = x[i] > 0\nf(1, 1)", 1, 10, "repeated"),
    ("let f(i) = f(i) and x > 0\nf(1)", 1, 12, "recursive definition"),
    ("and(i in 1..y) x[i] > 0", 1, 13, "a range bound must be a constant integer"),
    ("and(i in 1..2) i", 1, 16, "`i` is an integer, not a formula"),
])
def test_errors_are_located(text, line, col, fragment):
    located(text, line, col, fragment)


def test_a_table_cannot_be_overridden_by_a_value():
    with pytest.raises(StlsynthError, match="table"):
        parse_spec("param g = [1, 2]\nx > g[1]", params={"g": 3.0})


def test_quantifier_needs_its_own_operator_after_a_conjunct():
    """`p and and(i in ...) q` (a quantifier is a prefix operator, like always)."""
    spec = parse_spec("x0 > 0 and and(i in 1..2) x[i] > 0")
    assert spec.formula == parse_formula("x0 > 0 and (x1 > 0 and x2 > 0)")


def test_a_definition_ending_before_a_quantifier_line():
    spec = parse_spec("let g = x0 > 0\nand(i in 1..2) x[i] > 0 and g")
    assert spec.formula == parse_formula("(x1 > 0 and x2 > 0) and x0 > 0")


def test_printer_round_trip_of_the_expansion():
    spec = load_spec(ROOT / "specs" / "multi_dubins10" / "spec.stl")
    assert parse_formula(to_text(spec.formula)) == spec.formula


# ------------------------------------------------------------------ multi_dubins10

def test_multi_dubins10_with_families_is_the_written_out_spec():
    new = load_spec(ROOT / "specs" / "multi_dubins10" / "spec.stl")
    old = load_spec(DATA / "multi_dubins10_expanded.stl")
    assert len((ROOT / "specs" / "multi_dubins10" / "spec.stl").read_text().splitlines()) <= 20
    assert new.formula == old.formula and new.signals == old.signals and new.horizon == old.horizon
    g = torch.Generator().manual_seed(0)
    X = 12 * torch.rand(5, 61, 20, generator=g, dtype=torch.float64)
    names = [f"{c}{i}" for i in range(1, 11) for c in "xy"]
    for sem in ("exact", "lb4tl"):
        assert torch.equal(robustness(compile_spec(new), X, names, semantics=sem),
                           robustness(compile_spec(old), X, names, semantics=sem))
    a, b = critical(compile_spec(new), X, names), critical(compile_spec(old), X, names)
    assert torch.equal(a.value, b.value) and torch.equal(a.pred, b.pred) and torch.equal(a.time, b.time)


def test_check_shows_compact_form_and_expanded_size():
    r = invoke("check", ROOT / "specs" / "multi_dubins10" / "spec.stl")
    assert r.exit_code == 0, r.stderr
    assert "formula (as written): (and(i in 1..10)" in r.stdout
    assert "expanded: 220 predicates" in r.stdout
    assert "family" in r.stdout and "table" in r.stdout


# ------------------------------------------------------------------ random families

@settings(max_examples=60)
@given(lo=st.integers(-1, 4), hi=st.integers(-1, 5), lo2=st.integers(0, 3), n=st.integers(1, 5),
       conj=st.booleans(), data=st.data())
def test_random_families_expand_like_the_written_out_formula(lo, hi, lo2, n, conj, data):
    lo, hi = max(lo, 0), max(hi, 0)
    table = data.draw(st.lists(st.sampled_from([0.5, 1.0, -2.0, 3.25]), min_size=n, max_size=n))
    word = "and" if conj else "or"
    text = (f"param c = [{', '.join(map(repr, table))}]\n"
            f"let p(i, j) = x[i] - y[j] > c[1 + mod(i + j, {n})]\n"
            f"{word}(i in {lo}..{hi}, j in i+{lo2}..{hi + 1}) eventually[0, j] p(i, j)")
    spec = parse_spec(text)
    parts = [f"eventually[0, {j}] (x{i} - y{j} > {table[(i + j) % n]!r})"
             for i in range(lo, hi + 1) for j in range(i + lo2, hi + 2)]
    if not parts:
        assert spec.formula == A.Const(conj)
        return
    want = parse_formula(f" {word} ".join(parts))
    assert spec.formula == want, text
