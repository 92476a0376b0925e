"""LB4TL smooth robustness: a lower bound of the exact robustness, within an analytic gap, smooth,
and numerically stable; and the logsumexp (stlcg) semantics approximating exact as b grows."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from stlsynth.spec import ast as A
from stlsynth.spec import parse_formula
from stlsynth.spec.printer import formula as to_text
from stlsynth.spec.rewrite import nnf
from stlsynth.semantics import compile_spec, robustness

from . import reference as ref
from . import strategies as S

NAMES = list(S.SIGNALS)
LN2 = math.log(2.0)
SWISH = 0.27846  # LambertW(1/e) = 0.278464..., rounded up


def clog2(n: int) -> int:
    return math.ceil(math.log2(n)) if n > 1 else 0


def gap_bound(f, b: float, c_min: float = LN2, c_max: float = SWISH) -> float:
    """A (loose) bound on exact - smooth, by recursion over the positive normal form of f.

    Each binary min level loses at most c_min/b, each binary max level c_max/b, n-ary and windowed
    reductions are balanced trees (depth ceil(log2 n)); until/release = G/F[0,a-1] p combined with a
    balanced tree over the w = b-a+1 clamp-map compositions (one min and one max level each).
    """
    if isinstance(f, (A.Pred, A.Const)):
        return 0.0
    if isinstance(f, A.And):
        return max(gap_bound(g, b, c_min, c_max) for g in f.args) + clog2(len(f.args)) * c_min / b
    if isinstance(f, A.Or):
        return max(gap_bound(g, b, c_min, c_max) for g in f.args) + clog2(len(f.args)) * c_max / b
    if isinstance(f, A.Always):
        return gap_bound(f.arg, b, c_min, c_max) + clog2(f.b - f.a + 1) * c_min / b
    if isinstance(f, A.Eventually):
        return gap_bound(f.arg, b, c_min, c_max) + clog2(f.b - f.a + 1) * c_max / b
    if isinstance(f, (A.Until, A.Release)):
        w = f.b - f.a + 1
        inner = max(gap_bound(f.left, b, c_min, c_max), gap_bound(f.right, b, c_min, c_max))
        g = inner + clog2(w) * (c_min + c_max) / b
        if f.a > 0:
            # prefix G[0,a-1] p (or F for release) and the final combination
            g += clog2(f.a) * max(c_min, c_max) / b + max(c_min, c_max) / b
        return g
    raise TypeError(f"not in positive normal form: {f!r}")


def smooth(f, x, sem="lb4tl", b=15.0):
    return robustness(compile_spec(f), x, NAMES, semantics=sem, b=b)


def exact(f, x):
    return robustness(compile_spec(f), x, NAMES)


B_VALUES = st.sampled_from([0.5, 1.0, 3.0, 15.0, 100.0])


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=None), B_VALUES)
def test_lb4tl_is_a_lower_bound_within_the_gap(ft, b):
    f, (tr,) = ft
    x = S.to_tensor([tr])
    ex = exact(f, x).item()
    assert ex == ref.rob(f, tr, 0)
    lb = smooth(f, x, b=b).item()
    if math.isinf(ex):  # folded to true/false: nothing smooth left
        assert lb == ex
        return
    assert math.isfinite(lb)
    # lower bound (up to floating-point rounding of the smooth ops themselves)
    assert lb <= ex + 1e-12 * (1 + abs(ex)), (to_text(f), tr, b, lb, ex)
    bound = gap_bound(nnf(f), b)
    assert ex - lb <= bound * 1.0 + 1e-9, (to_text(f), tr, b, ex - lb, bound)


@settings(max_examples=100)
@given(S.formula_and_trace(discrete=None, constants=False))
def test_lb4tl_converges_to_exact(ft):
    f, (tr,) = ft
    x = S.to_tensor([tr])
    ex = exact(f, x).item()
    errs = []
    for b in (10.0, 1e2, 1e4):
        lb = smooth(f, x, b=b).item()
        assert lb <= ex + 1e-12 * (1 + abs(ex))
        errs.append(ex - lb)
        assert ex - lb <= gap_bound(nnf(f), b) + 1e-9
    # b = 1e4: within about depth * 1e-4
    assert errs[-1] <= ref.depth(f) * 1e-4 + 1e-9, (to_text(f), tr, errs)


def test_lb4tl_gap_is_attained_for_equal_operands():
    # the bounds per level are tight: equal operands lose exactly ln2/b (min) ...
    x = torch.tensor([[[1.0, 0.0]]], dtype=torch.float64)
    for b in (1.0, 15.0, 1e3):
        lb = smooth(parse_formula("(x > 0) and (x > 0)"), x, b=b).item()
        assert lb == pytest.approx(1.0 - LN2 / b, rel=1e-12)
        # ... and smax(a, a) = a exactly
        assert smooth(parse_formula("(x > 0) or (x > 0)"), x, b=b).item() == pytest.approx(1.0, rel=1e-15)
    # the worst max gap is W(1/e)/b at a - c = W(1/e)/b * (1 + 1/W) ~ 1.2785/b
    b = 10.0
    d = 1.2784645427610738 / b
    x = torch.tensor([[[d, 0.0]]], dtype=torch.float64)
    lb = smooth(parse_formula("(x > 0) or (y > 0)"), x, b=b).item()
    assert d - lb == pytest.approx(0.2784645427610738 / b, rel=1e-9)


def test_lb4tl_rejects_bad_b():
    x = torch.zeros(1, 1, 2, dtype=torch.float64)
    f = parse_formula("x > 0")
    for b in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            smooth(f, x, b=b)


@pytest.mark.parametrize("b", [1.0, 15.0, 1e3])
@settings(max_examples=25)
@given(f=S.formulas(constants=False), seed=st.integers(0, 2**16), scale=st.sampled_from([1.0, 1e2, 1e4]))
def test_lb4tl_float32_finite_value_and_gradient(b, f, seed, scale):
    gen = torch.Generator().manual_seed(seed)
    steps = ref.horizon(f) + 1 + seed % 3
    x = (scale * torch.randn(2, steps, 2, generator=gen)).to(torch.float32).requires_grad_(True)
    r = smooth(f, x, b=b)
    assert r.dtype == torch.float32
    assert torch.isfinite(r).all(), (to_text(f), b, scale, r)
    r.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all(), (to_text(f), b, scale)
    # a lower bound up to float32 rounding of the inputs' magnitude
    ex = exact(f, x.detach().double())
    assert (r.detach().double() <= ex + 1e-5 * scale).all()


def test_lb4tl_float32_extreme_magnitudes():
    f = parse_formula("always[0, 3] ((x > 0) until[0, 2] (y < 0)) or eventually[1, 4] "
                      "((x - y >= 1) release[1, 3] (2*x + y <= 0))")
    for b in (1.0, 15.0, 1e3):
        for scale in (1e-4, 1.0, 1e4):
            for pattern in ("alternating", "constant"):
                if pattern == "constant":
                    x = torch.full((1, 8, 2), scale, dtype=torch.float32)
                else:
                    sign = torch.tensor([1.0, -1.0]).repeat(8)[:16].reshape(1, 8, 2)
                    x = (scale * sign).to(torch.float32)
                x.requires_grad_(True)
                r = smooth(f, x, b=b)
                r.sum().backward()
                assert torch.isfinite(r).all() and torch.isfinite(x.grad).all(), (b, scale, pattern)
                # and still the lower bound, within the analytic gap (float32 rounding aside)
                ex = exact(f, x.detach().double())
                r64 = r.detach().double()
                assert (r64 <= ex + 1e-5 * scale).all(), (b, scale, pattern)
                assert (ex - r64 <= gap_bound(nnf(f), b) + 1e-5 * scale).all(), (b, scale, pattern)


@settings(max_examples=20)
@given(f=S.formulas(constants=False, max_leaves=5), seed=st.integers(0, 2**16),
       b=st.sampled_from([2.0, 15.0]), sem=st.sampled_from(["lb4tl", "logsumexp"]))
def test_smooth_gradients_match_finite_differences(f, seed, b, sem):
    gen = torch.Generator().manual_seed(seed)
    steps = ref.horizon(f) + 1 + seed % 2
    x = torch.randn(2, steps, 2, generator=gen, dtype=torch.float64).requires_grad_(True)
    cs = compile_spec(f)
    assert torch.autograd.gradcheck(
        lambda t: robustness(cs, t, NAMES, semantics=sem, b=b), (x,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_lb4tl_gradient_is_exact_at_ties():
    # at a == c both operands share the gradient (softmax weights 1/2), no nan
    x = torch.tensor([[[1.0, 1.0]]], dtype=torch.float64, requires_grad=True)
    r = smooth(parse_formula("(x > 0) and (y > 0)"), x, b=15.0)
    r.backward()
    assert torch.allclose(x.grad, torch.tensor([[[0.5, 0.5]]], dtype=torch.float64))


# ------------------------------------------------------------------- logsumexp

@settings(max_examples=80)
@given(S.formula_and_trace(discrete=None, constants=False))
def test_logsumexp_approximates_exact_as_b_grows(ft):
    f, (tr,) = ft
    x = S.to_tensor([tr])
    ex = exact(f, x).item()
    # logsumexp's soft min/max err by at most ln2/b per binary level, in either direction
    for b in (1e2, 1e4):
        v = smooth(f, x, sem="logsumexp", b=b).item()
        assert math.isfinite(v)
        assert abs(v - ex) <= gap_bound(nnf(f), b, LN2, LN2) + 1e-9, (to_text(f), tr, b, v, ex)


def test_logsumexp_is_not_a_lower_bound():
    x = torch.tensor([[[1.0, 0.0]]], dtype=torch.float64)
    f = parse_formula("(x > 0) or (x > 0)")
    v = smooth(f, x, sem="logsumexp", b=10.0).item()
    assert v == pytest.approx(1.0 + LN2 / 10.0, rel=1e-12)  # over-estimates the max
    lb = smooth(f, x, sem="lb4tl", b=10.0).item()
    assert lb <= 1.0


@settings(max_examples=60)
@given(S.formula_and_trace(discrete=None, constants=False), B_VALUES)
def test_fused_and_tree_reductions_agree(ft, b):
    """Fused windows/lists (one log-sum-exp for LB4TL's associative smin) equal the balanced
    binary tree of smin nodes they replace, which large windows still use (FUSE_LIMIT)."""
    import importlib
    R = importlib.import_module("stlsynth.semantics.robustness")  # the module, not the function
    f, (tr,) = ft
    cs = compile_spec(f)
    x = S.to_tensor([tr])
    fused = robustness(cs, x, S.SIGNALS, "lb4tl", b)
    saved = R.FUSE_LIMIT
    try:
        R.FUSE_LIMIT = -1
        tree = robustness(cs, x, S.SIGNALS, "lb4tl", b)
    finally:
        R.FUSE_LIMIT = saved
    assert torch.allclose(fused, tree, rtol=1e-12, atol=1e-12), (fused, tree)
