"""Plots, checked by what they draw (artists, labels, windows, regions), never by pixels."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from stlsynth.plots import draw_signals, draw_simulation, draw_trajectories, new_figure
from stlsynth.plots.plane import draw_plane
from stlsynth.plots.time import MAX_PANELS, prepare
from stlsynth.plots.views import predicate_windows
from stlsynth.spec import parse_spec
from stlsynth.spec.rewrite import horizon
from stlsynth.task import load_task

ROOT = Path(__file__).resolve().parents[1]
ZOO = sorted((ROOT / "specs" / "zoo").glob("*/task.toml"))


def _task(tmp_path: Path, model: str, spec: str, initial: str, extra: str = "") -> Path:
    (tmp_path / "spec.stl").write_text(spec)
    (tmp_path / "task.toml").write_text(
        f'model = "{ROOT / "models" / model}"\nspec = "spec.stl"\n{extra}\n[initial]\n{initial}\n')
    return tmp_path / "task.toml"


def _rollout(task, seed: int = 0, n: int | None = None):
    from stlsynth.dynamics import build_controller, rollout
    from stlsynth.semantics import critical
    ctrl = build_controller(task.config.controller, len(task.states), len(task.model.actions), task.steps, seed,
                            torch.float64)
    s0 = task.train_states(seed) if n is None else task.sample_initial(n, seed)
    with torch.no_grad():
        states, _ = rollout(task.dynamics(), ctrl, s0, task.steps)
        crit = critical(task.compiled_spec(), states, task.states)
    return states.numpy(), crit


def _gids(ax, gid: str) -> list:
    """The artists with this gid (a prefix when it ends with `:`)."""
    match = (lambda g: g.startswith(gid)) if gid.endswith(":") else (lambda g: g == gid)
    return [a for a in ax.get_children() if match(a.get_gid() or "")]


def _windows(ax) -> set[tuple[int, int]]:
    return {(round(p.get_x() + 0.5), round(p.get_x() + p.get_width() - 0.5)) for p in _gids(ax, "window")}


def _legend(ax) -> list[str]:
    leg = ax.get_legend()
    return [] if leg is None else [t.get_text() for t in leg.get_texts()]


def _close(fig):
    import matplotlib.pyplot as plt
    plt.close(fig)


# ------------------------------------------------------------------------------ windows

@pytest.mark.parametrize("text, want", [
    ("eventually[2, 5] always[1, 3] x >= 0", [(3, 8)]),
    ("always[0, 10] (x >= 0 until[1, 4] y >= 0)", [(0, 13), (1, 14)]),  # left read on [k, k'), k' <= k + b
    ("x >= 0 until[0, 0] y >= 0", [None, (0, 0)]),
    ("always[0, 10] once[2, 3] x >= 0", [(0, 8)]),
    ("always[5, 5] (x >= 0 since[1, 2] y >= 0)", [(4, 5), (3, 4)]),
    ("once[1, 2] x >= 0", [None]),  # at step 0 the window [-2, -1] holds no step
    ("always[0, 4] x >= 0 and eventually[6, 9] (y >= 0 or x <= 1)", [(0, 4), (6, 9), (6, 9)]),
])
def test_predicate_windows_compose_the_interval_offsets(text, want):
    assert predicate_windows(parse_spec(text).formula) == want


@pytest.mark.parametrize("path", ZOO, ids=lambda p: p.parent.name)
def test_future_windows_end_at_the_horizon(path):
    """Without past operators the last step any predicate matters at is the spec's horizon."""
    f = load_task(path).compiled_spec().formula
    ends = [w[1] for w in predicate_windows(f) if w is not None]
    assert max(ends) == horizon(f)


# ---------------------------------------------------------------------- signals over time

def test_pendulum_band_gets_a_panel_of_its_expression(tmp_path):
    path = _task(tmp_path, "zoo/pendulum.toml", "eventually[0, 80] always[0, 40] abs(theta - pi) < 0.3\n",
                 "low = { theta = 0, omega = 0 }\nhigh = { theta = 0.2, omega = 0 }", "steps = 120")
    task = load_task(path)
    states, crit = _rollout(task)
    fig = draw_signals(states, task.states, task.spec, "t", crit.value.numpy(), crit)
    (ax,) = fig.axes  # one signal: the predicate's expression, not theta
    assert ax.get_ylabel() == "abs(theta - pi)"
    thr = _gids(ax, "threshold")
    assert [t.get_ydata()[0] for t in thr] == [0.3] and "abs(theta - pi) < 0.3" in _legend(ax)
    assert _windows(ax) == {(0, 120)}
    strip = _gids(ax, "satisfying")[0]
    assert strip.get_y() == 0.3 and strip.get_height() < 0  # satisfied below the threshold
    assert len(_gids(ax, "trajectory")) + len(_gids(ax, "worst")) == len(states)
    worst = int(np.argmin(crit.value.numpy()))
    (star,) = _gids(ax, "critical")
    t = int(crit.time[worst])
    assert star.get_xdata()[0] == t
    assert star.get_ydata()[0] == pytest.approx(abs(states[worst, t, 0] - math.pi))
    assert f"critical: abs(theta - pi) < 0.3 at k = {t}" in _legend(ax)
    _close(fig)


