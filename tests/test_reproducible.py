"""Reproducible mode (`--reproducible`, STLSYNTH_REPRODUCIBLE): portable CPU code paths.

The mode is a property of a process (the pins only hold before torch, numpy and numba load), so
the runs that train in it are `python -m stlsynth.cli` subprocesses; this test process, native,
checks the switch's parsing, the cache slot and the refusal to pretend.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from .cli_util import history, invoke
from stlsynth import reproducible
from stlsynth.errors import StlsynthError
from stlsynth.fast import build
from stlsynth.task import load_task
from stlsynth.train import run as run_mod

ROOT = Path(__file__).resolve().parents[1]
DUBINS10 = ROOT / "specs" / "dubins_10" / "task.toml"
ARGS = ["--set", "train.lr=1e-4", "--json"]  # dubins_10 at lr 1e-4 needs ~20 iterations


def cli(*args, env_extra: dict | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != reproducible.ENV}
    env.update(env_extra or {})
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.run([sys.executable, "-m", "stlsynth.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, env=env)


def without_timing(out: Path) -> list[dict]:
    return [{k: v for k, v in h.items() if k != "elapsed_s"} for h in history(out)]


@pytest.fixture
def restored(monkeypatch):
    """`enable` pins this process's environment and torch's threads: undo both, and let numba
    re-read its (restored) variables."""
    for key in reproducible.pins():
        monkeypatch.setenv(key, "placeholder")  # recorded, so the undo restores the original
        monkeypatch.delenv(key)
    threads = torch.get_num_threads()
    yield
    monkeypatch.undo()
    torch.set_num_threads(threads)
    import numba
    numba.core.config.reload_config()


@pytest.mark.parametrize("flag, env, expected", [
    (None, None, reproducible.DEFAULT), (None, "", reproducible.DEFAULT), (None, "1", True),
    (None, "yes", True), (None, "0", False), (None, "off", False), (True, "0", True), (False, "1", False)])
def test_the_flag_wins_over_the_variable_which_wins_over_the_default(monkeypatch, flag, env, expected):
    if env is None:
        monkeypatch.delenv(reproducible.ENV, raising=False)
    else:
        monkeypatch.setenv(reproducible.ENV, env)
    assert reproducible.requested(flag) is expected


def test_a_bad_variable_is_a_one_line_error(monkeypatch):
    monkeypatch.setenv(reproducible.ENV, "maybe")
    with pytest.raises(StlsynthError, match="STLSYNTH_REPRODUCIBLE must be 1 or 0"):
        reproducible.requested(None)
    r = invoke("train", DUBINS10, "--max-iterations", "1")
    assert r.exit_code == 1 and "STLSYNTH_REPRODUCIBLE must be 1 or 0" in r.stderr


def test_generic_kernels_have_their_own_cache_file():
    src = build.source(load_task(DUBINS10).dynamics())
    native = build.module_key(src, "model", None)
    generic = build.module_key(src, "model", ("generic", ""))
    assert generic.startswith("model_generic_") and native.startswith("model_") and "generic" not in native
    assert generic != native
    assert build.module_key(src, "model", ("generic", "+avx2")) != generic  # the features count too


def test_a_process_already_running_native_code_refuses_reproducible_mode(restored, tmp_path):
    build.load(load_task(DUBINS10).dynamics())  # this process compiles for its CPU
    torch.ones(3).sum()  # and has run torch's kernels
    capability = torch.backends.cpu.get_cpu_capability()
    with pytest.raises(reproducible.NotReproducible, match="numba already compiles for .*OpenBLAS .* already runs") as info:
        reproducible.enable()
    if reproducible._numpy_code() != "baseline":  # a CPU with AVX2 (or AVX-512): numpy took those loops
        assert f"numpy already runs its {reproducible._numpy_code()} loops" in str(info.value)
    assert os.environ.get("NUMBA_CPU_NAME") is None  # refused before it changed anything
    assert torch.backends.cpu.get_cpu_capability() == capability
    r = invoke("train", DUBINS10, "--out", tmp_path / "run", "--reproducible", "--max-iterations", "1")
    assert r.exit_code == 1 and len(r.stderr.strip().splitlines()) == 1
    assert "reproducible mode must be set before native code runs" in r.stderr
    assert not (tmp_path / "run").exists()


def test_reproducible_training_repeats_its_history_resumes_and_says_so(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    r = cli("train", DUBINS10, "--out", a, "--reproducible", "--max-iterations", 6, *ARGS)
    assert r.returncode == 2, r.stderr  # ran, not satisfied yet
    r = cli("train", DUBINS10, "--out", b, "--max-iterations", 3, *ARGS, env_extra={reproducible.ENV: "1"})
    assert r.returncode == 2, r.stderr
    r = cli("train", DUBINS10, "--out", b, "--resume", "--reproducible", "--max-iterations", 6, "--json")
    assert r.returncode == 2, r.stderr
    assert without_timing(a) == without_timing(b) and len(history(a)) == 6
    for out in (a, b):
        report = json.loads((out / "report.json").read_text())
        assert report["reproducible"] is True
        assert report["cpu_code"]["numba"] == "generic (no features)" and report["cpu_code"]["torch"] == "DEFAULT"
        assert report["cpu_code"]["numpy"] == "baseline"
        assert torch.load(out / "controller.pt", weights_only=True)["reproducible"] is True
    # its kernels are in a cache file of their own, beside the native ones, with numba's index
    src = build.source(load_task(DUBINS10).dynamics())
    key = build.module_key(src, "model", ("generic", ""))
    assert (build.cache_dir() / f"{key}.py").read_text() == src
    assert list((build.cache_dir() / "__pycache__").glob(f"{key}.*.nbi"))
    # resuming it natively would change its numbers: refused, nothing lost
    before = (b / "history.jsonl").read_text()
    r = invoke("train", DUBINS10, "--out", b, "--resume", "--max-iterations", 8)
    assert r.exit_code == 1 and "it was trained with --reproducible; resume it with --reproducible" in r.stderr
    assert (b / "history.jsonl").read_text() == before


def test_a_native_run_says_so_and_is_not_resumed_as_reproducible(tmp_path):
    out = tmp_path / "run"
    r = invoke("train", DUBINS10, "--out", out, "--native", "--max-iterations", 1, *ARGS)
    assert r.exit_code == 2, r.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["reproducible"] is False and report["cpu_code"]["numba"] != "generic (no features)"
    assert torch.load(out / "controller.pt", weights_only=True)["reproducible"] is False
    request = run_mod.TrainRequest(task=DUBINS10, out=out, resume=True, reproducible=True)
    with pytest.raises(StlsynthError, match="trained with --native; resume it with --native"):
        run_mod.open_run(request)


@pytest.mark.parametrize("command", [["simulate", DUBINS10], ["verify", "missing.pt"]])
def test_simulate_and_verify_take_the_switch_first(restored, command):
    """Their --reproducible pins the process before anything else (here, native already: refused)."""
    build.load(load_task(DUBINS10).dynamics())
    r = invoke(*command, "--reproducible")
    assert r.exit_code == 1 and "reproducible mode must be set before native code runs" in r.stderr


def test_on_by_default_only_a_process_that_cannot_be_pinned_runs_native_and_says_so(restored, monkeypatch,
                                                                                     tmp_path):
    """With DEFAULT flipped, a library caller that loaded numpy first still trains (natively, with
    a note, recorded as such); asking for the mode explicitly stays an error."""
    build.load(load_task(DUBINS10).dynamics())
    monkeypatch.setattr(reproducible, "DEFAULT", True)
    monkeypatch.delenv(reproducible.ENV, raising=False)
    r = invoke("train", DUBINS10, "--out", tmp_path / "run", "--max-iterations", 1, *ARGS)
    assert r.exit_code == 2 and "note: running native: reproducible mode must be set before" in r.stderr
    assert json.loads((tmp_path / "run" / "report.json").read_text())["reproducible"] is False
    monkeypatch.setenv(reproducible.ENV, "1")
    r = invoke("train", DUBINS10, "--out", tmp_path / "again", "--max-iterations", 1, *ARGS)
    assert r.exit_code == 1 and not (tmp_path / "again").exists()


def test_a_reproducible_sweep_from_an_unpinned_process_is_refused_before_any_run(monkeypatch, tmp_path):
    """Regression: `run_sweep(reproducible=True)` called from a process that is not pinned used
    to start every run and fail each with the refusal; now it is one error up front."""
    from stlsynth.sweep import Setting, run_sweep
    monkeypatch.delenv("NUMBA_CPU_NAME", raising=False)
    assert not reproducible.active()
    with pytest.raises(reproducible.NotReproducible, match="needs this process pinned first"):
        run_sweep(DUBINS10, tmp_path / "grid", [0, 1], [Setting.of([], {})], max_iterations=1,
                  reproducible=True)
    assert not (tmp_path / "grid").exists()


def test_a_reproducible_sweep_trains_each_seed_as_train_does(tmp_path):
    """`sweep --reproducible` on the local pool: its spawned workers inherit the pins, so each run
    is the reproducible run of its seed (same history), and the tables and reports say so."""
    r = cli("sweep", DUBINS10, "--out", tmp_path / "grid", "--seeds", "4,5", "--workers", "2", "--reproducible",
            "--max-iterations", 3, "--set", "train.lr=1e-4", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "grid" / "sweep.json").read_text())["reproducible"] is True
    for seed in (4, 5):
        one = tmp_path / f"one-{seed}"
        r = cli("train", DUBINS10, "--out", one, "--seed", seed, "--reproducible", "--max-iterations", 3, *ARGS)
        assert r.returncode == 2, r.stderr
        run = tmp_path / "grid" / "runs" / "train.lr=1e-4" / f"seed-{seed}"
        assert without_timing(run) == without_timing(one) and len(history(one)) == 3
        report = json.loads((run / "report.json").read_text())
        assert report["reproducible"] is True and report["cpu_code"]["numba"] == "generic (no features)"
