"""The compiled engine (numba) agrees with the torch reference engine on every shipped model:
trajectories to 1e-9 and sampled-trajectory gradients to 1e-6 relative (float64)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from stlsynth.config import ModelConfig
from stlsynth.dynamics import Dynamics
from stlsynth.dynamics.controller import MLPController, OpenLoopController
from stlsynth.task import load_task
from stlsynth.train.engine import TorchEngine
from stlsynth.artifacts import build_controller_for
from stlsynth.train.sampling import live_steps, smooth_subsets

pytest.importorskip("numba")
from stlsynth.fast.engine import NumbaEngine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TASKS = ["dubins_100", "quad_landing", "quad12_hoops", "multi_dubins10", "linear2d_noisy"]
F64 = torch.float64


def engines(task, ctrl, steps):
    return (TorchEngine(task.dynamics(), ctrl, steps), NumbaEngine(task.dynamics(), ctrl, steps))


def rel(a, b):
    return float((a - b).norm() / max(float(b.norm()), 1e-300))


@pytest.mark.parametrize("name", TASKS)
def test_trajectories_and_gradients_agree(name):
    task = load_task(ROOT / "specs" / name / "task.toml")
    # the kernels do not depend on K; keep the torch side quick (quad12: 100 sub-steps per step)
    steps = min(task.steps, 60 if task.dynamics().substeps == 1 else 6)
    ctrl = build_controller_for(task, seed=3)
    te, ne = engines(task, ctrl, steps)
    theta = te.get_theta()
    s0 = task.train_states()[:3]
    st_t, ac_t = te.simulate(theta, s0)
    st_n, ac_n = ne.simulate(theta, s0)
    assert float((st_t - st_n).abs().max()) <= 1e-9 * max(1.0, float(st_t.abs().max()))
    assert float((ac_t - ac_n).abs().max()) <= 1e-9 * max(1.0, float(ac_t.abs().max()))
    rng = np.random.default_rng(0)
    n = len(task.states)
    # a critical-style set, a sparse random set and M subsets at once
    sets = [np.sort(rng.choice(np.arange(1, steps + 1), size=5, replace=False)),
            np.array([steps]), *smooth_subsets(steps, 4, rng)]
    G = torch.randn(steps + 1, n, dtype=F64, generator=torch.Generator().manual_seed(1))
    lives, cots = [], []
    for T in sets:
        mask = torch.zeros(steps + 1, 1, dtype=F64)
        mask[T] = 1
        lives.append(torch.as_tensor(live_steps(T, steps)))
        cots.append(G * mask)
    live, cot = torch.stack(lives), torch.stack(cots)
    g_t = te.vjp(theta, s0[0], ac_t[0], live, cot)
    g_n = ne.vjp(theta, s0[0], ac_n[0], live, cot)
    assert rel(g_n, g_t) <= 1e-6
    # full BPTT (every step live)
    full = torch.ones(1, steps, dtype=torch.bool)
    assert rel(ne.vjp(theta, s0[0], ac_n[0], full, G[None]), te.vjp(theta, s0[0], ac_t[0], full, G[None])) <= 1e-6


@pytest.mark.parametrize("name", TASKS)
def test_batch_major_rollout_agrees(name):
    """Verification-size batches take the batch-major kernel (SIMD controller, vtanh): the same
    trajectories as torch, also for a batch that is not a multiple of the block size."""
    task = load_task(ROOT / "specs" / name / "task.toml")
    steps = min(task.steps, 40 if task.dynamics().substeps == 1 else 4)
    ctrl = build_controller_for(task, seed=5)
    te, ne = engines(task, ctrl, steps)
    theta = te.get_theta()
    B = 70  # >= the parallel threshold, 2 full blocks of 32 and a partial one
    s0 = task.sample_initial(B, seed=1)
    noise = 0.01 * torch.randn(B, steps, len(task.states), dtype=F64, generator=torch.Generator().manual_seed(2))
    for nz in (None, noise):
        st_t, ac_t = te.simulate(theta, s0, nz)
        st_n, ac_n = ne.simulate(theta, s0, nz)
        assert float((st_t - st_n).abs().max()) <= 1e-9 * max(1.0, float(st_t.abs().max()))
        assert float((ac_t - ac_n).abs().max()) <= 1e-9 * max(1.0, float(ac_t.abs().max()))


def test_vtanh_is_within_3_ulp_of_libm():
    import math

    from numba import njit

    from stlsynth.fast.vmath import vtanh

    @njit(error_model="numpy")
    def apply(x, out):
        for i in range(x.shape[0]):
            out[i] = vtanh(x[i])

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.standard_normal(200_000) * 4, np.linspace(-1e-6, 1e-6, 2001),
                        np.linspace(-25, 25, 20001), [0.0, -0.0, 5e-324, -5e-324, 1e-300, 19.99, 20.0,
                                                      20.01, 700.0, -700.0, 1e308, np.inf, -np.inf]])
    out = np.empty_like(x)
    apply(x, out)
    want = np.array([math.tanh(v) for v in x])
    ulp = np.abs(out - want) / np.spacing(np.abs(want))
    assert ulp.max() <= 3.0
    assert np.all(np.sign(out) == np.sign(want)) and np.all(np.abs(out) <= 1.0)
    nan = np.array([np.nan])
    apply(nan, out[:1])
    assert np.isnan(out[0])  # a diverged controller input must not turn into +-1


def test_noise_is_replayed_identically():
    task = load_task(ROOT / "specs" / "linear2d_noisy" / "task.toml")
    K = task.steps
    ctrl = build_controller_for(task, seed=1)
    te, ne = engines(task, ctrl, K)
    theta = te.get_theta()
    s0 = task.train_states()[:1]
    noise = 0.03 * torch.randn(1, K, 2, dtype=F64, generator=torch.Generator().manual_seed(0))
    st_t, ac_t = te.simulate(theta, s0, noise)
    st_n, ac_n = ne.simulate(theta, s0, noise)
    assert float((st_t - st_n).abs().max()) <= 1e-12
    G = torch.randn(1, K + 1, 2, dtype=F64)
    live = torch.ones(1, K, dtype=torch.bool)
    assert rel(ne.vjp(theta, s0[0], ac_n[0], live, G, noise[0]), te.vjp(theta, s0[0], ac_t[0], live, G, noise[0])) <= 1e-6


@pytest.mark.parametrize("method,substeps", [("euler", 3), ("rk4", 1), ("rk4", 4)])
def test_integrators_and_every_function(method, substeps):
    """A model using every expression function, both integrators, and a 2-hidden-layer MLP."""
    model = ModelConfig(
        name="all", dt=0.2, states=["p", "q"], actions=["u", "w"],
        inputs={"sat": "min(max(u, -1), 1)", "mag": "sqrt(u^2 + w^2 + 1)", "pw": "(abs(w) + 1)^(0.5*abs(p) + 1)"},
        derivatives={"p": "sat*cos(q) + exp(-p^2)*tanh(w) + log(mag) + floor(p) - ceil(q)",
                     "q": "sin(p)*tan(0.3*q) + pw/mag - abs(p - q) + max(p, q, w)"},
        integrator={"method": method, "substeps": substeps})
    dyn = Dynamics(model)
    K = 12
    ctrl = MLPController(2, 2, [6, 5], "normalized", K).to(F64)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.normal_(0, 0.6, generator=torch.Generator().manual_seed(p.numel()))
    te, ne = TorchEngine(dyn, ctrl, K), NumbaEngine(dyn, ctrl, K)
    theta = te.get_theta()
    s0 = torch.tensor([[0.3, -0.2]], dtype=F64)
    st_t, ac_t = te.simulate(theta, s0)
    st_n, ac_n = ne.simulate(theta, s0)
    assert float((st_t - st_n).abs().max()) <= 1e-9
    G = torch.randn(2, K + 1, 2, dtype=F64, generator=torch.Generator().manual_seed(5))
    live = torch.rand(2, K, generator=torch.Generator().manual_seed(6)) > 0.4
    assert rel(ne.vjp(theta, s0[0], ac_n[0], live, G), te.vjp(theta, s0[0], ac_t[0], live, G)) <= 1e-6


def test_discrete_update_model_and_open_loop_controller():
    model = ModelConfig(name="d", dt=1.0, states=["x", "y"], actions=["u"],
                        update={"x": "x + 0.1*tanh(u)*y", "y": "0.9*y + 0.05*x^2"})
    dyn = Dynamics(model)
    K = 10
    ctrl = OpenLoopController(1, K).to(F64)
    with torch.no_grad():
        ctrl.actions.normal_(0, 1, generator=torch.Generator().manual_seed(0))
    te, ne = TorchEngine(dyn, ctrl, K), NumbaEngine(dyn, ctrl, K)
    theta = te.get_theta()
    s0 = torch.tensor([[1.0, 0.5]], dtype=F64)
    st_t, ac_t = te.simulate(theta, s0)
    st_n, _ = ne.simulate(theta, s0)
    assert float((st_t - st_n).abs().max()) <= 1e-12
    G = torch.randn(1, K + 1, 2, dtype=F64)
    live = torch.ones(1, K, dtype=torch.bool)
    assert rel(ne.vjp(theta, s0[0], ac_t[0], live, G), te.vjp(theta, s0[0], ac_t[0], live, G)) <= 1e-6


def test_two_candidates_on_two_threads_equal_one_after_the_other(monkeypatch):
    """simulate_many / vjp_many (the paired kernels) give bit-identical results, and so does a
    whole training run with pairing forced on."""
    import numba

    from stlsynth.fast import engine as fe
    if numba.get_num_threads() < 2:
        pytest.skip("one thread: pairing is off")
    monkeypatch.setattr(fe, "PAIR_ROLLOUT_S", 0.0)
    task = load_task(ROOT / "specs" / "quad_landing" / "task.toml")
    steps = 50
    ctrl = build_controller_for(task, seed=2)
    ne = NumbaEngine(task.dynamics(), ctrl, steps)
    assert ne._paired()
    ta = ne.get_theta()
    tb = ta + 0.01 * torch.randn(ta.shape, dtype=F64, generator=torch.Generator().manual_seed(0))
    s0 = task.train_states()[:1]
    pair = ne.simulate_many([ta, tb], s0)
    for (st, ac), th in zip(pair, (ta, tb)):
        st1, ac1 = ne.simulate(th, s0)
        assert torch.equal(st, st1) and torch.equal(ac, ac1)
    live = torch.zeros(1, steps, dtype=torch.bool)
    live[0, ::7] = True
    cot = torch.zeros(1, steps + 1, len(task.states), dtype=F64)
    cot[0, 40] = 1.0
    jobs = [(th, s0[0], ac[0], live, cot, None) for th, (_, ac) in zip((ta, tb), pair)]
    for g, job in zip(ne.vjp_many(jobs), jobs):
        assert torch.equal(g, ne.vjp(*job))


def test_a_few_trajectories_split_over_two_threads_equal_one_call(monkeypatch):
    """The training states' rollout with its second half on the helper thread (with and
    without recorded noise) is bit-identical to one call of the scalar kernel."""
    import numba

    from stlsynth.fast import engine as fe
    if numba.get_num_threads() < 2:
        pytest.skip("one thread: the split is off")
    monkeypatch.setattr(fe, "PAIR_ROLLOUT_S", 0.0)
    task = load_task(ROOT / "specs" / "quad_landing" / "task.toml")
    steps = 60
    ne = NumbaEngine(task.dynamics(), build_controller_for(task, seed=3), steps)
    theta, S0 = ne.get_theta(), task.train_states()
    noise = 0.01 * torch.randn(S0.shape[0], steps, len(task.states), dtype=F64,
                               generator=torch.Generator().manual_seed(1))
    for nz in (None, noise):
        split = ne.simulate(theta, S0, nz)
        assert ne._pool is not None  # the helper thread ran the second half
        monkeypatch.setattr(ne, "_paired", lambda: False)
        one = ne.simulate(theta, S0, nz)
        monkeypatch.undo()
        monkeypatch.setattr(fe, "PAIR_ROLLOUT_S", 0.0)
        assert torch.equal(split[0], one[0]) and torch.equal(split[1], one[1])
        for b in (0, S0.shape[0] - 1):  # and each trajectory is its own batch-1 rollout
            st, ac = ne.simulate(theta, S0[b:b + 1], None if nz is None else nz[b:b + 1])
            assert torch.equal(st[0], split[0][b]) and torch.equal(ac[0], split[1][b])
    if noise is not None:
        assert not torch.equal(ne.simulate(theta, S0, noise)[0], ne.simulate(theta, S0)[0])


def test_paired_training_is_identical(monkeypatch, tmp_path):
    import numba

    from stlsynth.fast import engine as fe
    from stlsynth.train.run import TrainRequest, train
    if numba.get_num_threads() < 2:
        pytest.skip("one thread: pairing is off")
    over = {"train": {"max_iterations": 4, "N1": 5}, "params": {}}
    a = train(TrainRequest(ROOT / "specs" / "dubins_100" / "task.toml", tmp_path / "a", overrides=over, force=True))
    monkeypatch.setattr(fe, "PAIR_ROLLOUT_S", 0.0)
    b = train(TrainRequest(ROOT / "specs" / "dubins_100" / "task.toml", tmp_path / "b", overrides=over, force=True))
    import json

    def history(run):
        rows = [json.loads(line) for line in (tmp_path / run / "history.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rows]
    assert len(history("a")) == a["iterations"] and history("a") == history("b")
    assert a["robustness"] == b["robustness"]


@pytest.mark.parametrize("activation", ["relu", "softplus"])
def test_every_activation_agrees(activation):
    """relu and softplus hidden layers: both rollout kernels and the VJP match torch (relu's
    derivative at 0 is 0 on both sides), on weights large enough to reach both sides of relu's
    kink and softplus's threshold (z > 20: the identity)."""
    task = load_task(ROOT / "specs" / "dubins_100" / "task.toml",
                     overrides={"controller": {"activation": activation, "hidden": [8, 6]}})
    K = 12
    ctrl = build_controller_for(task, seed=4)
    assert ctrl.activation == activation
    with torch.no_grad():
        ctrl.layers[0].bias[0] = 25.0  # past softplus's threshold; relu's identity side
        ctrl.layers[0].bias[1] = -25.0  # relu's zero side
    te, ne = engines(task, ctrl, K)
    assert ne.activation != 0
    theta = te.get_theta()
    for B in (3, 70):  # the per-trajectory and the batch-major kernel
        s0 = task.sample_initial(B, seed=B)
        st_t, ac_t = te.simulate(theta, s0)
        st_n, ac_n = ne.simulate(theta, s0)
        assert float((st_t - st_n).abs().max()) <= 1e-9 * max(1.0, float(st_t.abs().max()))
        assert float((ac_t - ac_n).abs().max()) <= 1e-9 * max(1.0, float(ac_t.abs().max()))
    G = torch.randn(2, K + 1, 2, dtype=F64, generator=torch.Generator().manual_seed(7))
    live = torch.rand(2, K, generator=torch.Generator().manual_seed(8)) > 0.3
    g_n = ne.vjp(theta, s0[0], ac_n[0], live, G)
    assert rel(g_n, te.vjp(theta, s0[0], ac_t[0], live, G)) <= 1e-6 and float(g_n.abs().max()) > 0