def test_key_door_thresholds_are_named_and_coloured_by_role():
    task = load_task(ROOT / "specs" / "zoo" / "key_door" / "task.toml")
    states, crit = _rollout(task)
    fig = draw_signals(states, task.states, task.spec, "", crit.value.numpy(), crit)
    ax_x, ax_y = fig.axes
    assert (ax_x.get_ylabel(), ax_y.get_ylabel()) == ("x", "y")
    labels = _legend(ax_x)
    for want in ("x >= 1 (key)", "x <= 2 (key)", "x < 6 (not door)", "x > 7 (not door)", "x >= 8 (goal)",
                 "x < 6 (not wall)"):
        assert want in labels
    colours = {t.get_label(): t.get_color() for t in _gids(ax_x, "threshold")}
    assert colours["x >= 1 (key)"] == "tab:green" and colours["x < 6 (not wall)"] == "tab:red"
    # (not door) until[0, 40] key: the door on [0, 39], the key, goal and wall on [0, 40]
    assert _windows(ax_x) == {(0, 39), (0, 40)}
    assert len(_gids(ax_x, "threshold")) == 8
    _close(fig)


def test_two_signals_compared_get_a_difference_panel():
    spec = parse_spec("always[0, 5] x >= y", signals=["x", "y"])
    states = np.zeros((2, 6, 2))
    states[:, :, 0] = np.arange(6)
    fig = draw_signals(states, ["x", "y"], spec)
    (ax,) = fig.axes
    assert ax.get_ylabel() == "x - y" and _gids(ax, "threshold")[0].get_ydata()[0] == 0.0
    assert _windows(ax) == {(0, 5)}
    _close(fig)


def test_many_signals_are_capped_and_named(tmp_path):
    lines = [f"always[0, 3] x * {i} + y <= {i}" for i in range(1, MAX_PANELS + 4)]
    spec = parse_spec(" and ".join(lines), signals=["x", "y"])
    sp = prepare(np.zeros((1, 4, 2)), ["x", "y"], spec)
    assert len(sp.panels) == MAX_PANELS and len(sp.hidden) == 3
    fig = draw_signals(np.zeros((1, 4, 2)), ["x", "y"], spec)
    assert any("3 more signals not shown" in t.get_text() for t in fig.axes[-1].texts)
    _close(fig)


def test_the_critical_signal_is_shown_even_past_the_cap():
    lines = [f"always[0, 3] x * {i} + y <= {i + 100}" for i in range(1, MAX_PANELS + 4)] + ["always[0, 3] y >= 1"]
    spec = parse_spec(" and ".join(lines), signals=["x", "y"])
    sp = prepare(np.zeros((1, 4, 2)), ["x", "y"], spec)  # y = 0: only `y >= 1` is violated
    assert sp.critical_text == "y >= 1" and "y" in [p.label for p in sp.panels]


def test_past_operators_window_and_draw():
    spec = parse_spec("always[0, 10] (x >= 1 -> once[0, 3] y >= 2)", signals=["x", "y"])
    states = np.random.default_rng(0).normal(size=(3, 11, 2))
    fig = draw_signals(states, ["x", "y"], spec)
    ax_x, ax_y = fig.axes
    assert _windows(ax_x) == {(0, 10)} and _windows(ax_y) == {(0, 10)}
    assert "x < 1" in _legend(ax_x)  # the implication's premise, negated in the normal form
    _close(fig)


# --------------------------------------------------------------------------------- plane

def _plane(task, states, robustness=None, centre=None):
    fig = new_figure(6, 5)
    ax = fig.subplots()
    drawn = draw_plane(ax, states, task.states, task.spec, task.config.plot.x, task.config.plot.y,
                       robustness, centre)
    return fig, ax, drawn


