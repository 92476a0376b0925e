"""A family that expands past the documented limit is a located error, fast (never a hang):
quantifier iterations count against MAX_NODES as they happen, the expanded formula obeys
MAX_NODES and MAX_DEPTH like a written-out one, definitions cannot recurse or chain too deep."""

from __future__ import annotations

import time

import pytest

from stlsynth.errors import StlsynthError
from stlsynth.spec import parse_spec
from stlsynth.spec.nesting import MAX_CALL_DEPTH, MAX_NODES


def _fails_fast(text: str, fragment: str, line: int | None = 1) -> None:
    t0 = time.perf_counter()
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, "spec.stl")
    assert time.perf_counter() - t0 < 10
    head = str(info.value).splitlines()[0]
    assert head.startswith(f"spec.stl:{line or ''}") and fragment in head, head


def test_a_huge_range():
    _fails_fast("and(i in 1..1000000000) x[i] > 0", f"more than {MAX_NODES:,}")


def test_nested_ranges():
    _fails_fast("and(i in 1..1000, j in 1..1000) x[i] - x[j] > 0", f"more than {MAX_NODES:,}")


def test_an_empty_body_does_not_make_it_free():
    _fails_fast("and(i in 1..1000000000) true", f"more than {MAX_NODES:,}")


def test_exponential_sharing_through_definitions():
    lines = ["let f0(i) = x[i] > 0"] + [f"let f{k}(i) = f{k - 1}(i) and f{k - 1}(i + 1)" for k in range(1, 30)]
    _fails_fast("\n".join(lines) + "\nf29(1)", "too large", line=31)


def test_a_chain_of_definitions_too_deep():
    lines = ["let f0(i) = x[i] > 0"] + [f"let f{k}(i) = f{k - 1}(i + 1)" for k in range(1, MAX_CALL_DEPTH + 3)]
    _fails_fast("\n".join(lines) + f"\nf{MAX_CALL_DEPTH + 2}(1)", "nested too deeply", line=None)


def test_within_the_limit_it_expands():
    spec = parse_spec("and(i in 1..100, j in i+1..100) x[i] - x[j] > 0")
    assert len(spec.formula.args) == 100 * 99 // 2
