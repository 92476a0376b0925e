"""Sampled-trajectory gradients (controller dropout): the engine against independent references.

The references are finite differences of a *forward-only* function: the closed loop in which the
controller is called at the live steps and the recorded actions (plain numbers) are replayed at
all others.  That is the paper's sampled trajectory by definition, computed without autograd.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stlsynth.config import ModelConfig
from stlsynth.dynamics import Dynamics, MLPController, rollout
from stlsynth.train.adam import Moments, adam_ascent
from stlsynth.train.engine import TorchEngine
from stlsynth.train.sampling import critical_times, live_steps, smooth_subsets

F64 = torch.float64

K = 8


def dubins() -> Dynamics:
    return Dynamics(ModelConfig(name="dubins", dt=0.1, states=["x", "y"], actions=["a1", "a2"],
                                inputs={"v": "tanh(0.5*a1) + 1", "theta": "a2"},
                                derivatives={"x": "v*cos(theta)", "y": "v*sin(theta)"},
                                integrator={"method": "rk4", "substeps": 2}))


@pytest.fixture
def engine():
    torch.manual_seed(0)
    ctrl = MLPController(2, 2, [5], "normalized", K)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.normal_(0, 0.7)
    return TorchEngine(dubins(), ctrl, K)


def sampled_forward(engine: TorchEngine, theta, s0, recorded, live):
    """Forward-only sampled trajectory: controller at live steps, recorded numbers elsewhere."""
    engine.set_theta(theta)
    s = s0.reshape(1, -1)
    out = [s]
    with torch.no_grad():
        for k in range(K):
            a = engine.controller(s, k) if live[k] else recorded[k].reshape(1, -1).clone()
            s = engine.dynamics.step(s, a)
            out.append(s)
    return torch.cat(out)  # [K+1, n]


def fd_grad(f, theta, h=1e-6):
    g = torch.zeros_like(theta)
    for i in range(theta.numel()):
        e = torch.zeros_like(theta)
        e[i] = h
        g[i] = (f(theta + e) - f(theta - e)) / (2 * h)
    return g


def test_all_live_equals_full_bptt(engine):
    theta = engine.get_theta()
    s0 = torch.tensor([0.1, -0.2], dtype=F64)
    states, actions = engine.simulate(theta, s0[None])
    cot = torch.randn(1, K + 1, 2, dtype=F64)
    got = engine.vjp(theta, s0, actions[0], torch.ones(1, K, dtype=torch.bool), cot)
    # plain BPTT: rollout with no dropout at all
    engine.set_theta(theta)
    full, _ = rollout(engine.dynamics, engine.controller, s0[None], K)
    grads = torch.autograd.grad((full * cot).sum(), list(engine.controller.parameters()))
    want = torch.cat([g.reshape(-1) for g in grads])
    assert torch.allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("times", [[3, 7], [1, 2, 3, 8], [5], [8]])
def test_sampled_gradient_matches_finite_differences(engine, times):
    theta = engine.get_theta()
    s0 = torch.tensor([0.3, 0.1], dtype=F64)
    states, actions = engine.simulate(theta, s0[None])
    times = np.array(times)
    live = live_steps(times, K)
    w = torch.randn(len(times), 2, dtype=F64)
    cot = torch.zeros(1, K + 1, 2, dtype=F64)
    cot[0, times] = w
    got = engine.vjp(theta, s0, actions[0], torch.as_tensor(live)[None], cot)
    rec = actions[0].clone()
    want = fd_grad(lambda th: (sampled_forward(engine, th, s0, rec, live)[times] * w).sum(), theta)
    assert torch.allclose(got, want, rtol=1e-6, atol=1e-8)


def test_frozen_steps_pass_no_gradient(engine):
    theta = engine.get_theta()
    s0 = torch.tensor([0.0, 0.0], dtype=F64)
    _, actions = engine.simulate(theta, s0[None])
    cot = torch.randn(1, K + 1, 2, dtype=F64)
    none_live = torch.zeros(1, K, dtype=torch.bool)
    assert torch.count_nonzero(engine.vjp(theta, s0, actions[0], none_live, cot)) == 0
    # only step 5 live: the cotangent on states up to s_5 cannot reach theta
    live = torch.zeros(1, K, dtype=torch.bool)
    live[0, 5] = True
    early = cot.clone()
    early[0, 6:] = 0
    assert torch.count_nonzero(engine.vjp(theta, s0, actions[0], live, early)) == 0
    assert torch.count_nonzero(engine.vjp(theta, s0, actions[0], live, cot)) > 0


def test_batched_subsets_sum_of_single_subsets(engine):
    theta = engine.get_theta()
    s0 = torch.tensor([0.2, 0.4], dtype=F64)
    _, actions = engine.simulate(theta, s0[None])
    rng = np.random.default_rng(1)
    subsets = smooth_subsets(K, 3, rng)
    G = torch.randn(K + 1, 2, dtype=F64)
    lives, cots = [], []
    for T in subsets:
        m = torch.zeros(K + 1, 1, dtype=F64)
        m[T] = 1
        lives.append(torch.as_tensor(live_steps(T, K)))
        cots.append(G * m)
    batched = engine.vjp(theta, s0, actions[0], torch.stack(lives), torch.stack(cots))
    single = sum(engine.vjp(theta, s0, actions[0], l[None], c[None]) for l, c in zip(lives, cots))
    assert torch.allclose(batched, single, rtol=1e-12, atol=1e-12)


def test_critical_objective_gradient_matches_finite_differences(engine):
    """J = h*(s_k*) with h* = the predicate that is critical: here `x >= 0.5`, critical at k* = 6."""
    from stlsynth.semantics import compile_spec
    from stlsynth.spec import parse_spec
    from stlsynth.train.objectives import Critical
    spec = parse_spec("always[0, 8] x >= -5 and eventually[6, 6] x >= 0.5", signals=["x", "y"])
    cs = compile_spec(spec)
    theta = engine.get_theta()
    s0 = torch.tensor([0.0, 0.0], dtype=F64)
    states, actions = engine.simulate(theta, s0[None])
    from stlsynth.semantics import critical
    c = critical(cs, states, ["x", "y"])
    assert int(c.time[0]) == 6
    crit = Critical(float(c.value[0]), int(c.pred[0]), int(c.time[0]))
    T1, _ = critical_times(crit.time, 4, K, np.random.default_rng(0))
    assert T1[-1] == 6
    live = live_steps(T1, K)
    G = torch.zeros(K + 1, 2, dtype=F64)
    s = states[0, 6].clone().requires_grad_(True)
    (g,) = torch.autograd.grad(cs.predicate_value(crit.pred, {"x": s[0:1], "y": s[1:2]}).sum(), s)
    G[6] = g
    got = engine.vjp(theta, s0, actions[0], torch.as_tensor(live)[None], G[None])
    rec = actions[0].clone()

    def J(th):
        tr = sampled_forward(engine, th, s0, rec, live)
        return float(cs.predicate_value(crit.pred, {"x": tr[6, 0:1], "y": tr[6, 1:2]}).sum())
    assert torch.allclose(got, fd_grad(J, theta), rtol=1e-6, atol=1e-9)
    assert J(theta) == pytest.approx(float(c.value[0]), abs=1e-14)


# ----------------------------------------------------------------------- sampling and Adam

def test_critical_times_rule():
    rng = np.random.default_rng(0)
    for kstar in [1, 2, 50, 99, 100]:
        T1, extra = critical_times(kstar, 10, 100, rng)
        assert T1[-1] == kstar and np.all(np.diff(T1) > 0) and T1[0] >= 1
        n_after = int(np.floor((1 - kstar / 100) * 10))
        assert len(extra) == n_after and (len(extra) == 0 or extra.min() > kstar)
        assert len(T1) == min(10 - n_after - 1, kstar - 1) + 1
    T1, extra = critical_times(0, 5, 100, rng)
    assert len(T1) == 0 and len(extra) == 5


def test_smooth_subsets_partition():
    rng = np.random.default_rng(3)
    for K_, M in [(100, 20), (101, 20), (10, 3), (5, 9)]:
        subs = smooth_subsets(K_, M, rng)
        allt = np.concatenate(subs)
        assert sorted(allt.tolist()) == list(range(1, K_ + 1))
        assert all(len(s) == K_ // min(M, K_) for s in subs[:-1])


def test_live_steps():
    live = live_steps(np.array([3, 5, 9]), 10)
    assert np.flatnonzero(live).tolist() == [0, 3, 5]
    assert not live_steps(np.array([], dtype=int), 10).any()


def test_adam_matches_torch_adam_maximize():
    torch.manual_seed(0)
    theta = torch.randn(7, dtype=F64)
    p = torch.nn.Parameter(theta.clone())
    opt = torch.optim.Adam([p], lr=1e-2, eps=1e-12, maximize=True)
    mom = Moments.zeros_like(theta)
    for t in range(1, 6):
        g = torch.randn(7, dtype=F64)
        p.grad = g.clone()
        opt.step()
        theta, mom = adam_ascent(theta, g, mom, t, 1e-2)
    assert torch.allclose(theta, p.detach(), rtol=0, atol=1e-7)  # eps placement differs by ~1e-8


def test_moments_blend():
    a = Moments(torch.zeros(3, dtype=F64), torch.ones(3, dtype=F64))
    b = Moments(torch.full((3,), 4.0, dtype=F64), torch.full((3,), 3.0, dtype=F64))
    c = a.blend(b, 0.25)
    assert torch.equal(c.m, torch.ones(3, dtype=F64)) and torch.equal(c.v, torch.full((3,), 1.5, dtype=F64))
