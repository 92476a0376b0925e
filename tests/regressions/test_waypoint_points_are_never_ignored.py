"""Waypoint points a user gives are used, or the run says why not (issue 17).

`--set train.waypoints.points=...` did nothing without `train.waypoints.enabled=true` for a user
who had to read train/objectives.py to find out.  Points now turn waypoints on; points that
cannot be used (no coordinates, the wrong length, switched off by the task file) are a one-line
error, and an explicit `enabled = false` in the task file is a warning."""

from __future__ import annotations

import glob
import json
from pathlib import Path

import pytest

from ..cli_util import history, invoke
from stlsynth.config import load_task_config

ROOT = Path(__file__).resolve().parents[2]
DI = ROOT / "tests" / "data" / "double_integrator"
POINTS = ["--set", "train.waypoints.points=[[3.0, 3.0], [6.5, 6.5]]"]
COORDS = ["--set", "train.waypoints.coordinates=['px', 'py']"]


def _task(tmp_path: Path, extra: str) -> Path:
    task = tmp_path / "task.toml"
    task.write_text(f'model = "{DI}/model.toml"\nspec = "{DI}/spec.stl"\n'
                    "[initial]\nlow = { px = 0, py = 0, vx = 0, vy = 0 }\nhigh = { px = 0, py = 0, vx = 0, vy = 0 }\n"
                    "[controller]\nhidden = [8]\n" + extra)
    return task


def _train(task: Path, out: Path, *flags):
    return invoke("train", task, "--out", out, "--engine", "torch", "--max-iterations", "1", "--quiet", "--json",
                  *flags)


def test_points_given_with_set_turn_waypoints_on(tmp_path):
    r = _train(DI / "task.toml", tmp_path / "on", *POINTS, *COORDS)
    assert r.exit_code in (0, 2), r.stderr
    assert "rho_waypoint" in history(tmp_path / "on")[0]  # the waypoint candidate was computed
    assert json.loads((tmp_path / "on" / "report.json").read_text())["settings"]["waypoints"] is True
    r = _train(DI / "task.toml", tmp_path / "off", "--set", "train.seed=1")
    assert "rho_waypoint" not in history(tmp_path / "off")[0]


@pytest.mark.parametrize("flags,needle", [
    (POINTS, "waypoint points need `coordinates`"),
    (["--set", "train.waypoints.points=[[3.0, 3.0, 1.0]]", *COORDS], "waypoint 1 has 3 values but there are 2 "
                                                                     "coordinates (px, py)"),
    (["--set", "train.waypoints.enabled=true"], "waypoints are enabled but no `points` are given"),
])
def test_points_that_cannot_be_used_are_one_line_errors(tmp_path, flags, needle):
    r = _train(DI / "task.toml", tmp_path / "x", *flags)
    assert r.exit_code == 1 and needle in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2 and "Traceback" not in r.stderr  # the message (+ source line)
    assert not (tmp_path / "x" / "controller.pt").exists()


def test_a_wrong_length_in_the_file_is_located(tmp_path):
    task = _task(tmp_path, '[train.waypoints]\ncoordinates = ["px", "py"]\npoints = [[1.0, 2.0], [3.0]]\n')
    r = _train(task, tmp_path / "x")
    assert r.exit_code == 1
    assert r.stderr.startswith(f"{task}:8: error: `train.waypoints`: waypoint 2 has 1 values"), r.stderr


def test_points_switched_off_by_the_file(tmp_path):
    task = _task(tmp_path, '[train.waypoints]\nenabled = false\ncoordinates = ["px", "py"]\npoints = [[6.5, 6.5]]\n')
    r = _train(task, tmp_path / "warned")
    assert r.exit_code in (0, 2) and "warning: train.waypoints.enabled = false, so its 1 waypoint(s) are not used" \
        in r.stderr
    assert "rho_waypoint" not in history(tmp_path / "warned")[0]
    bare = _task(tmp_path, '[train.waypoints]\nenabled = false\ncoordinates = ["px", "py"]\n')
    r = _train(bare, tmp_path / "cli", *POINTS)
    assert r.exit_code == 1 and "the waypoint points given with --set are not used" in r.stderr
    assert "--set train.waypoints.enabled=true" in r.stderr
    r = _train(bare, tmp_path / "both", *POINTS, "--set", "train.waypoints.enabled=true")
    assert r.exit_code in (0, 2) and "rho_waypoint" in history(tmp_path / "both")[0]


def test_switching_them_off_on_the_command_line_is_quiet(tmp_path):
    r = _train(ROOT / "specs" / "dubins_10" / "task.toml", tmp_path / "ablation",
               "--set", "train.waypoints.enabled=false")
    assert r.exit_code in (0, 2) and "warning" not in r.stderr
    assert "rho_waypoint" not in history(tmp_path / "ablation")[0]


@pytest.mark.parametrize("task", sorted(glob.glob(str(ROOT / "specs" / "*" / "task.toml"))
                                  + glob.glob(str(ROOT / "specs" / "zoo" / "*" / "task.toml"))))
def test_every_shipped_task_uses_exactly_the_waypoints_it_lists(task):
    cfg, _ = load_task_config(task)
    wp = cfg.train.waypoints
    assert cfg.train.uses_waypoints == bool(wp.points) and not cfg.notices
    faithful, _ = load_task_config(task, overrides={"train": {"faithful": True}})
    assert faithful.train.waypoints == wp  # --faithful keeps the task's waypoints
