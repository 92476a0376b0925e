"""`train --restarts R --backend ray`: each attempt a Ray task that trains in a scratch folder on
its node and returns its files as bytes, so no file system is shared with the driver.

The task, model and spec go to the workers as texts (the driver reads them once, in the
request); the first attempt to satisfy the spec raises the stop flag on a `Board` and the others
checkpoint and return.  Ray itself is imported only by `backends.ray`.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

from ..atomic import atomic_bytes
from ..errors import StlsynthError
from .request import TrainRequest
from .rundir import OUTPUTS, VERIFY_OUTPUTS

STOP_GRACE_S = 60.0  # after Ctrl-C, how long the attempts get to checkpoint and send their files


def task_texts(task_path: Path, params: dict | None, overrides: dict | None) -> dict[str, str]:
    """The task's files as a checkpoint stores them (path -> text); loading validates them."""
    from ..task import load_task
    task = load_task(Path(task_path).resolve(), params or None, overrides or None)
    return {str(task.path): task.text, str(task.model_path): task.model_text, str(task.spec_path): task.spec_text}


def ray_attempt(i: int, request: TrainRequest, board) -> dict:
    """One attempt on a worker: `request` (its own seed, texts) trained into a scratch folder;
    returns the attempt's summary and its files."""
    from .portfolio import _attempt
    with tempfile.TemporaryDirectory(prefix="stlsynth-attempt-") as tmp:
        out = Path(tmp) / "run"
        result = _attempt(i, replace(request, out=out), board, board)
        result["files"] = {f: (out / f).read_bytes() for f in OUTPUTS if (out / f).exists()}
    return result


def run_attempts(request: TrainRequest, workers: int, seed: int, on_event, on_notice) -> list[dict]:
    """Attempt i (seed + i) of `request` as a Ray task, at most `workers` (and the cluster's cores)
    at once; its files land in out/attempts/i as it ends."""
    from ..backends.ray import Board, RayExecutor
    texts = task_texts(request.task, request.params, request.overrides)
    with RayExecutor(request.address, workers) as ex:
        board = Board()
        pending = [(i, replace(request.attempt(i, seed + i), texts=texts)) for i in range(request.restarts)]
        results: dict[int, dict] = {}
        collect = _Collector(ex, pending, results, board, request.out, seed, on_event, on_notice)
        try:
            collect()
        except KeyboardInterrupt:
            board.set()  # the running attempts checkpoint; their files still come back
            pending.clear()
            deadline = time.monotonic() + STOP_GRACE_S
            while collect.jobs and time.monotonic() < deadline:
                try:
                    collect(once=True)
                except KeyboardInterrupt:
                    break
            for job in collect.jobs:
                ex.cancel(job)
            raise
    return [results[i] for i in sorted(results)]


class _Collector:
    """The driver's side: attempts submitted as slots free up (one that starts after a winner skips
    itself), progress records to `on_event`, finished attempts' files to disk."""

    def __init__(self, ex, pending: list, results: dict, board, out: Path, seed: int, on_event, on_notice):
        self.ex, self.pending, self.results, self.board = ex, pending, results, board
        self.out, self.seed, self.on_event, self.on_notice = out, seed, on_event, on_notice
        self.jobs: dict = {}  # running job -> its attempt

    def __call__(self, once: bool = False) -> None:
        while self.jobs or self.pending:
            while self.pending and len(self.jobs) < self.ex.slots:
                i, request = self.pending.pop(0)
                self.jobs[self.ex.submit(ray_attempt, i, request, self.board)] = i
            done = self.ex.wait(list(self.jobs), timeout=0.2)
            self.events()
            for job in done:
                self.finish(self.jobs.pop(job), job)
            if once:
                return
        self.events()

    def events(self) -> None:
        for i, record in self.board.drain():
            if self.on_event is not None:
                self.on_event(i, record)

    def finish(self, i: int, job) -> None:
        from ..backends import WorkerLost
        seed = self.seed + i
        try:
            r = self.ex.result(job)
        except WorkerLost as exc:
            r = {"attempt": i, "seed": seed, "satisfied": False, "error": f"attempt {i}: its worker died ({exc})"}
            if self.on_notice is not None:
                self.on_notice(f"train: attempt {i} (seed {seed}) lost: its worker died; the others go on")
        except StlsynthError as exc:
            r = {"attempt": i, "seed": seed, "satisfied": False, "error": str(exc)}
        if r.get("satisfied"):
            self.board.set()
        files = r.pop("files", {})
        if files:  # an earlier run's files in the folder go, as a local attempt replaces them
            folder = self.out / "attempts" / str(i)
            for name in (*OUTPUTS, *VERIFY_OUTPUTS):
                if name not in files:
                    (folder / name).unlink(missing_ok=True)
            for name, data in files.items():
                atomic_bytes(folder / name, data)
        self.results[i] = r

