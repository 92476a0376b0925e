"""A checkpoint is rebuilt from the texts it embeds, with the same checks as files, and never
from the disk (issue 15): an embedded path missing from the checkpoint used to be read from the
disk (echoing the first line of /etc/passwd in the error), and `--resume` re-read the task's
`[controller] weights` file.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from stlsynth.train.checkpoint import save_checkpoint

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]


def copy_dubins10(dest: Path) -> Path:
    """dubins_10 (with its `[controller] weights` file) in a folder of its own."""
    (dest / "specs").mkdir(parents=True)
    shutil.copytree(ROOT / "specs" / "dubins_10", dest / "specs" / "dubins_10")
    shutil.copytree(ROOT / "specs" / "dubins", dest / "specs" / "dubins")
    shutil.copytree(ROOT / "models", dest / "models")
    task = dest / "specs" / "dubins_10" / "task.toml"  # given the paper's initial guess, a weights file
    task.write_text(task.read_text().replace("hidden = [20]\n", 'hidden = [20]\nweights = "theta0.json"\n'
                                                                 'time_input = "raw"\n', 1))
    assert "theta0.json\"" in task.read_text()
    return task


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A one-iteration run whose task files are then deleted."""
    base = tmp_path_factory.mktemp("ckpt")
    task = copy_dubins10(base / "files")
    out = base / "run"
    r = invoke("train", task, "--out", out, "--max-iterations", "1", "--engine", "torch", "--json",
               "--set", "train.lr=1e-4")
    assert r.exit_code in (0, 2), r.stderr
    shutil.rmtree(base / "files")
    return out / "controller.pt"


def tampered(src: Path, dest: Path, edit) -> Path:
    data = torch.load(src, weights_only=True)
    edit(data)
    dest.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(dest, {k: v for k, v in data.items() if k not in ("format", "version")})
    return dest


def one_line(r) -> str:
    assert r.exit_code == 1, r.stdout + r.stderr
    err = r.stderr.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


def test_complete_checkpoint_needs_no_files(trained, tmp_path):
    r = invoke("simulate", trained)
    assert r.exit_code in (0, 2), r.stderr
    r = invoke("verify", trained, "--samples", "20", "--out", tmp_path / "v", "--engine", "torch")
    assert r.exit_code in (0, 2), r.stderr


def test_resume_does_not_read_the_weights_file(trained, tmp_path):
    """The task's `weights = "theta0.json"` is gone from disk; the weights are in the checkpoint."""
    run = tmp_path / "run"
    shutil.copytree(trained.parent, run)
    r = invoke("train", run, "--out", run, "--resume", "--max-iterations", "2", "--engine", "torch", "--json")
    assert r.exit_code in (0, 2), r.stderr
    assert len((run / "history.jsonl").read_text().splitlines()) == 2


@pytest.mark.parametrize("target", ["/etc/passwd", "/nonexistent/model.toml"])
def test_model_path_outside_the_checkpoint(trained, tmp_path, target):
    def edit(data):
        data["task"]["text"] = data["task"]["text"].replace('"../../models/dubins.toml"', json.dumps(target))
    ckpt = tampered(trained, tmp_path / "evil" / "controller.pt", edit)
    for r in (invoke("simulate", ckpt), invoke("verify", ckpt, "--samples", "10", "--engine", "torch"),
              invoke("export", ckpt, "--format", "json", "--out", tmp_path / "w.json")):
        err = one_line(r)
        assert f"damaged checkpoint: it holds no text for {target}" in err
        assert "root:" not in err
    assert not (tmp_path / "w.json").exists()


def test_missing_spec_text(trained, tmp_path):
    def edit(data):
        data["spec"]["path"] = "/somewhere/else.stl"
    err = one_line(invoke("simulate", tampered(trained, tmp_path / "c" / "controller.pt", edit)))
    assert "damaged checkpoint: it holds no text for" in err and "spec.stl" in err


def test_embedded_texts_are_validated_like_files(trained, tmp_path):
    canary = tmp_path / "PWNED"
    evil = json.dumps(f"y\nimport os\nos.system('touch {canary}')\ndef _f():\n    z")

    def edit(data):
        text = data["model"]["text"]
        assert 'states = ["x", "y"' in text
        data["model"]["text"] = text.replace('states = ["x", "y"', f'states = [{evil}, "x", "y"')
    ckpt = tampered(trained, tmp_path / "e" / "controller.pt", edit)
    for args in (["simulate", ckpt], ["verify", ckpt, "--samples", "10", "--engine", "numba"]):
        err = one_line(invoke(*args))
        assert "`states.0`" in err and "not a valid name" in err
    assert not canary.exists()

    def nan_dt(data):
        data["model"]["text"] = data["model"]["text"].replace("dt = 0.1", "dt = nan")
    err = one_line(invoke("simulate", tampered(trained, tmp_path / "n" / "controller.pt", nan_dt)))
    assert "`dt`: must be a finite number, got nan" in err
