"""The backend options without Ray (refused clearly where they cannot apply), and `sweep` on the
local process pool."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from .cli_util import invoke

ROOT = Path(__file__).resolve().parents[1]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


def test_address_needs_the_ray_backend(tmp_path):
    r = invoke("verify", tmp_path / "missing.pt", "--address", "10.0.0.1:6379")
    assert r.exit_code == 1
    assert r.stderr.strip().splitlines() == [
        "stlsynth: error: --address names a Ray cluster: use it with --backend ray"]


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="Ray is installed")
@pytest.mark.parametrize("command", [["verify", "missing.pt"], ["train", DUBINS10, "--restarts", "2"],
                                     ["sweep", DUBINS10, "--out", "x"]])
def test_ray_backend_without_ray_names_the_extra(tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    r = invoke(*command, "--backend", "ray")
    assert r.exit_code == 1
    assert "--backend ray needs Ray: pip install 'stlsynth[ray]'" in r.stderr
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


def test_ray_backend_for_a_single_run_is_refused(tmp_path):
    r = invoke("train", DUBINS10, "--out", tmp_path / "run", "--backend", "ray")
    assert r.exit_code == 1
    expected = ("--backend ray runs the attempts of --restarts R" if importlib.util.find_spec("ray")
                else "pip install 'stlsynth[ray]'")
    assert expected in r.stderr and not (tmp_path / "run").exists()


def test_core_never_imports_ray():
    import subprocess
    import sys
    code = ("import sys, stlsynth.cli, stlsynth.verify, stlsynth.train.portfolio, stlsynth.train.remote, "
            "stlsynth.backends, stlsynth.backends.local, stlsynth.sweep; "
            "assert 'ray' not in sys.modules, 'ray imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_sweep_grid_and_seeds():
    from stlsynth.sweep import Setting, grid, merge, parse_seeds
    assert parse_seeds("0-2,5,1") == [0, 1, 2, 5]
    assert grid(["train.lr=1e-3,3e-3", "initial.low={x=1,y=2}"]) == [
        ["train.lr=1e-3", "initial.low={x=1,y=2}"], ["train.lr=3e-3", "initial.low={x=1,y=2}"]]
    assert grid(["train.lr=0.1,0.1"]) == [["train.lr=0.1"]]
    assert grid(None) == [[]]
    assert Setting.of([], {}).label == "default" and Setting.of(["a.b=[1, 2]"], {}).slug == "a.b=_1_2_"
    base = {"train": {"validate": 5, "stall": {"iterations": 3}}}
    assert merge(base, {"train": {"stall": {"enabled": True}}}) == {
        "train": {"validate": 5, "stall": {"iterations": 3, "enabled": True}}}
    assert base == {"train": {"validate": 5, "stall": {"iterations": 3}}}  # not changed


@pytest.mark.parametrize("seeds", ["", "a-b", "3-x"])
def test_bad_seeds_are_one_line(tmp_path, seeds):
    r = invoke("sweep", DUBINS10, "--seeds", seeds, "--out", tmp_path)
    assert r.exit_code == 1 and len(r.stderr.strip().splitlines()) == 1 and "--seeds" in r.stderr


def test_sweep_tabulates_every_run(tmp_path):
    r = invoke("sweep", DUBINS10, "--seeds", "5-6", "--set", "train.lr=0.01,1e-12", "--validate", "16",
               "--max-iterations", "3", "--out", tmp_path, "--workers", "2", "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert [(row["setting"], row["seed"]) for row in doc["rows"]] == [
        ("train.lr=0.01", 5), ("train.lr=0.01", 6), ("train.lr=1e-12", 5), ("train.lr=1e-12", 6)]
    assert doc["backend"] == "local" and json.loads(r.stdout) == doc["summary"]
    lines = (tmp_path / "sweep.csv").read_text().splitlines()
    assert lines[0] == "setting,seed,success,iterations,seconds,robustness,validation,error,wall_s,stop" \
        and len(lines) == 5
    assert all(row["wall_s"] >= row["seconds"] for row in doc["rows"])  # the run on its worker, training included
    assert {row["stop"] for row in doc["rows"] if not row["success"]} == {"max_iterations"}
    s = {e["setting"]: e for e in doc["summary"]}
    tiny = [row for row in doc["rows"] if row["setting"] == "train.lr=1e-12"]
    assert s["train.lr=1e-12"]["runs"] == 2 and s["train.lr=1e-12"]["successes"] == 0
    assert s["train.lr=1e-12"]["median_iterations"] == 3  # lr 1e-12 cannot satisfy: runs to the cap
    assert s["train.lr=1e-12"]["median_robustness"] == pytest.approx(
        sum(row["robustness"] for row in tiny) / 2)
    assert all(0 <= row["validation"] <= 1 for row in doc["rows"])  # --validate reached every run
    run = tmp_path / "runs" / "train.lr=0.01" / "seed-5"
    report = json.loads((run / "report.json").read_text())
    assert report["validation_rate"] == doc["rows"][0]["validation"]
    assert json.loads((run / "history.jsonl").read_text().splitlines()[0])["iteration"] >= 0
    assert (run / "controller.pt").exists()
    again = invoke("sweep", DUBINS10, "--seeds", "5", "--out", tmp_path)
    assert again.exit_code == 1 and "--force" in again.stderr


def test_sweep_time_limit_stops_each_run_on_its_own_clock(tmp_path):
    """--time-limit caps every run (from its own start, so the second run of a worker gets the
    whole limit too); a stopped run keeps its files and counts as not satisfied."""
    r = invoke("sweep", DUBINS10, "--seeds", "5-6", "--set", "train.lr=1e-12", "--time-limit", "1.5",
               "--out", tmp_path, "--workers", "1", "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["time_limit"] == 1.5
    assert [(row["success"], row["stop"]) for row in doc["rows"]] == [(False, "time_limit")] * 2
    assert all(row["iterations"] > 1 and row["seconds"] <= 1.5 + 1.0 for row in doc["rows"])
    assert (tmp_path / "runs" / "train.lr=1e-12" / "seed-6" / "controller.pt").exists()
    bad = invoke("sweep", DUBINS10, "--seeds", "5", "--time-limit", "-1", "--out", tmp_path / "b")
    assert bad.exit_code == 1 and "--time-limit must be a positive" in bad.stderr


def test_a_grid_over_several_tasks_trains_each_setting_on_its_own_task(tmp_path):
    """bench/zoo.py's use: one setting per task (Setting.task), every run in one pool."""
    from stlsynth.sweep import Setting, run_sweep
    zoo = ROOT / "specs" / "zoo" / "short_reach_box" / "task.toml"
    settings = [Setting("dubins_10", "dubins_10", {}, DUBINS10), Setting("box", "zoo/box", {"train": {"lr": 0.01}}, zoo)]
    doc = run_sweep(DUBINS10, tmp_path, [3], settings, max_iterations=2, workers=2)
    assert [(r["setting"], r["iterations"]) for r in doc["rows"]] == [("dubins_10", 2), ("box", 2)]
    report = json.loads((tmp_path / "runs" / "zoo" / "box" / "seed-3" / "report.json").read_text())
    assert report["task"].endswith("short_reach_box/task.toml") and report["settings"]["lr"] == 0.01
    assert "dubins" in json.loads((tmp_path / "runs" / "dubins_10" / "seed-3" / "report.json").read_text())["task"]