def test_relu_derivative_at_zero_is_zero():
    """A hidden unit exactly at 0 contributes nothing to the gradient, in torch and the kernels."""
    model = ModelConfig(name="lin", dt=1.0, states=["x"], actions=["u"], update={"x": "x + u"})
    dyn = Dynamics(model)
    ctrl = MLPController(1, 1, [1], "none", 2, "relu").to(F64)
    with torch.no_grad():  # z = 1*x + 0 = 0 at x = 0; u = 2 relu(z) + 0
        ctrl.layers[0].weight.fill_(1.0), ctrl.layers[0].bias.zero_()
        ctrl.layers[1].weight.fill_(2.0), ctrl.layers[1].bias.zero_()
    te, ne = TorchEngine(dyn, ctrl, 2), NumbaEngine(dyn, ctrl, 2)
    theta = te.get_theta()
    s0 = torch.zeros(1, 1, dtype=F64)
    G = torch.tensor([[[0.0], [1.0], [0.0]]], dtype=F64)
    live = torch.ones(1, 2, dtype=torch.bool)
    _, ac = ne.simulate(theta, s0)
    g_n, g_t = ne.vjp(theta, s0[0], ac[0], live, G), te.vjp(theta, s0[0], ac[0], live, G)
    # d x1 / d theta: only the output bias moves u (the hidden unit is off): [w1, b1, w2, b2]
    assert torch.equal(g_n, torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=F64)) and torch.equal(g_t, g_n)


