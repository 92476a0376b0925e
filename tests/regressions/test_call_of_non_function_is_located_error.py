"""`NAME(...)` is a call only of a function: of a param, a definition or a signal it is a
located error saying what NAME is (it used to read `unknown function` -- or, across a line
break, to swallow the next formula)."""

from __future__ import annotations

import pytest

from stlsynth.errors import StlsynthError
from stlsynth.spec import parse_spec


@pytest.mark.parametrize("text, line, col, what", [
    ("param R = 1.5\nalways[0, 3] (x < R (x + 1))", 2, 19, "a parameter"),
    ("let d = x - 1\neventually[0, 3] d(x) > 0", 2, 18, "a definition without arguments"),
    ("signal x, y\nalways[0, 3] x(y) > 0", 2, 14, "a signal"),
    # a formula line ending in a param, continued by `(`: the same error, at the param
    ("param R = 2\nalways[0, 3] x > R\n(y > 0)", 2, 18, "a parameter"),
])
def test_call_of_a_non_function(text, line, col, what):
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, "spec.stl")
    head = str(info.value).splitlines()[0]
    assert head.startswith(f"spec.stl:{line}:{col}: error: "), head
    assert what in head and "not a function" in head
    assert "product" in (info.value.hint or "")


def test_unknown_function_still_suggests():
    with pytest.raises(StlsynthError, match="unknown function `sqr`") as info:
        parse_spec("sqr(x) > 0")
    assert "sqrt" in info.value.hint
