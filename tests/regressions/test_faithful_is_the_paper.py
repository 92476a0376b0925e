"""`--faithful` is the paper's Algorithm 1 whatever the task sets: the beyond-the-paper keys a
task sets are ignored, named in one warning line, and the run equals the paper-only run."""

from __future__ import annotations

from pathlib import Path

from ..cli_util import history, invoke

ROOT = Path(__file__).resolve().parents[2]
PAPER = """\
model = "{root}/models/dubins.toml"
spec = "{root}/specs/dubins/spec.stl"
params = {{ K = 10 }}
[initial]
low = {{ x = 0, y = 0 }}
high = {{ x = 0.05, y = 0.05 }}
[controller]
hidden = [20]
weights = "{root}/specs/dubins_10/theta0.json"
time_input = "raw"
[train]
M = 2
{extra}
[train.waypoints]
coordinates = ["x", "y"]
points = [[0.05, 0.2], [0.2, 0.7], [0.5, 0.85], [0.9, 0.9]]
scale = 1.0
"""
EVERY_EXTENSION = """\
lr = 0.01
gradient_backoff = true
bundle = true
perturbation = 0.01
[train.ties]
tolerance = 100.0
limit = 3
[train.guard]
enabled = true
tolerance = 0.5
[train.stall]
iterations = 1
action = "restart"
"""


def _train(tmp_path: Path, name: str, extra: str, *flags: str):
    task = tmp_path / name / "task.toml"
    task.parent.mkdir()
    task.write_text(PAPER.format(root=ROOT, extra=extra))
    r = invoke("train", task, "--out", task.parent / "run", "--json", "--max-iterations", "6", *flags)
    assert r.exit_code in (0, 2), r.stderr
    return [{k: v for k, v in h.items() if k != "elapsed_s"} for h in history(task.parent / "run")], r.stderr


def test_faithful_ignores_every_beyond_the_paper_key(tmp_path):
    paper, quiet = _train(tmp_path, "paper", "", "--faithful")
    faithful, warned = _train(tmp_path, "extended", EVERY_EXTENSION, "--faithful")
    extended, _ = _train(tmp_path, "extended_on", EVERY_EXTENSION)
    assert faithful == paper
    assert extended != paper  # the keys do change a run that is not faithful
    assert "faithful" not in quiet
    lines = [l for l in warned.splitlines() if "faithful" in l]
    assert len(lines) == 1 and "warning" in lines[0], warned
    for key in ("train.lr", "train.gradient_backoff", "train.bundle", "train.perturbation", "train.ties.tolerance",
                "train.ties.limit", "train.guard.enabled", "train.guard.tolerance", "train.stall.iterations",
                "train.stall.action"):
        assert key in lines[0], lines[0]


def test_faithful_in_the_task_file_is_the_same_as_the_flag(tmp_path):
    flag, _ = _train(tmp_path, "flag", EVERY_EXTENSION, "--faithful")
    in_file, warned = _train(tmp_path, "file", "faithful = true\n" + EVERY_EXTENSION)
    assert in_file == flag and "ignores" in warned