def test_tanh_source_differs_only_by_its_activation_code():
    from stlsynth.fast import build
    dyn = load_task(ROOT / "specs" / "dubins_100" / "task.toml").dynamics()
    tanh, relu = build.source(dyn), build.source(dyn, build.ACTIVATIONS["relu"])
    assert "ACTIVATION = 0\n" in tanh and tanh.replace("ACTIVATION = 0\n", "ACTIVATION = 1\n") == relu


# the input map (normalize = "auto"): two shipped paper models and a zoo model with RK4 and a box
NORMALIZED = [("specs/dubins_100", {}), ("specs/quad_landing", {"weights": ""}),
              ("specs/zoo/cartpole_balance", {})]


@pytest.mark.parametrize("where,extra", NORMALIZED)
def test_normalized_inputs_agree(where, extra):
    """With the input map x = (s - c) / d, both rollout kernels and the sampled-trajectory VJP
    (whose adjoint carries the state Jacobian through the controller, d pi / d s = d pi / d x
    diag(1 / d)) match torch; the map is not the identity on any of these tasks."""
    task = load_task(ROOT / where / "task.toml", overrides={"controller": {"normalize": "auto", **extra}})
    steps = min(task.steps, 40)
    ctrl = build_controller_for(task, seed=2)
    center, scale = ctrl.normalization
    assert any(c != 0 for c in center) or any(d != 1 for d in scale)
    te, ne = engines(task, ctrl, steps)
    theta = te.get_theta()
    for B in (3, 70):  # the per-trajectory and the batch-major kernel
        s0 = task.sample_initial(B, seed=B)
        st_t, ac_t = te.simulate(theta, s0)
        st_n, ac_n = ne.simulate(theta, s0)
        assert float((st_t - st_n).abs().max()) <= 1e-9 * max(1.0, float(st_t.abs().max()))
        assert float((ac_t - ac_n).abs().max()) <= 1e-9 * max(1.0, float(ac_t.abs().max()))
    n = len(task.states)
    G = torch.randn(3, steps + 1, n, dtype=F64, generator=torch.Generator().manual_seed(3))
    live = torch.rand(3, steps, generator=torch.Generator().manual_seed(4)) > 0.5
    g_n = ne.vjp(theta, s0[0], ac_n[0], live, G)
    assert rel(g_n, te.vjp(theta, s0[0], ac_t[0], live, G)) <= 1e-6
    full = torch.ones(1, steps, dtype=torch.bool)
    assert rel(ne.vjp(theta, s0[0], ac_n[0], full, G[:1]), te.vjp(theta, s0[0], ac_t[0], full, G[:1])) <= 1e-6


