"""The draws of initial states and noise (stlsynth/draws.py): one convention for the runs of a
seed, shared by verify and simulate, and training's own per-iteration draws."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from stlsynth import draws
from stlsynth.task import load_task

from .cli_util import invoke

ROOT = Path(__file__).resolve().parent.parent
NOISY = ROOT / "specs" / "linear2d_noisy" / "task.toml"


def test_runs_do_not_depend_on_how_they_are_chunked():
    task = load_task(NOISY)
    whole = draws.Runs(task, 5, noise=True).take(300)
    runs = draws.Runs(task, 5, noise=True)
    parts = [runs.take(n) for n in (1, 255, 44)]  # across a NOISE_BLOCK boundary
    assert torch.equal(whole[0], torch.cat([p[0] for p in parts]))
    assert torch.equal(whole[1], torch.cat([p[1] for p in parts]))
    plain = draws.Runs(task, 5, noise=False).take(300)
    assert plain[1] is None and torch.equal(plain[0], task.sample_initial(300, 5))
    assert not torch.equal(plain[0], whole[0])  # the initial noise is part of a run


def test_simulate_shows_the_runs_verify_draws(tmp_path):
    """`simulate --samples N --seed s` starts from the first N runs of `verify --seed s`
    (states and noise), so its robustness is theirs."""
    task = load_task(NOISY)
    s0, w = draws.Runs(task, 3, noise=True).take(6)
    r = invoke("simulate", NOISY, "--samples", "6", "--seed", "3", "--json")
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["initial_states"] == s0.tolist()
    from stlsynth.artifacts import make_engine
    from stlsynth.dynamics import build_controller
    n, m = len(task.states), len(task.model.actions)
    ctrl = build_controller(task.config.controller, n, m, task.steps, 3, torch.float64)
    engine = make_engine(task, ctrl, torch.float64, "cpu", "torch")
    states, _ = engine.simulate(engine.get_theta(), s0, w)
    rho = task.compiled_spec()
    from stlsynth.semantics import robustness
    np.testing.assert_allclose(out["robustness"], robustness(rho, states, task.states).numpy(), rtol=0, atol=1e-12)


def test_training_draws_come_from_the_training_generator_in_order():
    task = load_task(NOISY)
    draw_s0 = draws.training_initial(task, torch.float64, "cpu")
    draw_noise = draws.training_noise(task, torch.float64, "cpu")
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    s0 = draw_s0(a)
    ds0, w = draw_noise(a)
    low, high = task.initial_box()
    assert torch.equal(s0, low + (high - low) * torch.as_tensor(b.random(2)))
    std_i, std_p = task.initial_std(), task.process_std()
    assert torch.equal(ds0, std_i * torch.as_tensor(b.standard_normal(2)))
    assert torch.equal(w, std_p * torch.as_tensor(b.standard_normal((task.steps, 2))))
    assert draws.training_noise(load_task(ROOT / "specs" / "dubins_10" / "task.toml"), torch.float64, "cpu") is None
