"""Vectorised robustness (stlsynth.semantics) against the brute-force reference, on random formulas."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stlsynth.spec import ast as A
from stlsynth.spec import parse_formula
from stlsynth.spec.printer import formula as to_text
from stlsynth.spec.rewrite import conjuncts, horizon, nnf, predicates, simplify
from stlsynth.semantics import compile_spec, critical, robustness, robustness_signal

from . import reference as ref
from . import strategies as S

NAMES = list(S.SIGNALS)


def close(a: float, b: float, rel: float = 1e-12) -> bool:
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= rel * (1.0 + abs(a) + abs(b))


def _defined_length(f, tr) -> int:
    return len(tr["x"]) - ref.horizon(f)


# ------------------------------------------------------------------- exact values

@settings(max_examples=200)
@given(S.formula_and_trace(discrete=None))
def test_exact_matches_reference_at_time_zero_and_over_signal(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    x = S.to_tensor([tr])
    r0 = robustness(cs, x, NAMES)
    assert r0.shape == (1,) and r0.dtype == torch.float64
    expected0 = ref.rob(f, tr, 0)
    # linear predicates on float64: the same IEEE operations, so bit for bit
    assert r0.item() == expected0, (to_text(f), tr)

    sig = robustness_signal(cs, x, NAMES)
    n = _defined_length(f, tr)
    assert sig.shape[0] == 1 and sig.shape[1] >= n  # longer only if folded to fewer windows
    assert sig[0, :n].tolist() == ref.rob_signal(f, tr, n), (to_text(f), tr)


@settings(max_examples=80)
@given(S.formula_and_trace(discrete=False, nonlinear=True, max_leaves=5))
def test_exact_matches_reference_nonlinear_predicates(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    sig = robustness_signal(cs, S.to_tensor([tr]), NAMES)[0].tolist()
    n = _defined_length(f, tr)
    for k, want in enumerate(ref.rob_signal(f, tr, n)):
        assert close(sig[k], want), (to_text(f), tr, k, sig[k], want)


@settings(max_examples=60)
@given(st.data())
def test_batch_equals_one_by_one(data):
    f = data.draw(S.formulas())
    batch = data.draw(S.traces_for(f, discrete=data.draw(st.booleans()), batch=4))
    cs = compile_spec(f)
    x = S.to_tensor(batch)
    together = robustness_signal(cs, x, NAMES)
    crit = critical(cs, x, NAMES)
    for i, tr in enumerate(batch):
        alone = robustness_signal(cs, S.to_tensor([tr]), NAMES)
        assert torch.equal(together[i], alone[0])
        c1 = critical(cs, S.to_tensor([tr]), NAMES)
        assert (crit.value[i].item(), crit.pred[i].item(), crit.time[i].item()) == \
            (c1.value.item(), c1.pred.item(), c1.time.item())
        assert together[i, 0].item() == ref.rob(f, tr, 0)


@settings(max_examples=40)
@given(S.formula_and_trace())
def test_signal_column_order_does_not_matter(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    x = S.to_tensor([tr])
    swapped = x.flip(-1)  # columns y, x
    assert torch.equal(robustness_signal(cs, x, ["x", "y"]),
                       robustness_signal(cs, swapped, ["y", "x"]))


@settings(max_examples=80)
@given(S.formula_and_trace(discrete=False))
def test_float32(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    x32 = S.to_tensor([tr], torch.float32)
    sig = robustness_signal(cs, x32, NAMES)
    assert sig.dtype == torch.float32
    n = _defined_length(f, tr)
    # reference on the float32-rounded trace, in float64
    tr32 = {s: x32[0, :, j].double().tolist() for j, s in enumerate(NAMES)}
    for k, want in enumerate(ref.rob_signal(f, tr32, n)):
        got = sig[0, k].item()
        if math.isinf(want):
            assert got == want
        else:
            assert abs(got - want) <= 1e-5 * (1 + abs(want)), (to_text(f), tr, k, got, want)
    c = critical(cs, x32, NAMES)
    assert c.value.dtype == torch.float32
    assert torch.equal(c.value, sig[:, 0])


# ------------------------------------------------------------------ critical

def _check_critical(cs, f, tr, dtype=torch.float64):
    x = S.to_tensor([tr], dtype)
    c = critical(cs, x, NAMES)
    exact = robustness(cs, x, NAMES)
    assert c.value.dtype == exact.dtype and c.pred.dtype == torch.int64 and c.time.dtype == torch.int64
    # bit for bit the exact robustness
    assert torch.equal(c.value, exact), (to_text(f), tr, c, exact)
    pid, t = c.pred.item(), c.time.item()
    if pid < 0:
        assert math.isinf(c.value.item()) and isinstance(cs.formula, A.Const)
        return c
    assert 0 <= pid < len(cs.predicates)
    assert 0 <= t < len(tr["x"])
    # the predicate's own value at the critical time, by brute force and through the API
    assert ref.pred_value(cs.predicates[pid], tr, t) == c.value.item(), (to_text(f), tr, pid, t)
    env = {s: x[:, :, j] for j, s in enumerate(NAMES)}
    assert cs.predicate_value(pid, env)[0, t].item() == c.value.item()
    return c


@settings(max_examples=200)
@given(S.formula_and_trace(discrete=None))
def test_critical_value_is_exact_and_is_the_predicate_value(ft):
    f, (tr,) = ft
    _check_critical(compile_spec(f), f, tr)


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=True))
def test_critical_tie_rule_matches_brute_force(ft):
    """Provenance under ties (earliest time, then lowest id), against the table evaluated literally."""
    f, (tr,) = ft
    cs = compile_spec(f)
    c = _check_critical(cs, f, tr)
    value, pid, t = ref.brute_critical(cs.formula, tr)
    assert (c.value.item(), c.pred.item(), c.time.item()) == (value, pid, t), \
        (to_text(cs.formula), tr)


# --------------------------------------------------------------- rewrites and printer

def _no_not_or_implies(f) -> bool:
    if isinstance(f, (A.Not, A.Implies)):
        return False
    return all(_no_not_or_implies(c) for c in A.children(f))


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=None))
def test_nnf_and_simplify_preserve_robustness(ft):
    f, (tr,) = ft
    n = _defined_length(f, tr)
    want = ref.rob_signal(f, tr, n)
    g = nnf(f)
    assert _no_not_or_implies(g)
    assert ref.horizon(g) == ref.horizon(f)
    assert ref.rob_signal(g, tr, n) == want, (to_text(f), to_text(g), tr)
    neg = nnf(f, negate=True)
    assert ref.rob_signal(neg, tr, n) == [-v for v in want]
    s = simplify(g)
    assert isinstance(s, A.Const) or not any(isinstance(c, A.Const) for c in _nodes(s))
    assert ref.horizon(s) <= ref.horizon(f)
    assert ref.rob_signal(s, tr, n) == want, (to_text(f), to_text(s), tr)


def _nodes(f):
    yield f
    for c in A.children(f):
        yield from _nodes(c)


@settings(max_examples=200)
@given(S.formulas(nonlinear=True))
def test_horizon_matches_independent_recursion(f):
    assert horizon(f) == ref.horizon(f)
    assert compile_spec(f).horizon == ref.horizon(f)
    assert predicates(compile_spec(f).formula) == list(compile_spec(f).predicates)


@settings(max_examples=200)
@given(S.formulas(nonlinear=True))
def test_printer_round_trip(f):
    text = to_text(f)
    assert parse_formula(text) == f, text
    assert to_text(parse_formula(text)) == text


@settings(max_examples=60)
@given(S.formula_and_trace())
def test_printed_formula_evaluates_the_same(ft):
    f, (tr,) = ft
    g = parse_formula(to_text(f))
    x = S.to_tensor([tr])
    assert torch.equal(robustness(compile_spec(g), x, NAMES), robustness(compile_spec(f), x, NAMES))


@settings(max_examples=30)
@given(S.formulas())
def test_trace_of_exactly_horizon_plus_one_steps_is_accepted(f):
    h = ref.horizon(f)
    cs = compile_spec(f)
    tr = {"x": [0.5] * (h + 1), "y": [-1.0] * (h + 1)}
    assert robustness(cs, S.to_tensor([tr]), NAMES).item() == ref.rob(f, tr, 0)
    from stlsynth.errors import StlsynthError
    if h > 0:
        short = {"x": [0.5] * h, "y": [-1.0] * h}
        with pytest.raises(StlsynthError):
            robustness(cs, S.to_tensor([short]), NAMES)


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=None))
def test_conjuncts_split_robustness_exactly(ft):
    """rho(f) = min over conjuncts(f) (always distributed over and), by the brute-force evaluator."""
    f, (tr,) = ft
    g = simplify(nnf(f))
    parts = conjuncts(g)
    assert parts and all(ref.horizon(p) <= ref.horizon(g) for p in parts)
    assert not any(isinstance(p, A.And) for p in parts)
    if isinstance(g, A.Const):
        return
    assert min(ref.rob(p, tr) for p in parts) == ref.rob(g, tr), (to_text(g), tr)


def test_conjuncts_distribute_always():
    f = parse_formula("always[0, 5] (x > 1 and always[1, 2] (y > 0 and z > 0)) and eventually[0, 3] x > 2")
    assert [to_text(p) for p in conjuncts(f)] == [
        "always[0, 5] (x > 1)", "always[0, 5] always[1, 2] (y > 0)",
        "always[0, 5] always[1, 2] (z > 0)", "eventually[0, 3] (x > 2)"]
