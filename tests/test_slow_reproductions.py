"""Long reproduction runs (`make test-slow`, excluded from `make test`): every shipped task
trains to a satisfying controller from its shipped defaults, seed 0.

Measured (eleventh session, 2-core AMD EPYC, beside two jobs at nice 19): 22 min 47 s for the
whole of `make test-slow`; multi_dubins10 380 s (3285 iterations), quad12_hoops 353 s (409: a
stall at 302, then the warm start), quad_landing 123 s, the fuzz 466 s, the rest seconds each.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from .cli_util import history, invoke
from stlsynth.semantics import compile_spec, robustness
from stlsynth.train.checkpoint import load_checkpoint
from stlsynth.artifacts import controller_from_checkpoint, make_engine, task_from_checkpoint

ROOT = Path(__file__).resolve().parents[1]
TASKS = sorted(p.parent.name for p in (ROOT / "specs").glob("*/task.toml"))


def test_every_shipped_task_is_listed():
    """Not slow: the list the slow runs cover is every specs/*/task.toml (a new task is run too)."""
    assert len(TASKS) >= 10 and {"dubins_10", "quad_landing", "multi_dubins10", "quad12_hoops"} <= set(TASKS)


def _rollout_min_robustness(ckpt: Path) -> float:
    """The saved controller's exact robustness, min over the task's training states, by a fresh
    torch rollout (not the trainer's bookkeeping)."""
    data = load_checkpoint(ckpt)
    task = task_from_checkpoint(data)
    eng = make_engine(task, controller_from_checkpoint(data, task), torch.float64, "cpu", "torch")
    states, _ = eng.simulate(data["theta"], task.train_states(0, torch.float64))
    return float(robustness(compile_spec(task.spec), states, task.states).min())


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_shipped_task_trains_from_its_defaults(task, tmp_path):
    r = invoke("train", ROOT / "specs" / task / "task.toml", "--out", tmp_path, "--json")
    assert r.exit_code == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert res["satisfied"] is True and res["robustness"] > 0, res
    assert history(tmp_path)[-1]["robustness"] == res["robustness"]
    data = load_checkpoint(tmp_path / "controller.pt")
    if task_from_checkpoint(data).process_std() is None:  # noise-free: the reported number is the rollout's
        assert _rollout_min_robustness(tmp_path / "controller.pt") == pytest.approx(res["robustness"], abs=1e-9)


@pytest.mark.slow
def test_zoo_cartpole_balances_from_random_weights_through_the_curriculum_climb(tmp_path):
    """Regression (seventeenth session): the cart-pole's plans and their fit stay far from
    balancing and the whole-trace climb leaves the pole fallen (-3.5, 0/8 selection seeds); the
    curriculum climb after it satisfies (seed 0: iteration 466, about 35 s)."""
    r = invoke("train", ROOT / "specs" / "zoo" / "cartpole_balance" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "1000")
    assert r.exit_code == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["satisfied"] is True
    stages = json.loads((tmp_path / "report.json").read_text())["warm_start"]["stages"]
    assert stages["climb"]["robustness"] < 0 < stages["curriculum"]["robustness"]
    assert stages["curriculum"]["known"] == 101
