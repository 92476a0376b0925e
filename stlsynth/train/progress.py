"""Live training progress (rich) and the final summary; plain log lines with --quiet."""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress as RichProgress, TextColumn, TimeElapsedColumn

LOG_EVERY = 50


class Progress:
    def __init__(self, quiet: bool = False):
        self.quiet = quiet
        self.console = Console(stderr=True, highlight=False)
        self._bar = None
        self._task = None
        self._t0 = time.monotonic()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False

    def start(self, task, settings, state, engine: str = "") -> None:
        self._t0 = time.monotonic()
        self._max = settings.max_iterations
        head = (f"training {task.path.parent.name} ({settings.algorithm}, K = {task.steps}, "
                f"{len(task.states)} states, lr {settings.lr:g}, seed {settings.seed}"
                + (f", tie mode {settings.ties.tolerance:g}" if settings.ties.tolerance > 0 else "")
                + f"; {engine})")
        for line in task.config.notices:  # old key spellings, settings `faithful` ignored
            print(line, file=sys.stderr)
        if self.quiet:
            print(head, file=sys.stderr)
            return
        self.console.print(escape(head))
        self._bar = RichProgress(
            TextColumn("it {task.completed:>5.0f}/{task.total:.0f}"), BarColumn(bar_width=24),
            TextColumn("rho {task.fields[rho]:>10}"), TextColumn("{task.fields[method]:<9}"),
            TextColumn("w/c/s {task.fields[counts]}"), TimeElapsedColumn(),
            console=self.console, transient=False, refresh_per_second=5)
        self._bar.start()
        self._task = self._bar.add_task("train", total=settings.max_iterations, completed=state.iteration,
                                        rho="-", method="", counts="0/0/0")

    def update(self, record, state) -> None:
        """After each iteration: `record` is its train.history.Record."""
        u = record.updates
        counts = f"{u['waypoint']}/{u['critical']}/{u['smooth']}"
        if self.quiet:
            j = record.iteration
            if j == 1 or j % LOG_EVERY == 0 or record.method == "done":
                print(f"it {j}: min robustness {record.robustness:.6g}, objective {record.method}, "
                      f"updates w/c/s {counts}, {time.monotonic() - self._t0:.1f} s", file=sys.stderr)
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=record.iteration, rho=f"{record.robustness:.5g}",
                             method=record.method, counts=counts)

    def summary(self, s: dict, out) -> None:
        ok = s["satisfied"]
        mark = "[green]satisfied[/green]" if ok else "[red]NOT satisfied[/red]"
        self.console.print(f"{mark}: min robustness {s['robustness']:.6g} over {s['train_samples']} training "
                           f"initial states after {s['iterations']} iterations, {s['runtime_s']:.1f} s "
                           f"(updates: waypoint {s['updates']['waypoint']}, critical {s['updates']['critical']}, "
                           f"smooth {s['updates']['smooth']})")
        o = escape(str(out))
        self.console.print(f"controller: {escape(str(s['controller']))}\nreports:    {o}/report.md, "
                           f"{o}/learning_curve.png, {o}/signals.png")


class PortfolioProgress:
    """One progress row per attempt of `train --restarts`."""

    def __init__(self, restarts: int, max_iterations: int, quiet: bool = False):
        self.quiet, self.restarts = quiet, restarts
        self.console = Console(stderr=True, highlight=False)
        self._bar = None if quiet else RichProgress(
            TextColumn("attempt {task.fields[i]}"), TextColumn("it {task.completed:>5.0f}"),
            BarColumn(bar_width=20), TextColumn("rho {task.fields[rho]:>10}"),
            TextColumn("{task.fields[method]:<9}"), TimeElapsedColumn(),
            console=self.console, refresh_per_second=4)
        self._rows = {}
        self._max = max_iterations

    def __enter__(self):
        if self._bar is not None:
            self._bar.start()
            for i in range(self.restarts):
                self._rows[i] = self._bar.add_task("a", total=self._max, i=i, rho="-", method="waiting")
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False

    def update(self, i: int, record) -> None:
        """After each iteration of attempt i: `record` is its train.history.Record."""
        if self._bar is None:
            if record.iteration % LOG_EVERY == 0 or record.method == "done":
                print(f"attempt {i} it {record.iteration}: min robustness {record.robustness:.6g}, "
                      f"objective {record.method}", file=sys.stderr)
            return
        self._bar.update(self._rows[i], completed=record.iteration, rho=f"{record.robustness:.5g}",
                         method=record.method)
