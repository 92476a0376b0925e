"""Hand-computed robustness cases (formula, trace, expected), critical explanations, error paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stlsynth.errors import StlsynthError
from stlsynth.spec import parse_formula, parse_spec
from stlsynth.semantics import compile_spec, critical, robustness, robustness_signal

from . import reference as ref

INF = math.inf


def tensor(trace: dict[str, list[float]], dtype=torch.float64):
    names = sorted(trace)
    cols = [trace[n] for n in names]
    return torch.tensor([list(zip(*cols))], dtype=dtype), names


def rob0(text: str, trace: dict, **kw) -> float:
    x, names = tensor(trace)
    return robustness(compile_spec(parse_formula(text)), x, names, **kw).item()


# (formula, trace, expected robustness at time 0), each computed by hand from the table
CASES = [
    # predicates and expressions
    ("x >= 1", {"x": [3.0]}, 2.0),
    ("x > 1", {"x": [3.0]}, 2.0),
    ("x <= 1", {"x": [3.0]}, -2.0),
    ("x < 1", {"x": [3.0]}, -2.0),
    ("1 <= x", {"x": [3.0]}, 2.0),
    ("x - y <= 0.5", {"x": [1.0], "y": [2.0]}, 1.5),
    ("2*x + y >= 1", {"x": [1.0], "y": [-3.0]}, -2.0),
    ("-x >= 1", {"x": [-3.0]}, 2.0),
    ("x / 2 >= 1", {"x": [3.0]}, 0.5),
    ("x^2 + y^2 <= 4", {"x": [1.0], "y": [1.0]}, 2.0),
    ("abs(x - 3) <= 0.5", {"x": [3.25]}, 0.25),
    ("sqrt(x) >= 1", {"x": [4.0]}, 1.0),
    ("exp(x) > 1", {"x": [0.0]}, 0.0),
    ("log(x) >= 0", {"x": [1.0]}, 0.0),
    ("max(x, y) > 1", {"x": [0.0], "y": [3.0]}, 2.0),
    ("min(x, y) > 1", {"x": [0.0], "y": [3.0]}, -1.0),
    ("floor(x) >= 1", {"x": [1.7]}, 0.0),
    ("ceil(x) <= 1", {"x": [1.2]}, -1.0),
    ("tanh(x) >= 0", {"x": [0.0]}, 0.0),
    ("sin(x) + cos(x) >= 1", {"x": [0.0]}, 0.0),
    ("tan(x) <= 0", {"x": [0.0]}, 0.0),
    # boolean operators
    ("not (x > 0)", {"x": [2.0]}, -2.0),
    ("(x > 0) and (y > 0)", {"x": [2.0], "y": [-1.0]}, -1.0),
    ("(x > 0) or (y > 0)", {"x": [2.0], "y": [-1.0]}, 2.0),
    ("(x > 0) -> (y > 0)", {"x": [1.0], "y": [-2.0]}, -1.0),
    ("(x > 0) -> (y > 0)", {"x": [-3.0], "y": [-2.0]}, 3.0),
    ("(x > 0) and (x > 1) and (x > 2) and (x > 3)", {"x": [5.0]}, 2.0),
    ("x in [3, 7]", {"x": [4.0]}, 1.0),
    ("not (x in [3, 7])", {"x": [4.0]}, -1.0),
    # always / eventually
    ("always[0, 3] (x > 0)", {"x": [1.0, 2.0, 3.0, 1.5]}, 1.0),
    ("eventually[0, 3] (x > 0)", {"x": [1.0, 2.0, 3.0, 1.5]}, 3.0),
    ("always[1, 2] (x > 0)", {"x": [-5.0, 2.0, 3.0, -7.0]}, 2.0),
    ("eventually[2, 2] (x > 0)", {"x": [9.0, 9.0, -1.0]}, -1.0),
    ("always[0, 1] eventually[1, 2] (x > 0)", {"x": [0.0, 1.0, -1.0, 2.0]}, 1.0),
    # until: k' in [k+a, k+b]; left on [k, k') (k' excluded; empty min = +inf)
    ("(x >= 0) until[1, 2] (y >= 0)", {"x": [1.0, -3.0, 1.0], "y": [0.0, 2.0, -5.0]}, 1.0),
    ("(x > 0) until[0, 2] (x < 0)", {"x": [1.0, 1.0, -1.0]}, 1.0),
    ("(x > 0) until[0, 0] (y > 0)", {"x": [-9.0], "y": [2.0]}, 2.0),  # left not read at all
    ("(x > 0) until[1, 1] (y > 0)", {"x": [-1.0, -9.0], "y": [5.0, 3.0]}, -1.0),
    ("(x > 0) until[2, 3] (y > 0)", {"x": [4.0, 1.0, -3.0, 0.0], "y": [0.0, 0.0, 2.0, 6.0]}, 1.0),
    # release (dual): min over k' of max(q(k'), max of p on [k, k'))
    ("(x <= 0) release[1, 2] (y <= 0)", {"x": [1.0, -3.0, 1.0], "y": [0.0, 2.0, -5.0]}, -1.0),
    ("(x <= 0) release[0, 2] (x >= 0)", {"x": [1.0, 1.0, -1.0]}, -1.0),
    ("(x > 0) release[0, 0] (y > 0)", {"x": [9.0], "y": [-2.0]}, -2.0),
    ("(x > 0) release[1, 2] (y > 0)", {"x": [-1.0, 4.0, 0.0], "y": [7.0, -3.0, -2.0]}, -1.0),
    ("not ((x > 0) until[1, 2] (y > 0))", {"x": [-1.0, 4.0, 0.0], "y": [7.0, 3.0, 2.0]}, 1.0),
    # true / false and their folding
    ("true", {"x": [0.0]}, INF),
    ("false", {"x": [0.0]}, -INF),
    ("not true", {"x": [0.0]}, -INF),
    ("false -> (x > 0)", {"x": [-1.0]}, INF),
    ("(x > 0) -> false", {"x": [1.0]}, -1.0),
    ("(x > 0) and true", {"x": [-1.0]}, -1.0),
    ("(x > 0) or true", {"x": [-1.0]}, INF),
    ("(x > 0) and false", {"x": [5.0]}, -INF),
    ("(x > 0) or false", {"x": [5.0]}, 5.0),
    ("always[0, 2] true", {"x": [0.0, 0.0, 0.0]}, INF),
    ("eventually[0, 2] false", {"x": [0.0, 0.0, 0.0]}, -INF),
    ("true until[0, 2] (x > 0)", {"x": [1.0, -2.0, 3.0, 0.5]}, 3.0),
    ("false until[0, 2] (x > 0)", {"x": [1.0, -2.0, 3.0, 0.5]}, 1.0),
    ("false until[1, 2] (x > 0)", {"x": [1.0, -2.0, 3.0, 0.5]}, -INF),
    ("(x > 0) until[0, 2] true", {"x": [1.0, -2.0, 3.0, 0.5]}, INF),
    ("(x > 0) until[2, 3] true", {"x": [1.0, -2.0, 3.0, 0.5]}, -2.0),
    ("(x > 0) until[1, 2] false", {"x": [1.0, -2.0, 3.0, 0.5]}, -INF),
    ("(x > 0) release[2, 3] false", {"x": [1.0, -2.0, 3.0, 0.5]}, 1.0),
    ("(x > 0) release[0, 2] false", {"x": [1.0, -2.0, 3.0, 0.5]}, -INF),
    ("(x > 0) release[0, 3] true", {"x": [1.0, -2.0, 3.0, 0.5]}, INF),
    ("false release[1, 2] (x > 0)", {"x": [1.0, -2.0, 3.0, 0.5]}, -2.0),
    ("true release[0, 2] (x > 0)", {"x": [1.0, -2.0, 3.0, 0.5]}, 1.0),
    ("true release[1, 2] (x > 0)", {"x": [1.0, -2.0, 3.0, 0.5]}, INF),
]


@pytest.mark.parametrize("text,trace,expected", CASES, ids=[c[0] for c in CASES])
def test_hand_computed(text, trace, expected):
    got = rob0(text, trace)
    if math.isinf(expected):
        assert got == expected
    else:
        assert got == pytest.approx(expected, abs=1e-15)
    # the brute-force reference agrees with the hand computation too
    assert ref.rob(parse_formula(text), trace, 0) == pytest.approx(expected, abs=1e-15)
    # and the critical value is the robustness, bit for bit
    x, names = tensor(trace)
    cs = compile_spec(parse_formula(text))
    c = critical(cs, x, names)
    assert torch.equal(c.value, robustness(cs, x, names))


@pytest.mark.parametrize("text,trace,expected", [c for c in CASES if not math.isinf(c[2])],
                         ids=[c[0] for c in CASES if not math.isinf(c[2])])
def test_hand_computed_float32(text, trace, expected):
    x, names = tensor(trace, torch.float32)
    got = robustness(compile_spec(parse_formula(text)), x, names)
    assert got.dtype == torch.float32
    assert got.item() == pytest.approx(expected, abs=1e-6)


def test_until_window_excludes_the_witness_step():
    # If [k, k') included k', the answer would be -1 (x < 0 at step 2 means x > 0 fails there).
    assert rob0("(x > 0) until[0, 2] (x < 0)", {"x": [1.0, 1.0, -1.0]}) == 1.0
    # and the left operand is not needed at the witness time for a > 0 either
    assert rob0("(x > 0) until[1, 1] (x < 0)", {"x": [2.0, -1.0]}) == 1.0


def test_until_signal_over_time():
    f = "(x > 0) until[1, 2] (y > 0)"
    trace = {"x": [1.0, -2.0, 3.0, 0.5, 4.0, -1.0], "y": [0.0, 5.0, -1.0, 2.0, 1.0, 3.0]}
    x, names = tensor(trace)
    sig = robustness_signal(compile_spec(parse_formula(f)), x, names)[0].tolist()
    # k=0: max(min(y1, x0), min(y2, x0, x1)) = max(1, -2) = 1
    # k=1: max(min(y2, x1), min(y3, x1, x2)) = max(-2, -2) = -2
    # k=2: max(min(y3, x2), min(y4, x2, x3)) = max(2, 0.5) = 2
    # k=3: max(min(y4, x3), min(y5, x3, x4)) = max(0.5, 0.5) = 0.5
    assert sig == [1.0, -2.0, 2.0, 0.5]


# ------------------------------------------------------------------------ critical

def crit(text: str, trace: dict):
    x, names = tensor(trace)
    cs = compile_spec(parse_formula(text))
    c = critical(cs, x, names)
    return cs, c.value.item(), c.pred.item(), c.time.item()


def test_critical_paper_example():
    cs, value, pred, time = crit("eventually[0, 3] (x > 0)", {"x": [1.0, 2.0, 3.0, 1.5]})
    assert (value, pred, time) == (3.0, 0, 2)
    assert cs.predicate_text(pred) == "x > 0"


@pytest.mark.parametrize("text,trace,value,time", [
    ("eventually[0, 3] (x > 0)", {"x": [1.0, 3.0, 3.0, 1.0]}, 3.0, 1),
    ("eventually[0, 3] (x > 0)", {"x": [2.0, 2.0, 2.0, 2.0]}, 2.0, 0),
    ("always[0, 3] (x > 0)", {"x": [2.0, 0.0, 0.0, 1.0]}, 0.0, 1),
    ("always[0, 4] (x > 0)", {"x": [2.0, 1.0, 3.0, 1.0, 1.0]}, 1.0, 1),
    ("always[1, 3] (x > 0)", {"x": [0.0, 1.0, 1.0, 1.0]}, 1.0, 1),
    ("always[0, 2] eventually[0, 1] (x > 0)", {"x": [1.0, 1.0, 1.0, 1.0]}, 1.0, 0),
])
def test_critical_ties_go_to_the_earliest_time(text, trace, value, time):
    _, v, _, t = crit(text, trace)
    assert (v, t) == (value, time)


def test_critical_ties_at_equal_time_go_to_the_lowest_predicate_id():
    cs, v, p, t = crit("(x > 0) and (y > 0)", {"x": [1.0], "y": [1.0]})
    assert (v, p, t) == (1.0, 0, 0) and cs.predicate_text(p) == "x > 0"
    cs, v, p, t = crit("(y > 0) or (x > 0)", {"x": [1.0], "y": [1.0]})
    assert (v, p, t) == (1.0, 0, 0) and cs.predicate_text(p) == "y > 0"
    cs, v, p, t = crit("(x > 1) and (y > 0) and (x > 0)", {"x": [2.0], "y": [1.0]})
    assert (v, p, t) == (1.0, 0, 0)


def test_critical_earlier_time_beats_lower_predicate_id():
    cs, v, p, t = crit("always[0, 1] (x > 0) and always[0, 1] (y > 0)",
                       {"x": [5.0, 1.0], "y": [1.0, 5.0]})
    assert (v, t) == (1.0, 0) and cs.predicate_text(p) == "y > 0"


@pytest.mark.parametrize("value,text,rob", [
    (2.0, "x < 3", 1.0), (8.0, "x > 7", 1.0), (4.0, "x < 3", -1.0), (6.5, "x > 7", -0.5),
    (5.0, "x < 3", -2.0),  # tie: both -2, lowest id
])
def test_critical_predicate_of_negated_interval_is_reported_in_user_terms(value, text, rob):
    cs, v, p, t = crit("not (x in [3, 7])", {"x": [value]})
    assert v == rob and t == 0
    assert cs.predicate_text(p) == text


def test_critical_of_true_and_false():
    cs, v, p, t = crit("true", {"x": [0.0, 1.0]})
    assert (v, p) == (INF, -1) and cs.predicate_text(p) == "true"
    cs, v, p, t = crit("(x > 0) and false", {"x": [0.0, 1.0]})
    assert (v, p) == (-INF, -1) and cs.predicate_text(p) == "false"
    cs, v, p, t = crit("(x > 0) and true", {"x": [-4.0]})
    assert (v, cs.predicate_text(p), t) == (-4.0, "x > 0", 0)


def test_critical_until():
    # the witness k' = 1 gives min(y(1) = 2, x(0) = 1) = 1: the critical value is x at time 0
    cs, v, p, t = crit("(x >= 0) until[1, 2] (y >= 0)", {"x": [1.0, -3.0, 1.0], "y": [0.0, 2.0, -5.0]})
    assert (v, cs.predicate_text(p), t) == (1.0, "x >= 0", 0)


def test_critical_predicate_line_points_at_the_let():
    spec = parse_spec("let near = x < 3\nlet far = y > 7\nalways[0, 1] (near and\n far)")
    cs = compile_spec(spec)
    x = torch.tensor([[[5.0, 9.0], [1.0, 0.0]]], dtype=torch.float64)
    c = critical(cs, x, ["x", "y"])
    assert (c.value.item(), c.time.item()) == (-7.0, 1)
    assert cs.predicate_text(c.pred.item()) == "y > 7"
    assert cs.predicate_line(c.pred.item()) == 2
    assert cs.predicate_line(0) == 1


# Regression: critical() broke ties by the clamp-map bracketing of until/release, not by the table:
# the witness k'=1 gives min(y(1)=1 @t1, x(2)=1 @t2), the tie rule picks y>=0 at time 1, but
# x>=0 at time 2 (same value 1.0) was reported.
def test_critical_tie_rule_with_temporal_operand_of_until():
    cs, v, p, t = crit("(always[2, 2] (x >= 0)) until[1, 2] (y >= 0)",
                       {"x": [0.0, 0.0, 1.0, 5.0, 5.0], "y": [0.0, 1.0, 5.0, 5.0, 5.0]})
    assert v == 1.0
    assert (cs.predicate_text(p), t) == ("y >= 0", 1)


# Regression, the release counterpart: the later of two tied candidates (time 2) was reported.
def test_critical_tie_rule_with_temporal_operand_of_release():
    trace = {"x": [1.0, 0.5, -0.5, 1.0, -2.0, 1.0, 1.0, 0.5, -2.0],
             "y": [2.0, -1.0, -2.0, 1.0, -1.0, 2.0, 2.0, -2.0, 0.0]}
    cs, v, p, t = crit("always[2, 2] (y <= -0.5) release[1, 4] x <= 2", trace)
    assert v == 1.5
    assert (cs.predicate_text(p), t) == ("x <= 2", 1)


# -------------------------------------------------------------- float64 precision

# Regression: min()/max() constants used to be rounded through float32.
@pytest.mark.parametrize("text,trace,expected", [
    ("min(x, 0.1) >= 0", {"x": [1.0]}, 0.1),
    ("max(0.1, x) >= 0", {"x": [-1.0]}, 0.1),
    ("max(x, y, 0.3) <= 1", {"x": [-1.0], "y": [-2.0]}, 0.7),
])
def test_min_max_with_constant_keep_float64(text, trace, expected):
    assert rob0(text, trace) == expected


# ----------------------------------------------------------------------- errors

def test_short_trace_raises():
    cs = compile_spec(parse_formula("always[0, 3] (x > 0)"))
    with pytest.raises(StlsynthError, match="horizon"):
        robustness(cs, torch.zeros(1, 3, 1, dtype=torch.float64), ["x"])
    with pytest.raises(StlsynthError):
        critical(cs, torch.zeros(1, 3, 1, dtype=torch.float64), ["x"])
    assert robustness(cs, torch.ones(1, 4, 1, dtype=torch.float64), ["x"]).item() == 1.0
    cs = compile_spec(parse_formula("(x > 0) until[2, 3] eventually[0, 2] (y > 0)"))
    with pytest.raises(StlsynthError):
        robustness(cs, torch.zeros(1, 5, 2, dtype=torch.float64), ["x", "y"])
    # horizon counts even when the operand folds away
    cs = compile_spec(parse_formula("(x > 0) and eventually[0, 5] true"))
    assert cs.horizon == 5
    with pytest.raises(StlsynthError):
        robustness(cs, torch.zeros(1, 5, 1, dtype=torch.float64), ["x"])


def test_missing_signal_raises():
    cs = compile_spec(parse_formula("(x > 0) and (y > 0)"))
    with pytest.raises(StlsynthError):
        robustness(cs, torch.zeros(1, 2, 1, dtype=torch.float64), ["x"])
    with pytest.raises(StlsynthError):
        robustness(cs, torch.zeros(1, 2, 2, dtype=torch.float64), ["x"])


# ----------------------------------------------------------------- long windows

@pytest.mark.parametrize("width", [1501, 1024, 1000, 777])
def test_long_window_against_numpy(width):
    rng = np.random.default_rng(width)
    steps = width + 40
    x = rng.normal(size=steps)
    trace = torch.tensor(x, dtype=torch.float64).reshape(1, steps, 1)
    win = np.lib.stride_tricks.sliding_window_view(x, width)
    for op, red in (("always", np.min), ("eventually", np.max)):
        cs = compile_spec(parse_formula(f"{op}[0, {width - 1}] (x >= 0)"))
        sig = robustness_signal(cs, trace, ["x"])[0].numpy()
        assert np.array_equal(sig, red(win, axis=1))
        c = critical(cs, trace, ["x"])
        t = c.time.item()
        assert c.value.item() == red(win[0]) == x[t]
        # earliest occurrence of the extremum
        assert t == int(np.flatnonzero(x[:width] == red(win[0]))[0])
    # shifted window
    cs = compile_spec(parse_formula(f"always[10, {width + 9}] (x <= 0.25)"))
    sig = robustness_signal(cs, trace[:, :steps], ["x"])[0].numpy()
    assert np.array_equal(sig, np.min(0.25 - win[10:], axis=1))
    # smooth semantics on a long window: still a lower bound, within 11 levels of ln2/b
    cs = compile_spec(parse_formula(f"always[0, {width - 1}] (x >= 0)"))
    lb = robustness(cs, trace, ["x"], semantics="lb4tl", b=50.0).item()
    exact = float(np.min(x[:width]))
    assert lb <= exact
    assert exact - lb <= math.ceil(math.log2(width)) * math.log(2) / 50.0 + 1e-12
