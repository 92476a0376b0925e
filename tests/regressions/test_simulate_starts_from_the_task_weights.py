"""Regression: `simulate TASK.toml` drew random weights even where the task gives `[controller]
weights` (train starts from them), and built fresh controllers without the task's input map."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ..cli_util import dubins10_with_paper_weights, invoke

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10"
THETA0 = DUBINS10 / "theta0.json"  # the paper's initial guess (raw step k as time input)


@pytest.fixture
def task(tmp_path) -> Path:
    """dubins_10 with `[controller] weights` = the paper's initial guess."""
    return dubins10_with_paper_weights(tmp_path / "task")


def _min_robustness(task, *args) -> float:
    r = invoke("simulate", task, "--json", *args)
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)["min_robustness"]


def test_simulate_of_a_task_starts_from_its_weights_like_train(task):
    given = _min_robustness(task, "--weights", THETA0)
    assert _min_robustness(task) == given
    assert _min_robustness(task, "--seed", "5") == given  # the seed draws nothing when the task gives weights
    assert _min_robustness(DUBINS10 / "task.toml", "--seed", "5") != given  # a task without weights: random


def test_the_first_training_iteration_sees_the_same_weights(task, tmp_path):
    r = invoke("train", task, "--out", tmp_path / "t", "--max-iterations", "1", "--quiet")
    assert r.exit_code in (0, 2), r.stderr
    first = json.loads((tmp_path / "t" / "history.jsonl").read_text().splitlines()[0])
    assert first["robustness"] == pytest.approx(_min_robustness(task), abs=1e-12)  # numba engine vs torch