def test_sweep_refuses_a_bad_setting_before_any_run(tmp_path):
    r = invoke("sweep", DUBINS10, "--seeds", "0", "--set", "train.lr=0.1,abc", "--out", tmp_path)
    assert r.exit_code == 1 and len(r.stderr.strip().splitlines()) <= 3
    assert not (tmp_path / "sweep.csv").exists() and not (tmp_path / "runs").exists()


def _interrupt_after_first_row(monkeypatch):
    """Ctrl-C right after the first finished run's tables are written."""
    import stlsynth.sweep as S
    original, calls = S.write_tables, []

    def once(*args, **kwargs):
        doc = original(*args, **kwargs)
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return doc
    monkeypatch.setattr(S, "write_tables", once)


def test_sweep_ctrl_c_keeps_the_finished_rows(tmp_path, monkeypatch):
    _interrupt_after_first_row(monkeypatch)
    r = invoke("sweep", DUBINS10, "--seeds", "0-3", "--max-iterations", "2", "--out", tmp_path, "--workers", "1")
    assert r.exit_code == 130
    assert "interrupted; the finished runs are in" in r.stderr
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["interrupted"] and len(doc["rows"]) == 1 and doc["backend"] == "local"
    assert len((tmp_path / "sweep.csv").read_text().splitlines()) == 2


