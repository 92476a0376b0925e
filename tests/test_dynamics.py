"""Dynamics compiler, integrators, controllers and the frozen-action rollout."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import pytest
import torch

from stlsynth.config import ModelConfig, load_model
from stlsynth.dynamics import Dynamics, MLPController, rollout
from stlsynth.errors import StlsynthError


def linear_model(method: str, substeps: int) -> Dynamics:
    # x' = -lam x + u ; closed form over dt with constant u: x e^{-lam dt} + u (1 - e^{-lam dt}) / lam
    return Dynamics(ModelConfig(name="lin", dt=0.5, states=["x"], actions=["u"],
                                derivatives={"x": "-lam*x + u"}, parameters={"lam": 0.8},
                                integrator={"method": method, "substeps": substeps}))


def closed_form(x, u, lam=0.8, dt=0.5):
    e = math.exp(-lam * dt)
    return x * e + u * (1 - e) / lam


@pytest.mark.parametrize("method,substeps,tol", [("euler", 1, 0.3), ("euler", 1000, 1e-3),
                                                 ("rk4", 1, 1e-3), ("rk4", 20, 1e-8)])
def test_integrators_against_closed_form(method, substeps, tol):
    dyn = linear_model(method, substeps)
    s = torch.tensor([[1.0], [-2.0], [0.3]], dtype=torch.float64)
    a = torch.tensor([[0.5], [1.0], [-3.0]], dtype=torch.float64)
    got = dyn.step(s, a)
    want = torch.tensor([[closed_form(float(x), float(u))] for x, u in zip(s[:, 0], a[:, 0])],
                        dtype=torch.float64)
    assert torch.allclose(got, want, atol=tol, rtol=0)


def test_rk4_is_fourth_order():
    errs = []
    for n in (2, 4):
        dyn = linear_model("rk4", n)
        got = float(dyn.step(torch.tensor([[1.0]], dtype=torch.float64),
                             torch.tensor([[0.5]], dtype=torch.float64))[0, 0])
        errs.append(abs(got - closed_form(1.0, 0.5)))
    assert 12 < errs[0] / errs[1] < 20  # halving h divides the error by ~16


def test_euler_single_step_is_exact_formula():
    dyn = linear_model("euler", 1)
    s = torch.tensor([[2.0]], dtype=torch.float64)
    a = torch.tensor([[1.0]], dtype=torch.float64)
    assert float(dyn.step(s, a)) == 2.0 + 0.5 * (-0.8 * 2.0 + 1.0)


def test_discrete_update_and_inputs_in_order():
    dyn = Dynamics(ModelConfig(name="d", dt=1.0, states=["x", "y"], actions=["a"],
                               inputs={"u": "tanh(a)", "w": "2*u"}, update={"x": "x + w", "y": "y*x"}))
    s = torch.tensor([[1.0, 3.0]], dtype=torch.float64)
    a = torch.tensor([[0.2]], dtype=torch.float64)
    out = dyn.step(s, a)
    assert float(out[0, 0]) == 1.0 + 2 * math.tanh(0.2)
    assert float(out[0, 1]) == 3.0  # uses the old x
    assert float(dyn.inputs(s, a)["w"][0]) == 2 * math.tanh(0.2)


def test_float32_and_batch():
    dyn = linear_model("euler", 3)
    s = torch.randn(1000, 1)
    out = dyn.step(s, torch.zeros(1000, 1))
    assert out.dtype == torch.float32 and out.shape == (1000, 1)


def make_loop():
    dyn = Dynamics(ModelConfig(name="car", dt=0.1, states=["x", "y"], actions=["a1", "a2"],
                               inputs={"v": "tanh(0.5*a1) + 1"},
                               derivatives={"x": "v*cos(a2)", "y": "v*sin(a2)"}))
    torch.manual_seed(0)
    ctrl = MLPController(2, 2, [8], "normalized", 12).double()
    s0 = torch.tensor([[0.0, 0.0], [0.5, -0.2]], dtype=torch.float64)
    return dyn, ctrl, s0


def test_frozen_mask_keeps_forward_values_and_blocks_gradients():
    dyn, ctrl, s0 = make_loop()
    states, actions = rollout(dyn, ctrl, s0, 12)
    live = torch.zeros(12, dtype=torch.bool)
    live[[0, 5]] = True
    recorded = actions.detach()
    fs, fa = rollout(dyn, ctrl, s0, 12, frozen=~live, recorded=recorded)
    assert torch.equal(fs, states) and torch.equal(fa, actions)
    params = list(ctrl.parameters())
    g = torch.autograd.grad(fs[:, -1].sum(), params)
    g_full = torch.autograd.grad(states[:, -1].sum(), params)
    assert any(not torch.allclose(a, b) for a, b in zip(g, g_full))
    # Independent check: finite differences of the *sampled* map theta -> J, in which frozen
    # steps replay the recorded actions whatever theta is.
    eps = 1e-6
    with torch.no_grad():
        for p, gp in zip(params, g):
            for idx in [(0,) * p.ndim, tuple(d - 1 for d in p.shape)]:
                old = p[idx].item()
                p[idx] = old + eps
                up = rollout(dyn, ctrl, s0, 12, frozen=~live, recorded=recorded)[0][:, -1].sum()
                p[idx] = old - eps
                down = rollout(dyn, ctrl, s0, 12, frozen=~live, recorded=recorded)[0][:, -1].sum()
                p[idx] = old
                assert abs((up - down).item() / (2 * eps) - gp[idx].item()) < 1e-6
    # With every step frozen nothing depends on the parameters.
    none_live, _ = rollout(dyn, ctrl, s0, 12, frozen=torch.ones(12, dtype=torch.bool), recorded=recorded)
    assert not none_live.requires_grad


def test_all_live_mask_equals_full_backprop():
    dyn, ctrl, s0 = make_loop()
    states, actions = rollout(dyn, ctrl, s0, 12)
    fs, _ = rollout(dyn, ctrl, s0, 12, frozen=torch.zeros(12, dtype=torch.bool), recorded=actions.detach())
    params = list(ctrl.parameters())
    g1 = torch.autograd.grad(states.sum(), params)
    g2 = torch.autograd.grad(fs.sum(), params)
    for a, b in zip(g1, g2):
        assert torch.equal(a, b)


def test_process_noise_is_seeded():
    dyn, ctrl, s0 = make_loop()
    std = torch.tensor([0.1, 0.1], dtype=torch.float64)
    with torch.no_grad():
        a, _ = rollout(dyn, ctrl, s0, 5, process_std=std, generator=torch.Generator().manual_seed(3))
        b, _ = rollout(dyn, ctrl, s0, 5, process_std=std, generator=torch.Generator().manual_seed(3))
        c, _ = rollout(dyn, ctrl, s0, 5)
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_mlp_time_inputs_match_concatenated_input():
    torch.manual_seed(1)
    for mode in ("raw", "normalized"):
        ctrl = MLPController(3, 2, [5, 4], mode, 50).double()
        s = torch.randn(7, 3, dtype=torch.float64)
        t = 17.0 if mode == "raw" else 17 / 50
        h = torch.cat([s, torch.full((7, 1), t, dtype=torch.float64)], 1)
        for i, layer in enumerate(ctrl.layers):
            h = layer(h) if i == 0 else layer(torch.tanh(h))
        assert torch.allclose(ctrl(s, 17), h, atol=1e-14)


# ------------------------------------------------------------------ TOML error paths

BAD_MODELS = {
    "missing_derivative": ('name="m"\ndt=0.1\nstates=["x","y"]\nactions=["a"]\n[derivatives]\nx="a"\n',
                           "no equation for state `y`"),
    "unknown_key": ('name="m"\ndt=0.1\nstates=["x"]\nactions=["a"]\nspeed=3\n[derivatives]\nx="a"\n',
                    "unknown key `speed`"),
    "type_error": ('name="m"\ndt="fast"\nstates=["x"]\nactions=["a"]\n[derivatives]\nx="a"\n', "`dt`"),
    "bad_toml": ('name="m"\ndt=0.1\nstates=["x"\n', "invalid TOML"),
    "both_sections": ('name="m"\ndt=0.1\nstates=["x"]\nactions=["a"]\n[derivatives]\nx="a"\n[update]\nx="a"\n',
                      "exactly one of"),
}


@pytest.mark.parametrize("case", sorted(BAD_MODELS))
def test_model_errors_are_one_line(tmp_path, case):
    text, needle = BAD_MODELS[case]
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(StlsynthError) as exc:
        load_model(path)
    msg = str(exc.value)
    assert needle in msg and msg.startswith(str(path))


def test_model_expression_errors_name_line(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text('name="m"\ndt=0.1\nstates=["x"]\nactions=["a"]\n[derivatives]\nx = "a + bogus"\n')
    with pytest.raises(StlsynthError) as exc:
        Dynamics(load_model(path), str(path), path.read_text())
    assert str(exc.value).startswith(f"{path}:6: error:") and "bogus" in str(exc.value)
    path.write_text('name="m"\ndt=0.1\nstates=["x"]\nactions=["a"]\n[derivatives]\nx = "a +"\n')
    with pytest.raises(StlsynthError) as exc:
        Dynamics(load_model(path), str(path), path.read_text())
    assert str(exc.value).startswith(f"{path}:6: error:") and "syntax error" in str(exc.value)


def test_unknown_model_key_line(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text('name="m"\ndt=0.1\nstates=["x"]\nactions=["a"]\n[integrator]\nmethod="rk5"\n[derivatives]\nx="a"\n')
    with pytest.raises(StlsynthError) as exc:
        load_model(path)
    assert str(exc.value).startswith(f"{path}:6: error:")


def test_task_errors_through_cli(tmp_path):
    model = tmp_path / "m.toml"
    model.write_text('name="m"\ndt=0.1\nstates=["x"]\nactions=["a"]\n[derivatives]\nx="a"\n')
    (tmp_path / "s.stl").write_text("always[0,3] (x < 5)\n")
    task = tmp_path / "task.toml"
    task.write_text(textwrap.dedent('''\
        model = "m.toml"
        spec = "s.stl"
        [initial]
        low = { x = 0, z = 1 }
        high = { x = 0, z = 1 }
        '''))
    r = subprocess.run([sys.executable, "-m", "stlsynth.cli", "simulate", str(task)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"{task}:4: error:" in r.stderr and "`z`" in r.stderr
    (tmp_path / "s.stl").write_text("always[0,3] (speed < 5)\n")
    task.write_text('model = "m.toml"\nspec = "s.stl"\n[initial]\nlow = { x = 0 }\nhigh = { x = 0 }\n')
    r = subprocess.run([sys.executable, "-m", "stlsynth.cli", "simulate", str(task)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "unknown name `speed`" in r.stderr and "s.stl:1:14" in r.stderr
