"""Past-time operators (once, historically, since, and trigger, since's dual; `next`): grammar,
NNF, horizon, every algebra and the compiled evaluator, against the brute-force reference.

Steps before 0 do not exist: `once` over none is false (-inf), `historically` true (+inf), and
`since` needs its witness at a step >= 0.  Formulas are evaluated at every defined step (at
step 0 alone a past operator sees almost nothing).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings

from stlsynth.errors import StlsynthError
from stlsynth.spec import ast as A
from stlsynth.spec import parse_formula, parse_spec
from stlsynth.spec.printer import formula as to_text
from stlsynth.spec.rewrite import horizon, nnf, simplify
from stlsynth.semantics import compile_spec, critical, robustness, robustness_signal

from . import reference as ref
from . import strategies as S

NAMES = list(S.SIGNALS)
INF = math.inf
PAST = dict(past=True)


def _n(f, tr) -> int:
    return len(tr["x"]) - ref.horizon(f)


# ------------------------------------------------------------------------ grammar

@pytest.mark.parametrize("text, expected", [
    ("once[1, 3] (x > 0)", A.Once(1, 3, A.Pred(A.Var("x"), ">", A.Num(0.0)))),
    ("O[1, 3] (x > 0)", A.Once(1, 3, A.Pred(A.Var("x"), ">", A.Num(0.0)))),
    ("H [0:2] (x > 0)", A.Historically(0, 2, A.Pred(A.Var("x"), ">", A.Num(0.0)))),
    ("historically[0, 2] (x > 0)", A.Historically(0, 2, A.Pred(A.Var("x"), ">", A.Num(0.0)))),
    ("x > 0 since[1, 2] y > 0", A.Since(1, 2, A.Pred(A.Var("x"), ">", A.Num(0.0)),
                                        A.Pred(A.Var("y"), ">", A.Num(0.0)))),
    ("x > 0 S[1, 2] y > 0", A.Since(1, 2, A.Pred(A.Var("x"), ">", A.Num(0.0)),
                                    A.Pred(A.Var("y"), ">", A.Num(0.0)))),
    ("x > 0 trigger[0, 2] y > 0", A.Trigger(0, 2, A.Pred(A.Var("x"), ">", A.Num(0.0)),
                                            A.Pred(A.Var("y"), ">", A.Num(0.0)))),
    ("next x > 0", A.Eventually(1, 1, A.Pred(A.Var("x"), ">", A.Num(0.0)))),
    # O, H, S are keywords only before an interval: signals and params may use the names
    ("O + H + S > 0", A.Pred(A.BinOp("+", A.BinOp("+", A.Var("O"), A.Var("H")), A.Var("S")), ">",
                             A.Num(0.0))),
])
def test_parse(text, expected):
    assert parse_formula(text) == expected


def test_param_named_h_with_historically():
    spec = parse_spec("param H = 2\nH[0, H] (x > H)")
    assert spec.formula == A.Historically(0, 2, A.Pred(A.Var("x"), ">", A.Num(2.0)))


def test_the_issue_example_g1_then_g2():
    spec = parse_spec("param T = 4\nlet g1 = x > 0\nlet g2 = y > 0\neventually[1, T] (g2 and once[1, T] g1)")
    assert spec.horizon == 4
    tr = {"x": [1.0, -1.0, -1.0, -1.0, -1.0], "y": [-1.0, -1.0, 2.0, -1.0, -1.0]}
    assert robustness(compile_spec(spec), S.to_tensor([tr]), NAMES).item() == 1.0
    # g2 before g1 does not count
    tr = {"x": [-1.0, -1.0, -1.0, 3.0, -1.0], "y": [-1.0, 2.0, -1.0, -1.0, -1.0]}
    assert robustness(compile_spec(spec), S.to_tensor([tr]), NAMES).item() == -1.0


@pytest.mark.parametrize("text, col, fragment", [
    ("once[3, 1] (x > 0)", 5, "empty interval"),
    ("x > 0 since[0, y] y > 0", 16, "constant"),
    ("historically[0.5, 2] (x > 0)", 14, "not an integer"),
])
def test_errors_are_located(text, col, fragment):
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, "spec.stl")
    head = str(info.value).splitlines()[0]
    assert head.startswith(f"spec.stl:1:{col}: error: ") and fragment in head, head


@pytest.mark.parametrize("word", ["once", "historically", "since", "trigger", "next"])
def test_keywords_are_reserved(word):
    with pytest.raises(StlsynthError, match="reserved"):
        parse_spec(f"let {word} = x > 0\nx > 0")


def test_nnf_duals():
    f = parse_formula("not (once[1, 2] (x > 0) and (x > 0) since[0, 3] (y > 0))")
    assert to_text(nnf(f)) == ("historically[1, 2] (x <= 0) or "
                               "x <= 0 trigger[0, 3] y <= 0")


@pytest.mark.parametrize("text, h", [
    ("once[1, 5] (x > 0)", 0),
    ("once[1, 5] eventually[0, 3] (x > 0)", 2),
    ("once[3, 5] eventually[0, 2] (x > 0)", 0),
    ("eventually[1, 7] (y > 0 and once[1, 7] (x > 0))", 7),
    ("eventually[2, 4] (x > 0) since[1, 9] eventually[0, 6] (y > 0)", 5),
    ("historically[0, 2] next (x > 0)", 1),
])
def test_horizon(text, h):
    assert horizon(parse_formula(text)) == h == ref.horizon(parse_formula(text))


# ------------------------------------------------------------- hand-computed values

CASES = [
    ("eventually[3, 3] once[1, 2] (x > 0)", {"x": [1.0, 5.0, -2.0, 7.0]}, 5.0),
    ("eventually[1, 1] once[2, 3] (x > 0)", {"x": [4.0, 1.0]}, -INF),       # window before 0
    ("once[0, 3] (x > 0)", {"x": [2.0, 9.0]}, 2.0),                          # only step 0 exists
    ("once[1, 3] (x > 0)", {"x": [2.0, 9.0]}, -INF),
    ("historically[1, 3] (x > 0)", {"x": [2.0, 9.0]}, INF),
    ("eventually[2, 2] historically[0, 5] (x > 0)", {"x": [3.0, 1.0, 2.0]}, 1.0),
    ("eventually[1, 1] historically[2, 3] (x > 0)", {"x": [3.0, 1.0]}, INF),
    # since: witness k' in [k-b, k-a], k' >= 0; left on (k', k] (k' excluded; empty min = +inf)
    ("eventually[3, 3] ((x > 0) since[1, 3] (y > 0))",
     {"x": [0.0, 4.0, 2.0, 3.0], "y": [5.0, -1.0, -1.0, -1.0]}, 2.0),
    ("eventually[1, 1] ((x > 0) since[0, 0] (y > 0))", {"x": [1.0, -9.0], "y": [0.0, 3.0]}, 3.0),
    ("eventually[2, 2] ((x > 0) since[1, 5] (y > 0))",
     {"x": [1.0, -3.0, 2.0], "y": [4.0, 1.0, 9.0]}, 1.0),
    ("eventually[2, 2] not ((x > 0) since[1, 5] (y > 0))",
     {"x": [1.0, -3.0, 2.0], "y": [4.0, 1.0, 9.0]}, -1.0),
    ("eventually[2, 2] ((x > 0) trigger[1, 5] (y > 0))",
     {"x": [1.0, -3.0, 2.0], "y": [4.0, 1.0, 9.0]}, 2.0),
    ("(x > 0) since[1, 3] (y > 0)", {"x": [1.0], "y": [1.0]}, -INF),
    ("next (x > 0)", {"x": [0.0, 3.0]}, 3.0),
    ("eventually[1, 4] (y > 0 and once[1, 4] (x > 0))",
     {"x": [1.0, -1.0, -1.0, -1.0, -1.0], "y": [-1.0, -1.0, 2.0, -1.0, -1.0]}, 1.0),
    # constants under past operators do not fold before step a
    ("eventually[0, 3] once[2, 3] true", {"x": [0.0] * 4}, INF),
    ("always[0, 3] once[2, 3] true", {"x": [0.0] * 4}, -INF),
    ("always[0, 3] historically[2, 3] false", {"x": [0.0] * 4}, -INF),
    ("eventually[0, 1] historically[2, 3] false", {"x": [0.0] * 2}, INF),
]


def _tensor(trace):
    names = sorted(trace)
    return torch.tensor([list(zip(*(trace[n] for n in names)))], dtype=torch.float64), names


@pytest.mark.parametrize("text,trace,expected", CASES, ids=[c[0] for c in CASES])
def test_hand_computed(text, trace, expected):
    f = parse_formula(text)
    x, names = _tensor(trace)
    cs = compile_spec(f)
    assert robustness(cs, x, names).item() == expected
    assert ref.rob(f, trace, 0) == expected
    c = critical(cs, x, names)
    assert c.value.item() == expected
    lb = robustness(cs, x, names, semantics="lb4tl", b=15.0).item()
    assert lb <= expected and not math.isnan(lb)
    if math.isinf(expected):
        assert lb == expected and c.pred.item() == -1


def test_critical_time_of_once():
    f = parse_formula("eventually[4, 4] once[1, 3] (x > 0)")
    tr = {"x": [0.0, 7.0, 2.0, 7.0, 0.0]}
    c = critical(compile_spec(f), S.to_tensor([{**tr, "y": [0.0] * 5}]), NAMES)
    assert (c.value.item(), c.pred.item(), c.time.item()) == (7.0, 0, 1)  # the earliest of the ties


# --------------------------------------------------------------- against the reference

@settings(max_examples=200)
@given(S.formula_and_trace(discrete=None, **PAST))
def test_exact_matches_reference(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    x = S.to_tensor([tr])
    assert robustness(cs, x, NAMES).item() == ref.rob(f, tr, 0), (to_text(f), tr)
    n = _n(f, tr)
    sig = robustness_signal(cs, x, NAMES)
    assert sig[0, :n].tolist() == ref.rob_signal(f, tr, n), (to_text(f), tr)


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=True, **PAST))
def test_critical_matches_brute_force(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    c = critical(cs, S.to_tensor([tr]), NAMES)
    assert (c.value.item(), c.pred.item(), c.time.item()) == ref.brute_critical(cs.formula, tr), \
        (to_text(cs.formula), tr)
    if c.pred.item() >= 0:  # the value is that predicate's, at that time
        assert ref.pred_value(cs.predicates[c.pred.item()], tr, c.time.item()) == c.value.item()


@settings(max_examples=150)
@given(S.formula_and_trace(discrete=None, **PAST))
def test_nnf_and_simplify_preserve_robustness(ft):
    f, (tr,) = ft
    n = _n(f, tr)
    want = ref.rob_signal(f, tr, n)
    g = nnf(f)
    assert ref.rob_signal(g, tr, n) == want, (to_text(f), to_text(g))
    assert ref.rob_signal(nnf(f, negate=True), tr, n) == [-v for v in want]
    s = simplify(g)
    assert ref.horizon(s) <= ref.horizon(f)
    assert ref.rob_signal(s, tr, n) == want, (to_text(f), to_text(s), tr)


@settings(max_examples=200)
@given(S.formulas(nonlinear=True, **PAST))
def test_horizon_and_printer_round_trip(f):
    assert horizon(f) == ref.horizon(f) == compile_spec(f).horizon
    text = to_text(f)
    assert parse_formula(text) == f, text


@settings(max_examples=100)
@given(S.formula_and_trace(discrete=None, **PAST))
def test_lb4tl_is_a_finite_lower_bound(ft):
    f, (tr,) = ft
    x = S.to_tensor([tr])
    cs = compile_spec(f)
    ex = robustness(cs, x, NAMES).item()
    for sem in ("lb4tl", "logsumexp"):
        sm = robustness(cs, x, NAMES, semantics=sem, b=15.0).item()
        assert not math.isnan(sm), (to_text(f), tr)
        assert math.isinf(sm) == math.isinf(ex) or sem == "lb4tl" and sm == -INF
    lb = robustness(cs, x, NAMES, semantics="lb4tl", b=15.0).item()
    assert lb <= ex + 1e-12 * (1 + abs(ex)) if math.isfinite(ex) else lb <= ex
    # converges to exact as b grows
    if math.isfinite(ex):
        assert ex - robustness(cs, x, NAMES, semantics="lb4tl", b=1e5).item() <= 1e-2


@settings(max_examples=30, deadline=None)
@given(S.formula_and_trace(discrete=False, constants=True, batch=2, **PAST))
def test_smooth_gradients_are_finite(ft):
    """Infinite robustness inside (windows before step 0) never makes a nan gradient."""
    f, traces = ft
    x = S.to_tensor(traces).requires_grad_(True)
    for sem in ("lb4tl", "logsumexp"):
        r = robustness(compile_spec(f), x, NAMES, semantics=sem, b=15.0)
        if torch.isfinite(r).all():
            (g,) = torch.autograd.grad(r.sum(), x)
            assert torch.isfinite(g).all(), (to_text(f), sem)
            x.grad = None


def test_smooth_gradient_matches_finite_differences():
    f = parse_formula("eventually[1, 4] ((y > 0 and once[1, 3] (x > 0)) or x > 0 since[1, 2] y > 1)")
    x = torch.randn(2, 5, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    cs = compile_spec(f)
    for sem in ("lb4tl", "logsumexp"):
        assert torch.autograd.gradcheck(lambda t, sem=sem: robustness(cs, t, NAMES, semantics=sem, b=2.0),
                                        (x.requires_grad_(True),), eps=1e-6, atol=1e-5, rtol=1e-4)


# ----------------------------------------------------------------- compiled evaluator

numba = pytest.importorskip("numba")


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(S.formula_and_trace(discrete=True, batch=4, **PAST))
def test_compiled_evaluator_equals_torch(ft):
    from stlsynth.fast.spec_engine import FastCritical
    f, traces = ft
    cs = compile_spec(f)
    x = S.to_tensor(traces)
    v, p, t = FastCritical(cs, S.SIGNALS)(x.numpy())
    want = critical(cs, x, S.SIGNALS)
    np.testing.assert_array_equal(v, want.value.numpy())
    np.testing.assert_array_equal(p, want.pred.numpy())
    np.testing.assert_array_equal(t, want.time.numpy())
