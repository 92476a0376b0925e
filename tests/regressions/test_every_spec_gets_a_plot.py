"""Every spec gets a plot: `simulate --plot` once refused tasks without a `[plot]` plane, and the
plane showed only axis-aligned boxes, so a pendulum's `abs(theta - pi) < 0.3` goal was drawn
nowhere.  Now the signals over time show every predicate of every spec."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stlsynth.plots.time import MAX_PANELS, prepare
from stlsynth.task import load_task

from ..cli_util import invoke

ROOT = Path(__file__).resolve().parents[2]
TASKS = sorted([*(ROOT / "specs").glob("*/task.toml"), *(ROOT / "specs" / "zoo").glob("*/task.toml")])


@pytest.mark.parametrize("path", TASKS, ids=lambda p: p.parent.name)
def test_every_predicate_has_a_panel(path):
    task = load_task(path)
    states = np.zeros((1, task.steps + 1, len(task.states)))
    sp = prepare(states, task.states, task.spec, [0.0])
    drawn = {v.pid for p in sp.panels for v in p.views}
    assert sp.panels and drawn
    if not sp.hidden:  # every predicate of the evaluated formula is on some panel
        assert drawn == set(range(len(task.compiled_spec().predicates)))
    else:
        assert len(sp.panels) == MAX_PANELS


def test_simulate_plots_a_task_without_a_plane(tmp_path):
    (tmp_path / "spec.stl").write_text("eventually[0, 10] abs(theta - pi) < 0.3\n")
    (tmp_path / "task.toml").write_text(
        f'model = "{ROOT / "models" / "zoo" / "pendulum.toml"}"\nspec = "spec.stl"\n'
        "[initial]\nlow = { theta = 0, omega = 0 }\nhigh = { theta = 0, omega = 0 }\n")
    r = invoke("simulate", tmp_path / "task.toml", "--plot", tmp_path / "p.png")
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "p.png").read_bytes().startswith(b"\x89PNG")
    assert "plot: " in r.stdout