# ----------------------------------------------------------------------------- verify's blocks, no Ray

class _ReversedExecutor:
    """Runs each job in this process when asked for it, handing back the newest first (so blocks
    arrive out of order); the first job of block `lose` raises WorkerLost, as a killed worker's."""

    slots = 1

    def __init__(self, lose: int | None = None):
        self.jobs, self.submitted, self.lose, self.lost = {}, 0, lose, []

    def share(self, obj):
        return obj

    def submit(self, fn, *args):
        self.submitted += 1
        self.jobs[self.submitted] = (fn, args)
        return self.submitted

    def wait(self, jobs, timeout=None):
        return [max(jobs)]

    def result(self, job):
        from stlsynth.backends import WorkerLost
        fn, args = self.jobs.pop(job)
        if args[1].start == self.lose and not self.lost:
            self.lost.append(job)
            raise WorkerLost("killed")
        return fn(*args)

    def cancel(self, job):
        self.jobs.pop(job, None)


@pytest.fixture(scope="module")
def noisy_checkpoint(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("noisy")
    r = invoke("train", ROOT / "specs" / "linear2d_noisy" / "task.toml", "--out", out, "--json",
               "--max-iterations", "1", "--set", "initial.low={x=-1.2,y=-1.2}", "--set", "initial.high={x=-0.8,y=-0.8}")
    assert r.exit_code in (0, 2), r.stderr
    return out / "controller.pt"


def test_verify_blocks_folded_out_of_order_are_the_local_run(noisy_checkpoint, monkeypatch):
    """The distributed path without Ray: blocks returned newest first, one lost and rerun; every
    figure, the worst run and the robustness values are the local run's, and the driver never
    holds more than 2 blocks per worker slot."""
    import numpy as np
    import torch

    import stlsynth.backends as B
    import stlsynth.verify as V
    from stlsynth.artifacts import load_trained, make_engine
    monkeypatch.setattr(B, "single_threaded", lambda: None)  # the jobs run in this process
    monkeypatch.setattr(V, "BLOCK_RUNS", 400)
    trained = load_trained(noisy_checkpoint, torch.float64)
    eng = make_engine(trained.task, trained.controller, torch.float64, "cpu")
    args = dict(samples=1900, batch_size=150, seed=4)  # blocks of 300 runs, a short last block and batch
    local = V.verify(trained.task, eng, trained.theta, **args)
    ex, retries = _ReversedExecutor(lose=600), []
    submit, starts, folded, held = ex.submit, set(), [0], []

    def counted(fn, *a):  # blocks submitted and not yet folded: running or waiting for an earlier one
        starts.add(a[1].start)
        held.append(sum(s >= folded[0] for s in starts))
        return submit(fn, *a)
    ex.submit = counted
    far = V.verify(trained.task, eng, trained.theta, executor=ex, source=V.Source(trained.data),
                   progress=lambda done, total: folded.__setitem__(0, done), on_retry=retries.append, **args)
    assert ex.lost and retries == ["verify: block of runs 600..899 lost with its worker (killed); "
                                   "rerunning it (try 2 of 3)"]
    assert max(held) <= 2 and ex.submitted == 8  # 7 blocks, one twice
    assert np.array_equal(local.worst_trajectory, far.worst_trajectory)
    assert np.array_equal(local.robustness, far.robustness)
    timing = {"runtime_s", "simulate_s", "robustness_s"}
    assert {k: v for k, v in local.to_json().items() if k not in timing} == \
        {k: v for k, v in far.to_json().items() if k not in timing}


def test_a_killed_local_sweep_run_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setenv("STLSYNTH_TEST_KILL", f"sweep:5:{marker}")
    r = invoke("sweep", DUBINS10, "--seeds", "5-6", "--max-iterations", "2", "--out", tmp_path / "s",
               "--workers", "1", "--json")
    assert r.exit_code == 0, r.stderr
    assert marker.exists() and "sweep: run default seed 5 lost: its worker died" in r.stderr
    rows = json.loads((tmp_path / "s" / "sweep.json").read_text())["rows"]
    assert "worker died" in rows[0]["error"] and rows[1]["seed"] == 6 and rows[1]["iterations"] == 2
