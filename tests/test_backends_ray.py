"""`--backend ray`: verify's blocks, train's restarts and sweep's runs as Ray tasks.

Results are those of the local run (verify: every figure of verify.json); a worker killed
mid-job is reported in one line and its deterministic block rerun; no Ray process outlives
the call.  Skipped where Ray is not installed (`pip install 'stlsynth[ray]'`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from .cli_util import invoke  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"runtime_s", "simulate_s", "robustness_s"}


def ray_processes() -> list[int]:
    """Ray's own processes (raylet, gcs_server, workers) still alive on this machine."""
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if b"raylet" in cmd or b"gcs_server" in cmd or b"default_worker.py" in cmd:
            out.append(int(pid))
    return out


@pytest.fixture(autouse=True)
def no_leftover_ray(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    before = set(ray_processes())
    yield
    assert not ray.is_initialized()
    import time
    for _ in range(50):  # processes exit a moment after ray.shutdown returns
        left = set(ray_processes()) - before
        if not left:
            break
        time.sleep(0.2)
    assert not left, f"Ray processes left running: {sorted(left)}"


@pytest.fixture(scope="module")
def noisy(tmp_path_factory) -> Path:
    """A checkpoint of a noisy task from a box of initial states: the initial-state stream and
    both noise streams are exercised."""
    out = tmp_path_factory.mktemp("noisy")
    r = invoke("train", ROOT / "specs" / "linear2d_noisy" / "task.toml", "--out", out, "--json",
               "--max-iterations", "2", "--set", "initial.low={x=-1.2,y=-1.2}",
               "--set", "initial.high={x=-0.8,y=-0.8}")
    assert r.exit_code in (0, 2), r.stderr
    return out / "controller.pt"


def _verify(ckpt: Path, out: Path, *extra) -> dict:
    r = invoke("verify", ckpt, "--samples", "3000", "--batch-size", "250", "--seed", "5",
               "--out", out, "--json", *extra)
    assert r.exit_code == 2, r.stderr  # an untrained controller: the guarantee does not hold
    return json.loads((out / "verify.json").read_text())


def test_verify_on_ray_is_the_local_run(noisy, tmp_path, monkeypatch):
    """Every figure of verify.json, and the worst run's trajectory and the robustness values
    behind the plots, as in the local run."""
    import numpy as np
    import torch

    import stlsynth.verify as V
    from stlsynth.artifacts import load_trained, make_engine
    from stlsynth.backends import open_executor
    monkeypatch.setattr(V, "BLOCK_RUNS", 500)  # 6 blocks of 2 batches, folded out of order
    local = _verify(noisy, tmp_path / "local")
    remote = _verify(noisy, tmp_path / "ray", "--backend", "ray")
    assert {k: v for k, v in remote.items() if k not in TIMING} == \
        {k: v for k, v in local.items() if k not in TIMING}
    assert local["noise"] is True and local["worst_index"] > 0
    trained = load_trained(noisy, torch.float64)
    eng = make_engine(trained.task, trained.controller, torch.float64, "cpu")
    args = dict(samples=1300, batch_size=200, seed=3)  # a last block and a last batch of other sizes
    mine = V.verify(trained.task, eng, trained.theta, **args)
    with open_executor("ray", workers=2) as ex:
        theirs = V.verify(trained.task, eng, trained.theta, executor=ex, source=V.Source(trained.data), **args)
    assert np.array_equal(mine.worst_trajectory, theirs.worst_trajectory)
    assert np.array_equal(mine.robustness, theirs.robustness) and len(mine.robustness) == 1300
    assert {k: v for k, v in mine.to_json().items() if k not in TIMING} == \
        {k: v for k, v in theirs.to_json().items() if k not in TIMING}


def test_a_killed_worker_reruns_its_block(noisy, tmp_path, monkeypatch):
    import stlsynth.verify as V
    monkeypatch.setattr(V, "BLOCK_RUNS", 500)
    marker = tmp_path / "killed"
    local = _verify(noisy, tmp_path / "local")
    monkeypatch.setenv("STLSYNTH_TEST_KILL", f"verify:1000:{marker}")
    r = invoke("verify", noisy, "--samples", "3000", "--batch-size", "250", "--seed", "5",
               "--out", tmp_path / "ray", "--backend", "ray")
    assert r.exit_code == 2, r.stderr
    assert marker.exists()  # the worker did die
    assert "block of runs 1000..1499 lost with its worker" in r.stderr
    remote = json.loads((tmp_path / "ray" / "verify.json").read_text())
    assert {k: v for k, v in remote.items() if k not in TIMING} == \
        {k: v for k, v in local.items() if k not in TIMING}


def test_an_unreachable_address_is_one_line(noisy, tmp_path):
    r = invoke("verify", noisy, "--samples", "100", "--out", tmp_path, "--backend", "ray",
               "--address", "127.0.0.1:1")
    assert r.exit_code == 1
    assert "cannot connect to the Ray cluster at 127.0.0.1:1" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- train --restarts

DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"


def test_restarts_on_ray_bring_the_files_back(tmp_path):
    from stlsynth.train.checkpoint import load_checkpoint
    r = invoke("train", DUBINS10, "--out", tmp_path / "ray", "--json", "--restarts", "2", "--seed", "5",
               "--backend", "ray")
    assert r.exit_code == 0, r.stderr
    s = json.loads(r.stdout)
    data = load_checkpoint(tmp_path / "ray" / "controller.pt")
    assert data["portfolio"]["backend"] == "ray"
    assert data["portfolio"]["attempt"] == s["attempt"] and data["portfolio"]["seed"] == s["seed"] == 5 + s["attempt"]
    folder = tmp_path / "ray" / "attempts" / str(s["attempt"])
    assert (folder / "history.jsonl").exists() and (folder / "report.json").exists()
    report = json.loads((tmp_path / "ray" / "report.json").read_text())
    assert report["portfolio"]["backend"] == "ray" and len(report["portfolio"]["attempts"]) == 2
    # the attempt is the same training as a local run with its seed
    one = invoke("train", DUBINS10, "--out", tmp_path / "one", "--json", "--seed", str(s["seed"]))
    assert one.exit_code == 0, one.stderr
    assert torch_equal(load_checkpoint(tmp_path / "one" / "controller.pt")["theta"], data["theta"])


def test_the_first_satisfying_attempt_stops_the_others(tmp_path):
    """With --workers 1 the attempts run one after another: attempt 0 satisfies, so attempt 1 skips itself."""
    r = invoke("train", DUBINS10, "--out", tmp_path / "ray", "--json", "--restarts", "2", "--seed", "5",
               "--backend", "ray", "--workers", "1")
    assert r.exit_code == 0, r.stderr
    attempts = json.loads((tmp_path / "ray" / "report.json").read_text())["portfolio"]["attempts"]
    assert attempts[0]["satisfied"] and attempts[1] == {"attempt": 1, "seed": 6, "skipped": True, "satisfied": False}
    assert not (tmp_path / "ray" / "attempts" / "1").exists()


def test_ctrl_c_during_restarts_keeps_the_attempts(tmp_path, monkeypatch):
    """Ctrl-C on the driver once progress arrives: the attempts checkpoint and send their files
    back, the call exits 130, and Ray is shut down (the fixture checks)."""
    import stlsynth.train.remote as R
    original, seen = R._Collector.events, []

    def events(self):
        got = []
        self.on_event = lambda i, record: got.append(i)
        original(self)
        if got and not seen:  # the first progress record: training has started
            seen.append(1)
            raise KeyboardInterrupt
    monkeypatch.setattr(R._Collector, "events", events)
    r = invoke("train", DUBINS10, "--out", tmp_path / "ray", "--restarts", "2", "--seed", "5",
               "--backend", "ray", "--quiet")
    assert r.exit_code == 130, r.stderr
    assert "interrupted; each attempt's checkpoint is in" in r.stderr
    assert any((tmp_path / "ray" / "attempts" / str(i) / "controller.pt").exists() for i in (0, 1))


def torch_equal(a, b) -> bool:
    import torch
    return bool(torch.equal(a, b))


def test_a_killed_attempt_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setenv("STLSYNTH_TEST_KILL", f"train:0:{marker}")
    r = invoke("train", DUBINS10, "--out", tmp_path / "ray", "--restarts", "2", "--seed", "5",
               "--backend", "ray", "--quiet")
    assert marker.exists()
    assert "attempt 0 (seed 5) lost: its worker died" in r.stderr
    assert r.exit_code in (0, 2), r.stderr
    attempts = json.loads((tmp_path / "ray" / "report.json").read_text())["portfolio"]["attempts"]
    assert "worker died" in attempts[0]["error"] and attempts[1]["seed"] == 6 and "robustness" in attempts[1]


# ----------------------------------------------------------------------------- sweep

def test_sweep_ctrl_c_keeps_the_finished_rows(tmp_path, monkeypatch):
    from .test_backends import _interrupt_after_first_row
    _interrupt_after_first_row(monkeypatch)
    r = invoke("sweep", DUBINS10, "--seeds", "0-3", "--max-iterations", "2", "--out", tmp_path,
               "--workers", "1", "--backend", "ray")
    assert r.exit_code == 130
    assert "interrupted; the finished runs are in" in r.stderr
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["interrupted"] and len(doc["rows"]) == 1 and doc["backend"] == "ray"


def test_sweep_on_ray_matches_local(tmp_path):
    """Each run of a sweep on Ray is the `train` run of its seed and setting: same row, same history."""
    b = invoke("sweep", DUBINS10, "--seeds", "5-6", "--set", "train.lr=0.01", "--max-iterations", "3",
               "--out", tmp_path / "ray", "--backend", "ray")
    assert b.exit_code == 0, b.stderr
    rows = json.loads((tmp_path / "ray" / "sweep.json").read_text())["rows"]
    assert [r["seed"] for r in rows] == [5, 6]

    def strip(path):
        return [{k: v for k, v in json.loads(line).items() if not k.endswith("_s")}
                for line in path.read_text().splitlines()]
    for row in rows:
        one = invoke("train", DUBINS10, "--out", tmp_path / str(row["seed"]), "--json", "--seed", row["seed"],
                     "--set", "train.lr=0.01", "--max-iterations", "3")
        s = json.loads(one.stdout)
        assert (row["success"], row["iterations"], row["robustness"]) == (s["satisfied"], s["iterations"],
                                                                          s["robustness"])
        run = tmp_path / "ray" / "runs" / "train.lr=0.01" / f"seed-{row['seed']}"
        assert strip(run / "history.jsonl") == strip(tmp_path / str(row["seed"]) / "history.jsonl")


def test_a_killed_sweep_run_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setenv("STLSYNTH_TEST_KILL", f"sweep:5:{marker}")
    r = invoke("sweep", DUBINS10, "--seeds", "5-6", "--max-iterations", "2", "--out", tmp_path / "s",
               "--backend", "ray", "--json")
    assert r.exit_code == 0, r.stderr
    assert marker.exists() and "sweep: run default seed 5 lost: its worker died" in r.stderr
    rows = json.loads((tmp_path / "s" / "sweep.json").read_text())["rows"]
    assert "worker died" in rows[0]["error"] and rows[1]["seed"] == 6 and rows[1]["iterations"] == 2



@pytest.fixture
def cluster():
    """A Ray cluster started before the call, as a user's is (`ray start --head`), with none of
    reproducible mode's variables in its workers' environment; stopped afterwards."""
    import shutil
    import socket
    import subprocess
    import sys
    import tempfile
    from stlsynth import reproducible
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ray_cli = shutil.which("ray", path=str(Path(sys.executable).parent)) or "ray"
    env = {k: v for k, v in os.environ.items() if k not in reproducible.pins() and k != reproducible.ENV}
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # Ray's socket paths must stay below 108 bytes
    r = subprocess.run([ray_cli, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                        "--disable-usage-stats", f"--temp-dir={temp}"], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


def test_reproducible_restarts_on_a_cluster_run_in_pinned_workers(cluster, tmp_path):
    """--reproducible with --backend ray on a running cluster: its workers started without the
    pins (and load numpy before any job), so each attempt runs in a worker started with them
    (runtime_env); it trains as the local reproducible run of its seed, on the same code paths."""
    from .test_reproducible import ARGS, cli, without_timing
    r = cli("train", DUBINS10, "--out", tmp_path / "ray", "--restarts", "2", "--seed", "5", "--backend", "ray",
            "--address", cluster, "--reproducible", "--max-iterations", "3", *ARGS)
    assert r.returncode == 2, r.stderr[-2000:]  # trained, not satisfied yet (lr 1e-4)
    attempts = json.loads((tmp_path / "ray" / "report.json").read_text())["portfolio"]["attempts"]
    assert [a.get("error") for a in attempts] == [None, None]
    one = cli("train", DUBINS10, "--out", tmp_path / "one", "--seed", "6", "--reproducible", "--max-iterations", "3",
              *ARGS)
    assert one.returncode == 2, one.stderr[-2000:]
    folder = tmp_path / "ray" / "attempts" / "1"
    report = json.loads((folder / "report.json").read_text())
    assert report["reproducible"] is True and report["cpu_code"]["numba"] == "generic (no features)"
    assert report["cpu_code"]["torch"] == "DEFAULT"
    assert without_timing(folder) == without_timing(tmp_path / "one")
