"""Task files and checkpoints written before [train] was grouped keep loading: old flat keys are
migrated (one warning line), options that were removed load at their default and are a clear
error when set to anything else."""

from __future__ import annotations

from pathlib import Path

import pytest

from stlsynth.errors import StlsynthError
from stlsynth.task import load_task

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
OLD = {"tie_tolerance": 0.1, "tie_limit": 3, "smooth_guard": True, "smooth_tolerance": 1.0,
       "stall_iterations": 5, "stall_action": "restart", "stop": "success_rate", "success_rate": 0.9,
       "check_every": 10, "check_samples": 20, "smooth_moments": "shared", "accept_all": False,
       "tie_conjuncts": False}
NEW = {"ties": {"tolerance": 0.1, "limit": 3}, "guard": {"enabled": True, "tolerance": 1.0},
       "stall": {"iterations": 5, "action": "restart"},
       "stop": {"rule": "success_rate", "rate": 0.9, "every": 10, "samples": 20}}


def _task(tmp_path: Path, train: str) -> Path:
    text = DUBINS10.read_text().replace('"../../models/', f'"{ROOT}/models/').replace(
        '"../dubins/', f'"{ROOT}/specs/dubins/').replace('"theta0.json"', f'"{ROOT}/specs/dubins_10/theta0.json"')
    path = tmp_path / "task.toml"
    path.write_text(text.replace('[train]                   # the paper\'s code settings\n',
                                 "[train]\n" + train + "\n"))
    return path


def test_old_flat_keys_mean_the_new_tables():
    old, new = load_task(DUBINS10, overrides={"train": OLD}), load_task(DUBINS10, overrides={"train": NEW})
    assert old.config.train == new.config.train
    assert len(old.config.notices) == 1 and "tie_tolerance -> ties.tolerance" in old.config.notices[0]
    assert "accept_all (removed" in old.config.notices[0]
    assert not new.config.notices


def test_old_keys_in_a_file_load_with_one_warning_line(tmp_path):
    path = _task(tmp_path, "tie_tolerance = 0.5\nsmooth_guard = true\n")
    r = invoke("train", path, "--out", tmp_path / "run", "--json", "--max-iterations", "1")
    assert r.exit_code in (0, 2), r.stderr
    lines = [l for l in r.stderr.splitlines() if "old [train] keys" in l]
    assert len(lines) == 1 and "smooth_guard -> guard.enabled" in lines[0]


@pytest.mark.parametrize("key,value", [("smooth_moments", '"own"'), ("accept_all", "true"),
                                       ("tie_conjuncts", "true")])
def test_removed_options_are_an_error_when_set(tmp_path, key, value):
    path = _task(tmp_path, f"{key} = {value}\n")
    r = invoke("simulate", path)
    assert r.exit_code == 1 and "Traceback" not in r.stderr
    assert f"`train.{key}` was removed" in r.stderr and str(path) in r.stderr
    assert r.stderr.count("\n") <= 1


def test_an_old_key_and_its_new_name_together_are_an_error():
    with pytest.raises(StlsynthError, match="old name of `train.ties.tolerance`"):
        load_task(DUBINS10, overrides={"train": {"tie_tolerance": 0.1, "ties": {"tolerance": 0.2}}})


def test_an_old_checkpoint_resumes(tmp_path):
    """A checkpoint written before the change: old key spellings in its embedded task text and
    its overrides, and the training section's old `smooth_m`/`smooth_v` (None)."""
    import json

    from stlsynth.train.checkpoint import load_checkpoint, save_checkpoint
    out = tmp_path / "run"
    r = invoke("train", DUBINS10, "--out", out, "--json", "--max-iterations", "1", "--set", "train.lr=1e-4")
    assert r.exit_code == 2, r.stderr
    data = load_checkpoint(out / "controller.pt")
    data["task"]["text"] = data["task"]["text"].replace("b = 15\n", "b = 15\nsmooth_guard = false\ntie_limit = 4\n")
    data["overrides"] = json.dumps({"train": {"lr": 1e-4, "stall_iterations": 0, "smooth_moments": "shared"}})
    data["training"].update(smooth_m=None, smooth_v=None)
    for k in ("format", "version", "stlsynth_version", "torch_version"):
        data.pop(k)
    save_checkpoint(out / "controller.pt", data)
    r = invoke("train", DUBINS10, "--out", out, "--resume", "--json", "--max-iterations", "2")
    assert r.exit_code == 2, r.stderr
    assert "old [train] keys" in r.stderr
    assert load_checkpoint(out / "controller.pt")["training"]["iteration"] == 2
