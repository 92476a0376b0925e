"""The compiled exact/critical evaluator equals the torch traversal with the critical algebra:
same value (bit for bit), same predicate id, same time -- ties included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings

from stlsynth.semantics import compile_spec, critical
from stlsynth.spec import ast as A
from stlsynth.task import load_task

from . import strategies as S

pytest.importorskip("numba")
from stlsynth.fast.spec_codegen import Unsupported  # noqa: E402
from stlsynth.fast.spec_engine import FastCritical, fast_critical  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def assert_same(cs, traces: torch.Tensor, names):
    fc = FastCritical(cs, names)
    v, p, t = fc(traces.numpy())
    ref = critical(cs, traces, names)
    np.testing.assert_array_equal(v, ref.value.numpy())
    np.testing.assert_array_equal(p, ref.pred.numpy())
    np.testing.assert_array_equal(t, ref.time.numpy())


@pytest.mark.parametrize("name", ["dubins_100", "quad_landing", "quad12_hoops", "multi_dubins10", "linear2d_noisy"])
def test_shipped_specs(name):
    task = load_task(ROOT / "specs" / name / "task.toml")
    g = torch.Generator().manual_seed(0)
    x0 = task.train_states()[:1]
    n = len(task.states)
    # 70 traces: above the parallel threshold, so both batch kernels are exercised
    traces = x0[:, None, :] + 3 * torch.randn(70, task.steps + 1, n, dtype=torch.float64, generator=g)
    assert_same(task.compiled_spec(), traces, task.states)
    assert_same(task.compiled_spec(), traces[:3], task.states)


@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(S.formula_and_trace(discrete=True, batch=4, release=False, implies=True))
def test_random_formulas_with_ties(ft):
    f, traces = ft
    cs = compile_spec(f)
    if any(isinstance(x, (A.Until, A.Release)) for x in _nodes(cs.formula)):
        assert fast_critical(cs, S.SIGNALS) is None  # falls back to torch
        return
    assert_same(cs, S.to_tensor(traces), S.SIGNALS)


def _nodes(f):
    yield f
    for c in A.children(f):
        yield from _nodes(c)


def test_until_is_not_compiled():
    f = A.Until(0, 2, A.Pred(A.Var("x"), ">=", A.Num(0.0)), A.Pred(A.Var("y"), ">=", A.Num(1.0)))
    with pytest.raises(Unsupported):
        FastCritical(compile_spec(f), ["x", "y"])
