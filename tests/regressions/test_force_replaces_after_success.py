"""`train --force` keeps an earlier run's files until the new run has written its first
checkpoint, then removes all of them -- verification reports and `attempts/` included -- so a
run that fails early loses nothing and a finished one leaves nothing stale."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ..cli_util import history, invoke
from stlsynth.errors import StlsynthError
from stlsynth.train import run as run_mod
from stlsynth.train.algorithm import Trainer
from stlsynth.train.request import TrainRequest

ROOT = Path(__file__).resolve().parents[2]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
LR = ("--set", "train.lr=1e-4")
STALE = ("verify.json", "verify.md", "robustness_hist.png", "verify_signals.png")


@pytest.fixture
def old_run(tmp_path) -> Path:
    """A finished 3-iteration run, verified, next to an attempts/ folder of an older portfolio."""
    out = tmp_path / "run"
    assert invoke("train", DUBINS10, "--out", out, "--max-iterations", "3", *LR).exit_code == 2
    assert invoke("verify", out / "controller.pt", "--samples", "20").exit_code in (0, 2)
    (out / "attempts" / "0").mkdir(parents=True)
    (out / "attempts" / "0" / "controller.pt").write_bytes(b"old attempt")
    return out


def _snapshot(out: Path) -> dict:
    return {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_a_run_that_fails_early_leaves_the_old_one_intact(old_run, monkeypatch):
    before = _snapshot(old_run)
    assert set(STALE) <= {str(p) for p in before}
    r = invoke("train", DUBINS10, "--out", old_run, "--force", "--engine", "jax")
    assert r.exit_code == 1 and "--engine" in r.stderr
    assert _snapshot(old_run) == before

    def boom(self, state):
        if state.iteration == 1:
            raise StlsynthError("simulated failure in iteration 2")
        return real(self, state)
    real = Trainer.step
    monkeypatch.setattr(Trainer, "step", boom)
    r = invoke("train", DUBINS10, "--out", old_run, "--force", "--max-iterations", "3", *LR)
    assert r.exit_code == 1 and "simulated failure" in r.stderr
    assert _snapshot(old_run) == before  # no partial history either


def test_old_files_stay_until_the_first_checkpoint(old_run):
    before = _snapshot(old_run)
    seen = []

    def on_record(record, state):
        if record.iteration == 1:  # before any checkpoint of the new run
            now = _snapshot(old_run)
            seen.append(now.pop(Path(run_mod.PARTIAL_HISTORY), None) is not None and now == before)
    run_mod.train(TrainRequest(DUBINS10, old_run, overrides={"train": {"lr": 1e-4}}, force=True, max_iterations=2),
                  on_record=on_record)
    assert seen == [True]
    names = {p.name for p in old_run.iterdir()}
    assert not names & {*STALE, "attempts", run_mod.PARTIAL_HISTORY}
    assert set(run_mod.OUTPUTS) <= names
    assert [h["iteration"] for h in history(old_run)] == [1, 2]
    assert json.loads((old_run / "report.json").read_text())["iterations"] == 2


def test_force_over_a_run_with_a_periodic_checkpoint(old_run):
    """The first checkpoint comes mid-run (every iteration here): from then on the folder holds
    only the new run, and its history is the file the run keeps appending to."""
    lines = []

    def on_record(record, state):
        if (old_run / "history.jsonl").exists():
            lines.append(len(history(old_run)))
    run_mod.train(TrainRequest(DUBINS10, old_run, overrides={"train": {"lr": 1e-4}}, force=True, max_iterations=4,
                               checkpoint_every_s=0.0), on_record=on_record)
    assert lines[0] == 3 and lines[1:] == [2, 3, 4]  # the old run's 3 lines until the first checkpoint
    assert not {p.name for p in old_run.iterdir()} & {*STALE, "attempts", run_mod.PARTIAL_HISTORY}
    assert [h["iteration"] for h in history(old_run)] == [1, 2, 3, 4]


def test_without_force_verify_outputs_and_attempts_count_as_a_run(tmp_path):
    out = tmp_path / "run"
    (out / "attempts").mkdir(parents=True)
    r = invoke("train", DUBINS10, "--out", out, "--max-iterations", "1")
    assert r.exit_code == 1 and "--force" in r.stderr and "attempts" in r.stderr
