"""The plots of a task's runs, as the CLI and the reports write them (one call per call site)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .figure import new_figure, save_figure, set_suptitle
from .plane import draw_plane, plot_trajectories
from .time import draw_panels, plot_signals, prepare, signals_caption


def task_name(task) -> str:
    """The task's `name` key, else its folder's name."""
    return getattr(task.config, "name", None) or task.path.parent.name


def task_title(task, what: str = "") -> str:
    """`<task> (model <model>)`, then what the plot shows."""
    head = f"{task_name(task)} (model {task.model.name})"
    return f"{head}: {what}" if what else head


def initial_centre(task) -> dict[str, float]:
    """The centre of the task's initial box, per state (unnamed states are 0)."""
    ini = task.config.initial
    return {s: 0.5 * (float(ini.low.get(s, 0.0)) + float(ini.high.get(s, 0.0))) for s in task.states}


def _np(a):
    return a.detach().cpu().numpy() if hasattr(a, "detach") else np.asarray(a)


def write_report_plots(out: Path, task, states, robustness, what: str) -> None:
    """`trajectories.png` (plane, when the task has [plot]) and `signals.png` (always) in `out`."""
    states, robustness = _np(states), _np(robustness)
    if task.config.plot is not None:
        plot_trajectories(Path(out) / "trajectories.png", states, task.states, task.spec, task.config.plot.x,
                          task.config.plot.y, task_title(task, what), robustness, initial_centre(task))
    plot_signals(Path(out) / "signals.png", states, task.states, task.spec, task_title(task, what), robustness)


def draw_simulation(task, states, robustness, critical=None):
    """One figure: the plane plot (when the task has [plot]) beside the signals over time."""
    states = _np(states)
    sp = prepare(states, task.states, task.spec, _np(robustness), critical)
    n = max(1, len(sp.panels))
    plane = task.config.plot is not None
    fig = new_figure(15.5 if plane else 9.0, max(5.6, 1.0 + 1.9 * n))
    gs = fig.add_gridspec(n, 2 if plane else 1, width_ratios=[1.0, 1.25] if plane else None)
    if plane:
        ax = fig.add_subplot(gs[:, 0])
        draw_plane(ax, states, task.states, task.spec, task.config.plot.x, task.config.plot.y,
                   sp.robustness, initial_centre(task))
        ax.set_title("o start, x end; orange = violates", fontsize=9)
    col = 1 if plane else 0
    axes = [fig.add_subplot(gs[0, col])]
    axes += [fig.add_subplot(gs[i, col], sharex=axes[0]) for i in range(1, n)]
    draw_panels(axes, sp)
    set_suptitle(fig, task_title(task, f"{states.shape[0]} simulated, K = {states.shape[1] - 1}") + "\n"
                 + signals_caption(sp, states.shape[0]))
    return fig


def plot_simulation(path: str | Path, task, states, robustness, critical=None) -> None:
    """`simulate --plot`: works for every task, with or without a [plot] plane."""
    save_figure(draw_simulation(task, states, robustness, critical), path)
