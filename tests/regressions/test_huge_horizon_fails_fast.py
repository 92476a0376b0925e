"""A horizon, interval bound or rollout length past STLSYNTH_MAX_STEPS, or a rollout batch past
STLSYNTH_MAX_ELEMENTS, is a located one-line error before anything is allocated (it used to run
until killed)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "dubins.toml"


def _task(tmp_path, formula, extra=""):
    (tmp_path / "spec.stl").write_text(f"signal x, y\n{formula}\n")
    task = tmp_path / "task.toml"
    task.write_text(f'model = "{MODEL}"\nspec = "spec.stl"\n{extra}\n[initial]\n'
                    'low = { x = 0, y = 0 }\nhigh = { x = 1, y = 1 }\n[controller]\nhidden = [4]\n')
    return task


def _error(*args) -> str:
    r = invoke(*args)
    assert r.exit_code == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    return r.stderr.strip()


@pytest.mark.parametrize("bound, col", [("1e9", 11), ("1e30", 11), ("10^20", 11), ("2^70", 11),
                                        ("1e200*1e200", 11)])
def test_huge_interval_bounds_are_located_errors(tmp_path, bound, col):
    spec = tmp_path / "s.stl"
    spec.write_text(f"signal x\nalways[0, {bound}] (x < 1)\n")
    err = _error("check", spec)
    assert err.startswith(f"{spec}:2:{col}: error: "), err
    assert "STLSYNTH_MAX_STEPS" in err or "not finite" in err


def test_nested_horizon_past_the_limit(tmp_path):
    spec = tmp_path / "s.stl"
    spec.write_text("signal x\nalways[0, 60000] eventually[0, 60000] (x < 1)\n")
    err = _error("check", spec)
    assert re.match(rf"{re.escape(str(spec))}:2(:1)?: error: the spec's horizon is 120000, more than the "
                    r"limit of 100000 steps \(set STLSYNTH_MAX_STEPS to raise it\)", err), err


def test_simulate_a_huge_horizon_fails_fast(tmp_path):
    task = _task(tmp_path, "always[0, 1e9] (x < 100)")
    t0 = time.monotonic()
    err = _error("simulate", task)
    assert time.monotonic() - t0 < 30
    assert "spec.stl:2:11" in err and "STLSYNTH_MAX_STEPS" in err


def test_param_override_is_checked_too():
    err = _error("monitor", ROOT / "tests" / "data" / "monitor.stl", ROOT / "tests" / "data" / "ok.csv",
                 "--param", "H=1e12")
    assert "STLSYNTH_MAX_STEPS" in err


def test_task_steps_past_the_limit(tmp_path):
    task = _task(tmp_path, "always[0, 5] (x < 100)", "steps = 100000000000000000000000")
    err = _error("simulate", task)
    assert err.startswith(f"{task}:3: error: steps is 100000000000000000000000, more than the limit")


def test_the_limit_can_be_raised_or_lowered(tmp_path, monkeypatch):
    spec = tmp_path / "s.stl"
    spec.write_text("signal x\nalways[0, 200000] (x < 1)\n")
    assert "STLSYNTH_MAX_STEPS" in _error("check", spec)
    monkeypatch.setenv("STLSYNTH_MAX_STEPS", "300000")
    assert invoke("check", spec).exit_code == 0
    monkeypatch.setenv("STLSYNTH_MAX_STEPS", "10")
    small = tmp_path / "small.stl"
    small.write_text("signal x\nalways[0, 20] (x < 1)\n")
    assert "limit of 10 steps" in _error("check", small)
    monkeypatch.setenv("STLSYNTH_MAX_STEPS", "lots")
    assert "STLSYNTH_MAX_STEPS must be a positive integer, got `lots`" in _error("check", small)


def test_rollout_batches_are_sized_before_allocating(tmp_path, monkeypatch):
    task = _task(tmp_path, "always[0, 50] (x < 100)")
    t0 = time.monotonic()
    err = _error("simulate", task, "--samples", "100000000")
    assert time.monotonic() - t0 < 30
    assert re.search(r"the size of the trajectories of --samples \(100000000 x 51 steps x 2\) is "
                     r"10200000000, more than the limit of 100000000 values \(set STLSYNTH_MAX_ELEMENTS",
                     err), err
    assert "fewer --samples" in err
    monkeypatch.setenv("STLSYNTH_MAX_ELEMENTS", "50")
    assert "STLSYNTH_MAX_ELEMENTS" in _error("simulate", task)  # 5 training states x 51 x 2
    assert "STLSYNTH_MAX_ELEMENTS" in _error("train", task, "--out", tmp_path / "run", "--max-iterations", "1")
    monkeypatch.setenv("STLSYNTH_MAX_ELEMENTS", "510")
    assert invoke("simulate", task, "--json").exit_code == 0


def test_integrator_substeps_count_towards_the_steps(tmp_path):
    model = tmp_path / "m.toml"
    model.write_text(MODEL.read_text().replace("substeps = 1", "substeps = 1000000000"))
    task = _task(tmp_path, "always[0, 5] (x < 100)")
    task.write_text(task.read_text().replace(str(MODEL), str(model)))
    err = _error("simulate", task)
    assert err.startswith(f"{model}:"), err
    assert "integration steps (K = 5 x 1000000000 substeps) is 5000000000" in err and "STLSYNTH_MAX_STEPS" in err
