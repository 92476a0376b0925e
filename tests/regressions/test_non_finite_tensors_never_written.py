"""No checkpoint holds a NaN or infinite tensor: `save_checkpoint` refuses one, and a run whose
update turns the weights or the Adam moments non-finite stops with a clear error, its checkpoint
holding the last finite iteration (which loads and resumes)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from ..cli_util import history, invoke
from stlsynth.errors import StlsynthError
from stlsynth.train import algorithm
from stlsynth.train.adam import Moments
from stlsynth.train.checkpoint import load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


def test_save_checkpoint_refuses_non_finite_tensors(tmp_path):
    for bad in (float("nan"), float("inf")):
        payload = {"theta": torch.zeros(3), "training": {"adam_v": torch.tensor([0.0, bad])}}
        with pytest.raises(StlsynthError, match="`training.adam_v` is not finite"):
            save_checkpoint(tmp_path / "c.pt", payload)
        assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("what", ["theta", "moments"])
def test_a_diverging_update_ends_the_run_with_the_last_finite_checkpoint(tmp_path, monkeypatch, what):
    real = algorithm.adam_ascent

    def adam(theta, grad, mom, t, lr):
        th, m = real(theta, grad, mom, t, lr)
        if t == 3:  # the update of iteration 3 overflows
            if what == "theta":
                th = th + float("nan")
            else:
                m = Moments(m.m, m.v + float("inf"))
        return th, m
    monkeypatch.setattr(algorithm, "adam_ascent", adam)
    out = tmp_path / "run"
    r = invoke("train", DUBINS10, "--out", out, "--max-iterations", "6", "--set", "train.lr=1e-4", "--json")
    error = r.stderr.splitlines()[-1]  # after the progress log
    assert r.exit_code == 1 and error.startswith("stlsynth: error: training diverged"), r.stderr
    assert "the update of iteration 3" in error and "holds iteration 2" in error
    data = load_checkpoint(out / "controller.pt")  # loads: everything in it is finite
    assert data["training"]["iteration"] == 2 and [h["iteration"] for h in history(out)] == [1, 2]
    monkeypatch.setattr(algorithm, "adam_ascent", real)
    r = invoke("train", DUBINS10, "--out", out, "--resume", "--json")
    assert r.exit_code == 2, r.stderr
    assert [h["iteration"] for h in history(out)] == list(range(1, 7))
