"""A definition ends at the end of its line: it never swallows the formula on the next line.

Newlines used to be whitespace, so a `let` whose body ended in a name followed by a formula
starting with `(` parsed as a call (`R(always ...)`) and the file had no formula left
(`unexpected end of input`).  Now a definition ends with `;` or its line, unless a bracket is
open, the line ends in an operator, or the next line starts with and/or/implies.
"""

from __future__ import annotations

import glob
from pathlib import Path

import pytest

from stlsynth.errors import StlsynthError
from stlsynth.spec import load_spec, parse_spec
from stlsynth.spec.printer import formula as text_of

from ..cli_util import invoke

ISSUE = """param R = 1.5
let obstacle = x*x + y*y <= R*R
(always[0, 10] not obstacle) and (eventually[0, 10] x > 3)
"""


def test_the_issue_example_parses():
    spec = parse_spec(ISSUE)
    assert text_of(spec.formula) == ("always[0, 10] not (x * x + y * y <= 2.25) and "
                                     "eventually[0, 10] (x > 3)")


def test_the_issue_example_checks(tmp_path):
    path = tmp_path / "spec.stl"
    path.write_text(ISSUE)
    result = invoke("check", path)
    assert result.exit_code == 0, result.stderr


@pytest.mark.parametrize("body, rest", [
    ("x > R", "(x < 5)"),                       # ends in a name, next line starts with (
    ("x > 1; ", "(x < 5)"),                     # ; still ends it
    ("x + y", "(x < 5)"),
    ("abs(x)", "-(x) < 5"),                     # next line starts with unary minus
])
def test_definition_followed_by_a_formula(body, rest):
    spec = parse_spec(f"param R = 2\nlet d = {body}\n{rest}\n")
    assert [d.name for d in spec.definitions] == ["R", "d"]


@pytest.mark.parametrize("text, expected", [
    # the line ends in an operator: the definition continues
    ("let g = x > 0 and\n  y > 0\ng", "x > 0 and y > 0"),
    ("let e = x +\n  y\ne > 1", "x + y > 1"),
    ("let g = always[0, 2]\n  x > 0\ng", "always[0, 2] (x > 0)"),
    # an open bracket: the definition continues
    ("let g = (x > 0\n  or y > 0)\ng", "x > 0 or y > 0"),
    ("let g = x in [0,\n 1]\ng", "x >= 0 and x <= 1"),
    ("let e = max(x,\n y)\ne > 0", "max(x, y) > 0"),
    # the next line starts with and / or / implies: the definition continues
    ("let g = x > 0\n  and y > 0\ng", "x > 0 and y > 0"),
    ("let g = x > 0\n  || y > 0\ng", "x > 0 or y > 0"),
    ("let g = x > 0\n  -> y > 0\ng", "x > 0 -> y > 0"),
    # comments and blank lines between statements
    ("param K = 2   # two\n\n# a comment\nlet g = x > K  # g\n\n\ng\n", "x > 2"),
    # the final formula spans lines freely
    ("let g = x > 0\ng\nand\n(y > 0)\n", "x > 0 and y > 0"),
])
def test_continuation_rules(text, expected):
    assert text_of(parse_spec(text).formula) == expected


def test_two_definitions_on_two_lines_are_two():
    spec = parse_spec("let a = x > 0\nlet b = y > 0\na and b")
    assert [d.name for d in spec.definitions] == ["a", "b"]


def test_a_formula_after_a_definition_on_one_line_needs_a_semicolon():
    parse_spec("let a = x > 0; a")
    with pytest.raises(StlsynthError, match="1:15"):
        parse_spec("let a = x > 0 a", "spec.stl")


def test_shipped_specs_parse_to_their_formulas():
    """Every shipped spec parses (the printer output is pinned by the case-study tests)."""
    root = Path(__file__).parents[2]
    files = sorted(glob.glob(str(root / "specs/**/*.stl"), recursive=True)
                   + glob.glob(str(root / "bench/reference_specs/*.stl")))
    assert len(files) >= 6
    for f in files:
        spec = load_spec(f)
        assert spec.horizon > 0 and spec.definitions
