"""Live training progress (rich) and the final summary; plain log lines with --quiet.

Events beyond a plain update (a stall and what the trainer does about it, a vanished critical
gradient) get a line of their own in either form (events.py).

Without a terminal (a pipe, a log file, a test's CliRunner) there is no live bar either: rich would
draw it only once, when it stops, so a log would show no progress while the run goes on.  The plain
lines are printed (and flushed) as they happen, before the summary they lead to.
"""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress as RichProgress, TaskID, TextColumn, TimeElapsedColumn

from .events import LOG_EVERY, Events
from .reports import checkpoint_line


class Progress:
    def __init__(self, quiet: bool = False):
        self.console = Console(stderr=True, highlight=False)
        self.quiet = quiet or not self.console.is_terminal
        self._bar: RichProgress | None = None
        self._task: TaskID | None = None
        self._t0 = time.monotonic()
        self._events = Events()

    def __enter__(self):
        return self

    def say(self, line: str) -> None:
        """A line of what happens before the first iteration (the warm start)."""
        self._say(line)

    def _say(self, line: str) -> None:
        """An event line: above the live bar, or a plain log line."""
        if self._bar is not None:
            self._bar.console.print(escape(line))
        else:
            print(line, file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False

    def start(self, task, settings, state, engine: str = "") -> None:
        self._t0 = time.monotonic()
        self._max = settings.max_iterations
        self._events = Events(settings.stall.iterations)
        head = (f"training {task.path.parent.name} ({settings.algorithm}, K = {task.steps}, "
                f"{len(task.states)}-D state, lr {settings.lr:g}, seed {settings.seed}"
                + (f", tie mode {settings.ties.tolerance:g}" if settings.ties.tolerance > 0 else "")
                + f"; {engine})")
        for line in task.config.notices:  # old key spellings, settings `faithful` ignored
            print(line, file=sys.stderr)
        if self.quiet:
            print(head, file=sys.stderr, flush=True)
            return
        self.console.print(escape(head))
        self._bar = bar = RichProgress(
            TextColumn("it {task.completed:>5.0f}/{task.total:.0f}"), BarColumn(bar_width=24),
            TextColumn("rho {task.fields[rho]:>10}"), TextColumn("{task.fields[method]:<9}"),
            TextColumn("w/c/s {task.fields[counts]}"), TimeElapsedColumn(),
            console=self.console, transient=False, refresh_per_second=5)
        bar.start()
        self._task = bar.add_task("train", total=settings.max_iterations, completed=state.iteration,
                                        rho="-", method="", counts="0/0/0")

    def update(self, record, state) -> None:
        """After each iteration: `record` is its train.history.Record."""
        u = record.updates
        counts = f"{u['waypoint']}/{u['critical']}/{u['smooth']}"
        if self.quiet:
            j = record.iteration
            if j == 1 or j % LOG_EVERY == 0 or record.method == "done":
                print(f"it {j}: min robustness {record.robustness:.6g}, objective {record.method}, "
                      f"updates w/c/s {counts}, {time.monotonic() - self._t0:.1f} s", file=sys.stderr, flush=True)
        elif self._bar is not None and self._task is not None:
            self._bar.update(self._task, completed=record.iteration, rho=f"{record.robustness:.5g}",
                             method=record.method, counts=counts)
        for line in self._events.lines(record, state.best_robustness):
            self._say(line)

    def summary(self, s: dict, out) -> None:
        ok = s["satisfied"]
        mark = "[green]satisfied[/green]" if ok else "[red]NOT satisfied[/red]"
        self.console.print(f"{mark}: min robustness {s['robustness']:.6g} over {s['train_samples']} training "
                           f"initial states after {s['iterations']} iterations, {s['runtime_s']:.1f} s "
                           f"(updates: waypoint {s['updates']['waypoint']}, critical {s['updates']['critical']}, "
                           f"smooth {s['updates']['smooth']})")
        if "checkpoint" in s:
            self.console.print(escape(checkpoint_line(s)))
        o = escape(str(out))
        self.console.print(f"controller: {escape(str(s['controller']))}\nreports:    {o}/report.md, "
                           f"{o}/learning_curve.png, {o}/signals.png")


class PortfolioProgress:
    """One progress row per attempt of `train --restarts`."""

    def __init__(self, restarts: int, max_iterations: int, quiet: bool = False, stall_iterations: int | None = None):
        self.console = Console(stderr=True, highlight=False)
        self.quiet, self.restarts = quiet or not self.console.is_terminal, restarts
        self._bar = None if self.quiet else RichProgress(
            TextColumn("attempt {task.fields[i]}"), TextColumn("it {task.completed:>5.0f}"),
            BarColumn(bar_width=20), TextColumn("rho {task.fields[rho]:>10}"),
            TextColumn("{task.fields[method]:<9}"), TimeElapsedColumn(),
            console=self.console, refresh_per_second=4)
        self._rows: dict[int, TaskID] = {}
        self._max = max_iterations
        self._events = [Events(stall_iterations) for _ in range(restarts)]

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
        lines = [f"attempt {i}: {line}" for line in self._events[i].lines(record)]
        if record.method == "done":
            lines.append(f"attempt {i}: satisfied at iteration {record.iteration}; the other attempts stop")
        for line in lines:
            if self._bar is not None:
                self._bar.console.print(escape(line))
            else:
                print(line, file=sys.stderr, flush=True)
        if self._bar is None:
            if record.iteration % LOG_EVERY == 0 or record.method == "done":
                print(f"attempt {i} it {record.iteration}: min robustness {record.robustness:.6g}, "
                      f"objective {record.method}", file=sys.stderr, flush=True)
            return
        self._bar.update(self._rows[i], completed=record.iteration, rho=f"{record.robustness:.5g}",
                         method=record.method)

    def summary(self, report: dict, out) -> None:
        pf = report["portfolio"]
        mark = "[green]satisfied[/green]" if report["satisfied"] else "[red]NOT satisfied[/red]"
        self.console.print(f"{mark}: attempt {pf['winner']} (seed {pf['seed']}) of {self.restarts}: min robustness "
                           f"{report['robustness']:.6g} after {report['iterations']} iterations; "
                           f"wall {pf['wall_s']:.1f} s")
        if "checkpoint" in report:
            self.console.print(escape(checkpoint_line(report)))
        self.console.print(f"controller: {escape(str(report['controller']))}\nattempts:   {escape(str(out))}/attempts/")
