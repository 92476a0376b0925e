"""Regression: `simulate TASK.toml` drew random weights even where the task gives `[controller]
weights` (train starts from them), and built fresh controllers without the task's input map."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"  # ships the paper's initial guess, theta0.json


def _min_robustness(*args) -> float:
    r = invoke("simulate", DUBINS10, "--json", *args)
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)["min_robustness"]


def test_simulate_of_a_task_starts_from_its_weights_like_train():
    given = _min_robustness("--weights", DUBINS10.parent / "theta0.json")
    assert _min_robustness() == given
    assert _min_robustness("--seed", "5") == given  # the seed draws nothing when the task gives weights


def test_the_first_training_iteration_sees_the_same_weights(tmp_path):
    r = invoke("train", DUBINS10, "--out", tmp_path / "t", "--max-iterations", "1", "--quiet")
    assert r.exit_code in (0, 2), r.stderr
    first = json.loads((tmp_path / "t" / "history.jsonl").read_text().splitlines()[0])
    assert first["robustness"] == pytest.approx(_min_robustness(), abs=1e-12)  # numba engine vs torch
