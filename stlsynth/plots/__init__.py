"""PNG plots of trajectories and training: signals over time (time.py), the (x, y) plane with
the spec's regions (plane.py), learning curves (curves.py), what both read off the spec
(views.py), and the task-level figures the CLI and reports write (report.py)."""

from .curves import plot_learning_curve
from .figure import _plt, new_figure, save_figure
from .plane import draw_trajectories, plot_trajectories
from .report import draw_simulation, plot_simulation, task_title, write_report_plots
from .time import draw_signals, plot_signals

__all__ = ["_plt", "draw_signals", "draw_simulation", "draw_trajectories", "new_figure",
           "plot_learning_curve", "plot_signals", "plot_simulation", "plot_trajectories",
           "save_figure", "task_title", "write_report_plots"]
