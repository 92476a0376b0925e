"""Beyond-the-paper training switches (guarded re-smoothing, stall restarts, faithful mode) and
the restarts portfolio."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from .cli_util import history, invoke
from stlsynth.task import load_task
from stlsynth.config import DEFAULT_LR, PAPER_LR, TrainConfig
from stlsynth.train.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]






def settings(**train) -> TrainConfig:
    task = load_task(ROOT / "specs" / "dubins_100" / "task.toml", overrides={"train": train} if train else None)
    return task.config.train


def test_faithful_mode_restores_the_paper():
    d, f = settings(), settings(faithful=True)
    assert d.lr == DEFAULT_LR and not d.faithful and d.M == 20 and d.time_sampling
    assert settings(guard={"enabled": True}, lr=3e-3).guard.enabled
    assert f.lr == PAPER_LR and not f.guard.enabled and f.stall.iterations == 0 and f.ties.tolerance == 0
    g = settings(faithful=True, lr=0.01, guard={"enabled": True}, perturbation=0.1)
    assert g.lr == PAPER_LR and not g.guard.enabled and g.perturbation == 0  # faithful wins over the task
    assert g.ignored_by_faithful == ("lr = 0.01", "guard.enabled = true", "perturbation = 0.1")


def test_guarded_training_never_loses_robustness(tmp_path):
    """One training state: every accepted update improves (or keeps) its exact robustness."""
    r = invoke("train", ROOT / "specs" / "dubins_100" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "40", "--set", "train.guard.enabled=true")
    assert r.exit_code in (0, 2), r.stderr
    rho = [h["robustness"] for h in history(tmp_path)]
    assert all(b >= a - 1e-12 for a, b in zip(rho, rho[1:])), rho


def test_stall_restarts_from_the_best_iterate(tmp_path):
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "6", "--set", "train.lr=1e-12", "--set", "train.stall.iterations=2",
               "--set", "train.stall.action=restart", "--set", "train.warm_start.when=never")
    assert r.exit_code == 2, r.stderr
    hist = history(tmp_path)
    assert any(h.get("restart") for h in hist)
    t = load_checkpoint(tmp_path / "controller.pt")["training"]
    assert t["restarts"] >= 1


def test_portfolio_runs_attempts_and_records_the_winner(tmp_path):
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--restarts", "2", "--workers", "2", "--seed", "5")
    assert r.exit_code == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["satisfied"] and s["restarts"] == 2 and s["seed"] in (5, 6)
    data = load_checkpoint(tmp_path / "controller.pt")
    assert data["portfolio"]["winner"] == s["attempt"] and data["portfolio"]["restarts"] == 2
    assert (tmp_path / "attempts" / str(s["attempt"]) / "controller.pt").exists()
    report = json.loads((tmp_path / "report.json").read_text())
    assert len(report["portfolio"]["attempts"]) == 2
    # the winner's weights are what the top-level checkpoint holds
    win = load_checkpoint(tmp_path / "attempts" / str(s["attempt"]) / "controller.pt")
    assert torch.equal(win["theta"], data["theta"])
    again = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--restarts", "2")
    assert again.exit_code == 1 and "--force" in again.stderr


def test_stall_escape_lets_one_smooth_phase_through(tmp_path):
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--max-iterations", "6", "--set", "train.lr=1e-12", "--set", "train.stall.iterations=2",
               "--set", "train.warm_start.when=never")
    assert r.exit_code == 2, r.stderr
    hist = history(tmp_path)
    escapes = [h for h in hist if h.get("escape")]
    assert escapes and not any(h.get("restart") for h in hist)
    assert all("rho_smooth" not in h for h in escapes)  # the guard was bypassed there


def _children(pid: int) -> list[int]:
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                stat = Path(f"/proc/{p}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p))
    return out


@pytest.mark.skipif(not Path("/proc").exists(), reason="needs /proc")
def test_portfolio_stops_the_rest_and_leaves_no_processes(tmp_path):
    """4 attempts on 2 workers: once one satisfies the spec the queued attempts do not train, and
    no worker or manager process outlives the call."""
    import multiprocessing as mp
    before = set(_children(os.getpid()))
    r = invoke("train", ROOT / "specs" / "dubins_10" / "task.toml", "--out", tmp_path, "--json",
               "--restarts", "4", "--workers", "2")
    assert r.exit_code == 0, r.stderr
    attempts = json.loads((tmp_path / "report.json").read_text())["portfolio"]["attempts"]
    assert len(attempts) == 4 and any(a["satisfied"] for a in attempts)
    assert [a.get("skipped", False) for a in attempts[2:]] == [True, True]
    assert not (tmp_path / "attempts" / "3" / "controller.pt").exists()
    assert not mp.active_children()
    assert set(_children(os.getpid())) <= before
