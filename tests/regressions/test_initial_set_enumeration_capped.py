"""Training states are counted before they are enumerated or drawn (a 30-D box's 2^30 corners
used to be enumerated), and initial states are drawn in chunks that equal one big draw."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from stlsynth.errors import StlsynthError
from stlsynth.task import load_task

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]


def _box_task(tmp_path, dims, train_samples=None):
    names = [f"x{i}" for i in range(dims)]
    (tmp_path / "m.toml").write_text(
        f'name = "m"\ndt = 0.1\nstates = {names!r}\nactions = ["a"]\n[update]\n'
        + "".join(f'{s} = "{s} + 0.1*a"\n' for s in names))
    (tmp_path / "s.stl").write_text(f"signal {', '.join(names)}\nalways[0, 3] (x0 < 10)\n")
    box = lambda v: "{" + ", ".join(f"{s} = {v}" for s in names) + "}"
    line = "" if train_samples is None else f"train_samples = {train_samples}\n"
    task = tmp_path / "task.toml"
    task.write_text(f'model = "m.toml"\nspec = "s.stl"\n[initial]\nlow = {box(0)}\nhigh = {box(1)}\n{line}'
                    "[controller]\nhidden = [3]\n")
    return task


def test_corners_of_a_30d_box_are_refused_with_a_hint(tmp_path):
    task = _box_task(tmp_path, 30)
    for args in (["simulate", task], ["train", task, "--out", tmp_path / "run"],
                 ["train", task, "--out", tmp_path / "runs", "--restarts", "2"]):
        r = invoke(*args)
        assert r.exit_code == 1, r.stderr
        err = r.stderr.strip()
        assert err.startswith(f"{task}:3: error: [initial] train_samples = \"corners+center\" on a 30-D box"), err
        assert "2^30 corners + the centre) is 1073741825, more than the limit of 4096 training states" in err
        assert "STLSYNTH_MAX_TRAIN_STATES" in err and "train_samples = N" in err and '"center"' in err
    assert not (tmp_path / "run" / "controller.pt").exists()


def test_the_alternatives_work(tmp_path):
    task = _box_task(tmp_path, 30, '"center"')
    assert load_task(task).train_states().shape == (1, 30)
    task = _box_task(tmp_path, 30, "64")
    assert load_task(task).train_states().shape == (64, 30)
    r = invoke("simulate", _box_task(tmp_path, 30), "--samples", "3", "--json")
    assert r.exit_code == 0, r.stderr


def test_huge_train_samples_is_refused_before_drawing(tmp_path):
    task = _box_task(tmp_path, 3, "1000000000000")
    with pytest.raises(StlsynthError, match=r"task.toml:6: error: \[initial\] train_samples is 1000000000000, "
                                            r"more than the limit of 4096 training states"):
        load_task(task).train_states()


def test_the_limit_is_exact_and_overridable(tmp_path, monkeypatch):
    task = load_task(_box_task(tmp_path, 12, '"corners"'))
    assert task.train_states().shape == (4096, 12)
    task = load_task(_box_task(tmp_path, 12))  # + the centre: one too many
    with pytest.raises(StlsynthError, match="is 4097, more than the limit of 4096"):
        task.train_states()
    monkeypatch.setenv("STLSYNTH_MAX_TRAIN_STATES", "4097")
    assert task.train_states().shape == (4097, 12)
    monkeypatch.setenv("STLSYNTH_MAX_TRAIN_STATES", "2")
    with pytest.raises(StlsynthError, match="STLSYNTH_MAX_TRAIN_STATES"):
        load_task(_box_task(tmp_path, 1)).train_states()  # 2 corners + the centre


def test_chunked_draws_equal_one_draw():
    task = load_task(ROOT / "specs" / "quad_landing" / "task.toml")
    whole = task.sample_initial(1000, seed=7)
    for chunk in (1, 3, 16, 333, 1000):
        draw = task.initial_draws(seed=7)
        parts = torch.cat([draw(min(chunk, 1000 - a)) for a in range(0, 1000, chunk)])
        assert torch.equal(parts, whole), chunk


def test_the_success_rate_and_validation_rollouts_are_size_checked(tmp_path, monkeypatch):
    """`check_training` reads the grouped [train.stop] table (it once compared the table itself
    with a string, so the success-rate rollouts were never checked)."""
    root = Path(__file__).resolve().parents[2]
    task = load_task(root / "specs" / "linear2d_noisy" / "task.toml",
                     overrides={"train": {"stop": {"rule": "success_rate", "samples": 10 ** 7}}})
    with pytest.raises(StlsynthError, match="success-rate check"):
        task.check_training(1)
    task = load_task(root / "specs" / "dubins_10" / "task.toml", overrides={"train": {"validate": 10 ** 8}})
    with pytest.raises(StlsynthError, match="validation rollouts"):
        task.check_training(1)