def test_key_door_regions_carry_their_let_names_and_roles():
    task = load_task(ROOT / "specs" / "zoo" / "key_door" / "task.toml")
    states, _ = _rollout(task)
    fig, ax, drawn = _plane(task, states)
    assert sorted(drawn) == [("door", "avoid"), ("goal", "reach"), ("key", "reach"), ("wall", "avoid")]
    assert sorted(a.get_gid() for a in _gids(ax, "region:")) == ["region:door", "region:goal", "region:key",
                                                                  "region:wall"]
    assert set(_legend(ax)) == {"door", "goal", "key", "wall"}
    key = _gids(ax, "region:key")[0]
    assert any(p.contains_point((1.5, 8.5)) for p in key.get_paths())
    assert not any(p.contains_point((5.0, 5.0)) for p in key.get_paths())
    _close(fig)


def test_discs_bands_and_complements(tmp_path):
    spec = ("let obs = (x - 5)^2 + (y - 5)^2 <= 1\n"
            "let lane = abs(y - 2) <= 0.5\n"
            "always[0, 20] not obs and eventually[0, 20] lane and always[0, 20] (x - 2)^2 / 4 + (y - 8)^2 >= 1\n")
    path = _task(tmp_path, "zoo/single_integrator2d.toml", spec, "low = { x = 0, y = 0 }\nhigh = { x = 10, y = 10 }",
                 "[plot]\nx = \"x\"\ny = \"y\"\n")
    task = load_task(path)
    states = np.random.default_rng(1).uniform(0, 10, size=(4, 21, 2))
    fig, ax, drawn = _plane(task, states)
    # the unnamed `outside an ellipse` is drawn as the ellipse, avoided
    assert sorted(drawn) == [("lane", "reach"), ("obs", "avoid"), ("obstacle", "avoid")]
    inside = {g.get_gid(): g for g in _gids(ax, "region:")}
    hit = lambda name, pt: any(p.contains_point(pt) for p in inside[f"region:{name}"].get_paths())
    assert hit("obs", (5, 5)) and not hit("obs", (6.2, 5))
    assert hit("lane", (0.5, 2)) and hit("lane", (9.5, 2.3)) and not hit("lane", (5, 3))
    assert hit("obstacle", (3.8, 8)) and not hit("obstacle", (2, 9.2))
    _close(fig)


def test_regions_reading_other_states_say_where_those_are_held(tmp_path):
    path = _task(tmp_path, "zoo/unicycle.toml", "eventually[0, 10] x + cos(theta) >= 2\n",
                 "low = { x = 0, y = 0, theta = 0.5 }\nhigh = { x = 0, y = 1, theta = 0.5 }",
                 "[plot]\nx = \"x\"\ny = \"y\"\n")
    task = load_task(path)
    states, crit = _rollout(task)
    fig = draw_simulation(task, states, crit.value.numpy(), crit)
    plane = fig.axes[0]
    assert any("theta = 0.5 (the initial set's centre)" in t.replace("\n", " ") for t in _legend(plane))
    assert len(_gids(plane, "region:")) == 1
    assert len(fig.axes) == 2 and fig.axes[1].get_ylabel() == "x + cos(theta)"
    _close(fig)


def test_pendulum_view_reaches_the_goal_band():
    task = load_task(ROOT / "specs" / "zoo" / "pendulum_swingup" / "task.toml")
    states, _ = _rollout(task)
    fig, ax, drawn = _plane(task, states)
    assert drawn == [("goal", "reach")]  # cos(theta) <= -0.9: |theta| >= 2.69, far from where it hangs
    assert ax.get_xlim()[0] < -2.69 or ax.get_xlim()[1] > 2.69
    _close(fig)


def test_old_box_callers_still_draw(tmp_path):
    """plot.plot_trajectories with a bare formula (no let names): boxes by role."""
    from stlsynth.plot import plot_trajectories, regions
    task = load_task(ROOT / "specs" / "dubins_10" / "task.toml")
    states, crit = _rollout(task)
    assert [k for k, _ in regions(task.spec.formula, "x", "y")] == ["goal", "obstacle"]
    fig = draw_trajectories(states, task.states, task.spec.formula, "x", "y", "t", crit.value.numpy())
    assert sorted(a.get_gid() for a in _gids(fig.axes[0], "region:")) == ["region:goal", "region:obstacle"]
    _close(fig)
    plot_trajectories(tmp_path / "p.png", states, task.states, task.spec.formula, "x", "y")
    assert (tmp_path / "p.png").read_bytes().startswith(b"\x89PNG")


# --------------------------------------------------------------------------- titles, CLI

