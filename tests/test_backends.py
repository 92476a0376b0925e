"""The backend options without Ray: refused clearly where they cannot apply."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from .cli_util import invoke

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_backend_is_refused(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--backend", "slurm")
    assert r.exit_code == 1
    assert "--backend must be local or ray, got `slurm`" in r.stderr


def test_address_needs_the_ray_backend(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--address", "10.0.0.1:6379")
    assert r.exit_code == 1
    assert "--address names a Ray cluster" in r.stderr


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="Ray is installed")
def test_ray_backend_without_ray_names_the_extra(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--backend", "ray")
    assert r.exit_code == 1
    assert "pip install 'stlsynth[ray]'" in r.stderr


def test_core_never_imports_ray():
    import subprocess
    import sys
    code = ("import sys, stlsynth.cli, stlsynth.verify, stlsynth.train.portfolio, stlsynth.backends, "
            "stlsynth.sweep; "
            "assert 'ray' not in sys.modules, 'ray imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_sweep_grid_and_seeds():
    from stlsynth.sweep import grid, parse_seeds
    assert parse_seeds("0-2,5") == [0, 1, 2, 5]
    assert grid(["train.lr=1e-3,3e-3", "initial.low={x=1,y=2}"]) == [
        ["train.lr=1e-3", "initial.low={x=1,y=2}"], ["train.lr=3e-3", "initial.low={x=1,y=2}"]]
    assert grid(None) == [[]]


def test_sweep_tabulates_every_run(tmp_path):
    import json
    r = invoke("sweep", ROOT / "specs" / "dubins_10" / "task.toml", "--seeds", "5-6", "--set", "train.lr=0.01,1e-12",
               "--max-iterations", "3", "--out", tmp_path, "--workers", "2", "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert [(row["setting"], row["seed"]) for row in doc["rows"]] == [
        ("train.lr=0.01", 5), ("train.lr=0.01", 6), ("train.lr=1e-12", 5), ("train.lr=1e-12", 6)]
    lines = (tmp_path / "sweep.csv").read_text().splitlines()
    assert lines[0] == "setting,seed,success,iterations,seconds,robustness,error" and len(lines) == 5
    s = {e["setting"]: e for e in doc["summary"]}
    assert s["train.lr=1e-12"]["runs"] == 2 and s["train.lr=1e-12"]["median_iterations"] <= 3
    assert (tmp_path / "runs" / "train.lr=0.01" / "seed-5" / "controller.pt").exists()
    again = invoke("sweep", ROOT / "specs" / "dubins_10" / "task.toml", "--seeds", "5", "--out", tmp_path)
    assert again.exit_code == 1 and "--force" in again.stderr


def test_sweep_refuses_a_bad_setting_before_any_run(tmp_path):
    r = invoke("sweep", ROOT / "specs" / "dubins_10" / "task.toml", "--seeds", "0", "--set", "train.lr=abc,0.1",
               "--out", tmp_path)
    assert r.exit_code == 1 and not (tmp_path / "sweep.csv").exists()
