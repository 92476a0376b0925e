"""`verify` holds O(batch) values, not O(M), and every figure equals the full-array computation."""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import torch

from stlsynth import verify as V
from stlsynth.errors import StlsynthError
from stlsynth.semantics import compile_spec, critical, robustness
from stlsynth.task import load_task
from stlsynth.artifacts import build_controller_for, make_engine

ROOT = Path(__file__).resolve().parents[2]
WIDE = {"initial": {"low": {"x": -1.2, "y": -1.2}, "high": {"x": -0.8, "y": -0.8}}}


@pytest.fixture(scope="module")
def setup():
    task = load_task(ROOT / "specs" / "linear2d_noisy" / "task.toml", overrides=WIDE)
    ctrl = build_controller_for(task, 0)
    engine = make_engine(task, ctrl, torch.float64, "cpu", "torch")
    return task, engine, engine.get_theta()


def brute_force(task, engine, theta, samples, ell, seed, noise, batch_size):
    """verify.json's figures the way they were computed before streaming: every value at once."""
    n, K = len(task.states), task.steps
    s0 = task.sample_initial(samples, seed)
    w = None
    if noise:
        blocks = math.ceil(samples / V.NOISE_BLOCK)
        zi, zp = [], []
        for blk in range(blocks):
            rng = np.random.default_rng([seed, 7, blk])
            zi.append(rng.standard_normal((V.NOISE_BLOCK, n)))
            zp.append(rng.standard_normal((V.NOISE_BLOCK, K, n)))
        s0 = s0 + task.initial_std() * torch.as_tensor(np.concatenate(zi)[:samples])
        w = task.process_std() * torch.as_tensor(np.concatenate(zp)[:samples])
    cs = compile_spec(task.spec)
    states = torch.cat([engine.simulate(theta, s0[a:a + batch_size], None if w is None else w[a:a + batch_size])[0]
                        for a in range(0, samples, batch_size)])
    rho = torch.nan_to_num(robustness(cs, states, task.states), nan=-math.inf).numpy()
    R = np.sort(-rho)
    worst = int(np.argmin(rho))
    c = critical(cs, states[worst:worst + 1], task.states)
    return rho, {"R_ell": float(R[ell - 1]), "empirical_satisfaction": float(np.mean(rho > 0)),
                 "min_robustness": float(rho.min()), "worst_index": worst,
                 "worst_initial_state": dict(zip(task.states, states[worst, 0].tolist())),
                 "worst_critical": {"predicate": cs.predicate_text(int(c.pred[0])),
                                    "line": cs.predicate_line(int(c.pred[0])), "time": int(c.time[0]),
                                    "value": float(c.value[0])}}


@pytest.mark.parametrize("samples, ell, batch_size, noise", [
    (700, None, 64, True), (700, 1, 300, True), (700, 700, 1000, False), (1200, 600, 97, False),
    (1200, 1100, 256, True),
])
def test_streamed_figures_equal_the_full_array(setup, samples, ell, batch_size, noise):
    task, engine, theta = setup
    res = V.verify(task, engine, theta, samples=samples, ell=ell, seed=4, noise=noise, batch_size=batch_size)
    ell = res.ell
    rho, ref = brute_force(task, engine, theta, samples, ell, 4, noise, batch_size)
    got = res.to_json()
    for key, value in ref.items():
        assert got[key] == value, key
    assert got["guarantee_holds"] == (ref["R_ell"] < 0)
    np.testing.assert_array_equal(res.robustness, rho)  # M <= HIST_SAMPLE: every value, in order


def test_order_statistic_helper_matches_a_sort():
    rng = np.random.default_rng(0)
    for M, k, chunk in [(1, 1, 1), (10, 3, 4), (5000, 1, 2000), (5000, 2500, 333), (5000, 4999, 1),
                        (3000, 1100, 3000)]:
        x = rng.standard_normal(M)
        x[rng.integers(0, M, 5)] = [np.inf, -np.inf, 0.0, np.inf, -np.inf]
        s = V._Smallest(k)
        for a in range(0, M, chunk):
            s.push(x[a:a + chunk])
            assert len(s.kept) + s.buffered <= 2 * max(k, 1024) + chunk
        assert s.value() == np.sort(x)[k - 1]


def test_reservoir_is_chunking_independent_and_uniform():
    x = np.arange(50_000, dtype=float)
    samples = []
    for chunk in (1, 777, 50_000):
        r = V._Reservoir(1000, seed=5)
        for a in range(0, len(x), chunk):
            r.push(x[a:a + chunk])
        assert len(r.values) == 1000 and len(set(r.values)) == 1000
        samples.append(r.values)
    np.testing.assert_array_equal(samples[0], samples[1])
    np.testing.assert_array_equal(samples[0], samples[2])
    assert 20_000 < samples[0].mean() < 30_000  # uniform over 0..49999, not the first 1000
    short = V._Reservoir(1000, seed=5)
    short.push(x[:300])
    short.push(x[300:600])
    np.testing.assert_array_equal(short.values, x[:600])


class _Cheap:
    """An engine that holds each state (no dynamics), to measure verify's own bookkeeping."""

    name, compiled = "Cheap", False

    def __init__(self, steps):
        self.steps = steps

    def simulate(self, theta, s0, w=None):
        return s0[:, None, :].expand(-1, self.steps + 1, -1).clone(), None


def _peak(task, samples) -> int:
    tracemalloc.start()
    V.verify(task, _Cheap(task.steps), None, samples=samples, noise=False, batch_size=2000)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_memory_does_not_grow_with_M(monkeypatch):
    task = load_task(ROOT / "specs" / "dubins_10" / "task.toml")
    monkeypatch.setattr(V, "HIST_SAMPLE", 500)
    _peak(task, 100)  # one-time allocations (compiled spec, imports) out of the way
    small, large = _peak(task, 3000), _peak(task, 40_000)
    # the full arrays (rho, -rho, its sort: 8 bytes per run each) added about 900 KB
    assert large < small + 100_000, (small, large)


def test_huge_batches_and_levels_fail_before_allocating(setup, monkeypatch):
    task, engine, theta = setup
    with pytest.raises(StlsynthError, match=r"STLSYNTH_MAX_ELEMENTS.*--batch-size"):
        V.verify(task, engine, theta, samples=10**9, batch_size=10**9)
    monkeypatch.setenv("STLSYNTH_MAX_ELEMENTS", "1000")
    with pytest.raises(StlsynthError, match=r"R_\(l\).*STLSYNTH_MAX_ELEMENTS"):
        V.verify(task, engine, theta, samples=10**6, ell=5 * 10**5, batch_size=10)
