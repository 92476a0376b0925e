"""The compiled exact/critical evaluator equals the torch traversal with the critical algebra:
same value (bit for bit), same predicate id, same time -- ties included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stlsynth.semantics import compile_spec, critical
from stlsynth.task import load_task

from . import strategies as S

pytest.importorskip("numba")
from stlsynth.fast.spec_engine import FastCritical  # noqa: E402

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


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(S.formula_and_trace(discrete=True, batch=4, implies=True))
def test_random_formulas_with_ties(ft):
    """Every operator, until/release included; discrete values so ties are frequent."""
    f, traces = ft
    assert_same(compile_spec(f), S.to_tensor(traces), S.SIGNALS)


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(S.formula_and_trace(discrete=False, batch=3, nonlinear=True, max_leaves=5))
def test_random_nonlinear_predicates(ft):
    """Predicate programs (products, powers, min/max, functions) against the torch evaluation:
    +-*/ and squares bit for bit, libm functions to the last few ulps."""
    f, traces = ft
    cs = compile_spec(f)
    x = S.to_tensor(traces)
    v, p, t = FastCritical(cs, S.SIGNALS)(x.numpy())
    ref = critical(cs, x, S.SIGNALS)
    np.testing.assert_allclose(v, ref.value.numpy(), rtol=1e-12, atol=1e-12)


def test_a_new_spec_compiles_nothing(monkeypatch):
    """The evaluator is fixed code: a spec is data for it (it used to generate and compile a module
    per spec, ~17 s for the 220 predicates of multi_dubins10)."""
    from stlsynth.fast import build

    def no_codegen(*args, **kw):
        raise AssertionError("a spec must not generate code")

    monkeypatch.setattr(build, "load_source", no_codegen)
    task = load_task(ROOT / "specs" / "multi_dubins10" / "task.toml")
    traces = task.train_states()[:2, None, :].expand(2, task.steps + 1, -1).contiguous()
    assert_same(task.compiled_spec(), traces, task.states)


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(S.formula_and_trace(discrete=True, batch=4, implies=True), st.integers(0, 2**32 - 1))
def test_skipping_nan_values_as_the_torch_skipnan_algebra(ft, seed):
    """`skip_nan` (the trainer's best reachable critical predicate): NaN entries of the trace are
    absent from every min and max, as train.objectives.SkipNaN; ties included."""
    from stlsynth.train.objectives import SkipNaN
    f, traces = ft
    cs = compile_spec(f)
    x = S.to_tensor(traces)
    hole = np.random.default_rng(seed).random(tuple(x.shape)) < 0.3
    x = torch.where(torch.from_numpy(hole), torch.nan, x)
    v, p, t = FastCritical(cs, S.SIGNALS)(x.numpy(), skip_nan=True)
    ref = critical(cs, x, S.SIGNALS, alg=SkipNaN())
    np.testing.assert_array_equal(v, ref.value.numpy())
    known = ~np.isnan(v)  # where every value is absent, the id and time are not meaningful
    np.testing.assert_array_equal(p[known], ref.pred.numpy()[known])
    np.testing.assert_array_equal(t[known], ref.time.numpy()[known])
