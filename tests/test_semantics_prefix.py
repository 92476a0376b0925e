"""Robustness of a trace's first k steps (`robustness(..., known=k)`, algebra.Prefix): the
optimistic bound of online monitoring, against the brute-force reference, and its laws."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stlsynth.spec import parse_formula
from stlsynth.spec.printer import formula as to_text
from stlsynth.semantics import compile_spec, critical, robustness
from stlsynth.semantics.algebra import Prefix, algebra
from stlsynth.semantics.robustness import robustness_in

from . import reference as ref
from . import strategies as S

NAMES = list(S.SIGNALS)


@settings(max_examples=200)
@given(S.formula_and_trace(discrete=None, past=True), st.data())
def test_prefix_matches_reference(ft, data):
    f, (tr,) = ft
    known = data.draw(st.integers(0, len(tr["x"]) + 1))
    got = robustness(compile_spec(f), S.to_tensor([tr]), NAMES, known=known).item()
    want = ref.rob(f, tr, 0, known=known)
    assert got == want or math.isclose(got, want, rel_tol=1e-12), (to_text(f), tr, known)
    # the critical algebra (its own until traversal) under the same prefix carries the same value
    tracked = critical(compile_spec(f), S.to_tensor([tr]), NAMES, alg=Prefix(algebra("critical"), known))
    assert tracked.value.item() == got, (to_text(f), tr, known)


@settings(max_examples=100)
@given(S.formula_and_trace(discrete=None), st.data())
def test_prefix_bounds_every_continuation_and_tightens(ft, data):
    """No trace that agrees on the first k steps scores higher; knowing more steps never raises
    the bound; knowing all of them is the trace's robustness; LB4TL stays below exact."""
    f, (tr,) = ft
    cs = compile_spec(f)
    x = S.to_tensor([tr])
    T = x.shape[1]
    known = data.draw(st.integers(0, T))
    values = st.lists(st.sampled_from(S.DISCRETE_VALUES), min_size=T, max_size=T)
    other = S.to_tensor([{s: data.draw(values) for s in S.SIGNALS}])
    continued = torch.cat([x[:, :known], other[:, known:]], dim=1)
    bound = robustness(cs, x, NAMES, known=known).item()
    assert robustness(cs, continued, NAMES).item() <= bound
    if known < T:
        assert robustness(cs, x, NAMES, known=known + 1).item() <= bound
    assert robustness(cs, x, NAMES, known=T).item() == robustness(cs, x, NAMES).item()
    smooth = robustness(cs, x, NAMES, semantics="lb4tl", b=3.0, known=known).item()
    assert smooth <= bound or math.isclose(smooth, bound, rel_tol=1e-12, abs_tol=1e-12)


def test_prefix_counts_always_and_defers_eventually():
    cs = compile_spec(parse_formula("always[0, 4] x > 0 and eventually[0, 4] x > 5"))
    x = torch.tensor([[1.0, 2.0, -1.0, 3.0, 6.0]])[..., None]
    assert [robustness(cs, x, ["x"], known=k).item() for k in (0, 1, 2, 3, 5)] == [math.inf, 1.0, 1.0, -1.0, -1.0]
    lone = compile_spec(parse_formula("eventually[0, 4] x > 5"))
    assert robustness(lone, x, ["x"], known=4).item() == math.inf  # step 4 could still reach the goal
    assert robustness(lone, x, ["x"], known=5).item() == 1.0
    # the smooth bound's gradient reaches only the known steps
    y = x.clone().requires_grad_(True)
    robustness(cs, y, ["x"], semantics="lb4tl", b=5.0, known=3).backward()
    assert y.grad is not None and bool((y.grad[0, 3:] == 0).all()) and float(y.grad[0, 2, 0]) > 0.5


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=None), st.data())
def test_finite_stand_in_is_the_guarded_prefix(ft, data):
    """Without past operators the smooth prefix replaces +inf by a finite stand-in (so the fused
    reductions apply, no guard): the same value wherever that is finite, a stand-in-sized one
    where it is +inf, and the same gradient of the clamped objective the warm start climbs."""
    f, (tr,) = ft
    cs = compile_spec(f)
    known = data.draw(st.integers(0, len(tr["x"])))
    b = data.draw(st.sampled_from([0.5, 3.0, 15.0]))
    out = []
    for alg in (Prefix(algebra("lb4tl", b), known, finite=True), Prefix(algebra("lb4tl", b, True), known)):
        x = S.to_tensor([tr]).requires_grad_(True)
        value = robustness_in(alg, cs, x, NAMES)
        if value.requires_grad:  # (not for a constant formula)
            torch.clamp(value, max=1.0).sum().backward()
        grad = torch.zeros_like(x) if x.grad is None else x.grad
        assert bool(torch.isfinite(grad).all())
        out.append((value.item(), grad))
    (finite, g_finite), (guarded, g_guarded) = out
    if guarded == math.inf:
        assert finite > 1e100, (to_text(f), tr, known)
    elif guarded == -math.inf:  # the constant false (constants stay infinite: folded away elsewhere)
        assert finite == guarded, (to_text(f), tr, known)
    else:
        assert math.isclose(finite, guarded, rel_tol=1e-9, abs_tol=1e-9), (to_text(f), tr, known)
    assert torch.allclose(g_finite, g_guarded, rtol=1e-9, atol=1e-9), (to_text(f), tr, known)
    # and robustness(..., known=) takes the finite path for such specs
    direct = robustness(cs, S.to_tensor([tr]), NAMES, semantics="lb4tl", b=b, known=known).item()
    assert direct == finite