def test_titles_name_the_task_and_the_model(tmp_path):
    path = _task(tmp_path, "zoo/pendulum.toml", "eventually[0, 10] cos(theta) <= -0.9\n",
                 "low = { theta = 0, omega = 0 }\nhigh = { theta = 0, omega = 0 }", 'name = "my swing-up"')
    task = load_task(path)
    states, crit = _rollout(task)
    fig = draw_simulation(task, states, crit.value.numpy(), crit)
    assert fig.get_suptitle().startswith("my swing-up (model pendulum)")
    assert len(fig.axes) == 1  # no [plot]: the signals alone
    _close(fig)
    folder = load_task(ROOT / "specs" / "zoo" / "key_door" / "task.toml")
    states, crit = _rollout(folder)
    fig = draw_simulation(folder, states, crit.value.numpy(), crit)
    assert fig.get_suptitle().startswith("key_door (model single_integrator2d)")
    assert len(fig.axes) == 3  # the plane beside the x and y panels
    _close(fig)


def test_a_long_run_plots_fast():
    """K = 1500, 9 trajectories: the signals and the plane each well under a second of CPU."""
    import io
    import time
    task = load_task(ROOT / "specs" / "dubins_1000" / "task.toml", {"K": 1500})
    rng = np.random.default_rng(0)
    states = np.cumsum(rng.normal(size=(9, 1501, 2)), axis=1)
    rob = rng.normal(size=9)
    fig = draw_simulation(task, states, rob)  # warm up matplotlib's caches
    fig.savefig(io.BytesIO(), format="png")
    _close(fig)
    t0 = time.process_time()
    for _ in range(2):
        fig = draw_simulation(task, states, rob)
        fig.savefig(io.BytesIO(), format="png", dpi=110)
        _close(fig)
    assert (time.process_time() - t0) / 2 < 1.5


@pytest.mark.parametrize("draw", ["signals", "simulation"])
def test_long_legends_stay_beside_their_own_panel(draw):
    """Regression: two_doors' 20-entry legends ran over the next panel's legend."""
    task = load_task(ROOT / "specs" / "zoo" / "two_doors" / "task.toml")
    states, crit = _rollout(task)
    fig = (draw_signals(states, task.states, task.spec, "", crit.value.numpy(), crit) if draw == "signals"
           else draw_simulation(task, states, crit.value.numpy(), crit))
    fig.canvas.draw()
    panels = fig.axes[-2:]  # the x and y panels (after the plane, when there is one)
    assert [ax.get_ylabel() for ax in panels] == ["x", "y"] and len(_legend(panels[1])) > 10
    boxes = [ax.get_legend().get_window_extent() for ax in panels]
    upper, lower = sorted(boxes, key=lambda b: -b.y0)
    assert upper.y0 >= lower.y1, (upper, lower)  # no overlap
    _close(fig)


def test_many_held_states_keep_the_layout(tmp_path):
    """Regression: multi_dubins10's plane legend named all 19 other states on one line, wider
    than the figure: constrained layout collapsed every axes (a UserWarning, an unreadable PNG)."""
    import warnings
    task = load_task(ROOT / "specs" / "multi_dubins10" / "task.toml")
    states, crit = _rollout(task)
    fig = draw_simulation(task, states, crit.value.numpy(), crit)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig.savefig(tmp_path / "sim.png", dpi=60)
    for ax in fig.axes:
        assert ax.get_position().width > 0.05, ax.get_ylabel()
    note = [t for t in _legend(fig.axes[0]) if t.startswith("regions with")]
    assert note and "more" in note[0] and max(len(line) for line in note[0].splitlines()) <= 44
    _close(fig)


@pytest.mark.parametrize("draw", ["signals", "simulation"])
def test_the_caption_fits_inside_the_image(tmp_path, draw):
    """Regression: the signals plot's caption (one 130-character line under the title) was wider
    than the 9-inch figure and cut at both edges; it now wraps to the figure's width."""
    title = "a long user task name " * 4
    path = _task(tmp_path, "zoo/pendulum.toml", "eventually[0, 10] cos(theta) <= -0.9\n",
                 "low = { theta = 0, omega = 0 }\nhigh = { theta = 0, omega = 0 }", f'name = "{title}"')
    task = load_task(path)  # no [plot]: the signals alone, 9 inches wide
    states, crit = _rollout(task)
    fig = (draw_signals(states, task.states, task.spec, title, crit.value.numpy(), crit)
           if draw == "signals" else draw_simulation(task, states, crit.value.numpy(), crit))
    fig.canvas.draw()
    box = fig._suptitle.get_window_extent()
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width, (box, fig.bbox)
    assert "critical" in fig.get_suptitle() and "\n" in fig.get_suptitle()
    _close(fig)