def test_controller_state_jacobian_carries_the_scale():
    """d pi / d s through the input map, torch autograd against the kernels' adjoint: a cotangent
    on s_3 only, so every gradient term of an earlier controller call reaches it through the
    state Jacobians of the later calls (the scales 4 and 0.25 are far from 1: a missing 1 / d
    fails this); and the map equals the raw network with the map folded into its first layer."""
    model = ModelConfig(name="lin", dt=1.0, states=["x", "y"], actions=["u"],
                        update={"x": "x + u", "y": "y + 0.5*u*x"})
    dyn = Dynamics(model)
    ctrl = MLPController(2, 1, [3], "none", 3, normalization=([1.0, -2.0], [4.0, 0.25])).to(F64)
    with torch.no_grad():
        for p in ctrl.parameters():
            p.normal_(0, 0.7, generator=torch.Generator().manual_seed(p.numel()))
    te, ne = TorchEngine(dyn, ctrl, 3), NumbaEngine(dyn, ctrl, 3)
    theta = te.get_theta()
    s0 = torch.tensor([[0.3, -0.4]], dtype=F64)
    _, ac = ne.simulate(theta, s0)
    G = torch.zeros(1, 4, 2, dtype=F64)
    G[0, 3] = torch.tensor([1.0, -0.5], dtype=F64)
    for live in (torch.tensor([[False, True, True]]), torch.ones(1, 3, dtype=torch.bool)):
        g_t, g_n = te.vjp(theta, s0[0], ac[0], live, G), ne.vjp(theta, s0[0], ac[0], live, G)
        assert rel(g_n, g_t) <= 1e-12 and float(g_t.abs().max()) > 0
    # the raw-state network with the map folded into its first layer computes the same actions
    raw = MLPController(2, 1, [3], "none", 3).to(F64)
    with torch.no_grad():
        for dst, src in zip(raw.parameters(), ctrl.parameters()):
            dst.copy_(src)
        d, c = torch.tensor([4.0, 0.25], dtype=F64), torch.tensor([1.0, -2.0], dtype=F64)
        raw.layers[0].weight.div_(d)
        raw.layers[0].bias.sub_(raw.layers[0].weight @ c)
    s = torch.randn(5, 2, dtype=F64, generator=torch.Generator().manual_seed(9))
    assert torch.allclose(raw(s, 0), ctrl(s, 0), rtol=1e-12, atol=1e-12)


