"""Ctrl-C or SIGTERM in the middle of an iteration checkpoints the last *completed* iteration
(weights, moments, counters and the RNG as they were), so `--resume` continues exactly the run
that was not interrupted; Ctrl-C of a `--restarts` portfolio exits 130 like a single run."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
import torch

from ..cli_util import history, invoke
from stlsynth.fast.engine import NumbaEngine
from stlsynth.train.checkpoint import load_checkpoint
from stlsynth.train.engine import TorchEngine

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
ARGS = ("--json", "--set", "train.lr=1e-4", "--max-iterations", "5")


def strip(h):
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in h]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    r = invoke("train", DUBINS10, "--out", out, *ARGS)
    assert r.exit_code == 2, r.stderr
    return strip(history(out)), load_checkpoint(out / "controller.pt")["training"]


def _interrupt_on_call(monkeypatch, n: int, how: str) -> None:
    """Interrupt the n-th gradient job batch (inside an iteration, after it drew random numbers)."""
    calls = {"n": 0}
    for cls in (TorchEngine, NumbaEngine):
        real = cls.vjp_many

        def vjp_many(self, jobs, _real=real):
            calls["n"] += 1
            if calls["n"] == n:
                if how == "sigterm":
                    os.kill(os.getpid(), signal.SIGTERM)
                else:
                    raise KeyboardInterrupt
            return _real(self, jobs)
        monkeypatch.setattr(cls, "vjp_many", vjp_many)


@pytest.mark.parametrize("how,call", [("ctrl-c", 45), ("sigterm", 45), ("ctrl-c", 2), ("ctrl-c", 100)])
def test_interrupted_then_resumed_equals_uninterrupted(straight, tmp_path, monkeypatch, how, call):
    hist, final = straight
    out = tmp_path / "split"
    with monkeypatch.context() as m:
        _interrupt_on_call(m, call, how)
        r = invoke("train", DUBINS10, "--out", out, *ARGS)
    assert r.exit_code == 130 and "--resume" in r.stderr, r.stderr
    done = len(history(out))
    assert done == (call - 1) // 30  # N1 = 30 batches per iteration: the interrupted one is dropped
    t = load_checkpoint(out / "controller.pt")["training"]
    assert t["iteration"] == done
    assert strip(history(out)) == hist[:done]
    r = invoke("train", DUBINS10, "--out", out, "--resume", "--json")
    assert r.exit_code == 2, r.stderr
    assert strip(history(out)) == hist
    b = load_checkpoint(out / "controller.pt")["training"]
    for k in ("theta_current", "adam_m", "adam_v", "best_theta"):
        assert torch.equal(final[k], b[k]), k
    assert final["rng"] == b["rng"] and final["updates"] == b["updates"]


def test_ctrl_c_of_a_portfolio_exits_130(tmp_path, monkeypatch):
    from stlsynth.train import portfolio

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(portfolio, "_run_attempts", interrupted)
    r = invoke("train", DUBINS10, "--out", tmp_path / "pf", "--restarts", "2", "--quiet")
    assert r.exit_code == 130 and "interrupted" in r.stderr and "--resume" in r.stderr, r.stderr


@pytest.mark.parametrize("cmd", ["simulate", "verify"])
def test_ctrl_c_in_other_commands_exits_130(tmp_path, monkeypatch, cmd):
    """Every command answers Ctrl-C alike: one line, exit 130 (not 1, which means bad input)."""
    import stlsynth.semantics as semantics
    import stlsynth.verify as verify

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt
    if cmd == "simulate":
        monkeypatch.setattr(semantics, "critical", interrupt)
        r = invoke("simulate", DUBINS10)
    else:
        out = tmp_path / "run"
        assert invoke("train", DUBINS10, "--out", out, *ARGS).exit_code == 2
        monkeypatch.setattr(verify, "verify", interrupt)
        r = invoke("verify", out / "controller.pt", "--samples", "10")
    assert r.exit_code == 130 and r.stderr.strip().splitlines()[-1] == "stlsynth: interrupted", r.stderr