def test_identity_map_is_bit_identical_to_raw_inputs():
    """Raw states enter the kernels as (s - 0) / 1, exactly s: a controller with the identity
    map and one without compute the same bits (rollouts and gradients, torch and numba)."""
    task = load_task(ROOT / "specs" / "dubins_100" / "task.toml")
    steps = 30
    plain = build_controller_for(task, seed=6)
    ident = MLPController(2, 2, [20], "normalized", task.steps, normalization=([0.0, 0.0], [1.0, 1.0])).to(F64)
    with torch.no_grad():
        for dst, src in zip(ident.parameters(), plain.parameters()):
            dst.copy_(src)
    s0 = task.sample_initial(3, seed=0) * 10
    G = torch.randn(2, steps + 1, 2, dtype=F64, generator=torch.Generator().manual_seed(1))
    live = torch.rand(2, steps, generator=torch.Generator().manual_seed(2)) > 0.5
    for make in (TorchEngine, NumbaEngine):
        a, b = make(task.dynamics(), plain, steps), make(task.dynamics(), ident, steps)
        theta = a.get_theta()
        (sa, aa), (sb, ab) = a.simulate(theta, s0), b.simulate(theta, s0)
        assert torch.equal(sa, sb) and torch.equal(aa, ab)
        assert torch.equal(a.vjp(theta, s0[0], aa[0], live, G), b.vjp(theta, s0[0], ab[0], live, G))
