"""`train --restarts R --backend ray`: each attempt a Ray task that trains in a scratch folder on
its node and returns its files as bytes, so no file system is shared with the driver.

The task, model and spec go to the workers as texts (the driver reads them once); the first
attempt to satisfy the spec raises the stop flag and the others checkpoint and return.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from ..atomic import atomic_write
from ..errors import StlsynthError
from .run import OUTPUTS

STOP_GRACE_S = 60.0  # after Ctrl-C, how long the attempts get to checkpoint and send their files


def task_texts(task_path: Path, params, overrides) -> dict[str, str]:
    """The task's files as the checkpoint stores them: path -> text."""
    from ..task import load_task
    task = load_task(Path(task_path).resolve(), params, overrides or None)
    return {str(task.path): task.text, str(task.model_path): task.model_text, str(task.spec_path): task.spec_text}


def ray_attempt(i, seed, task_path, texts, params, overrides, device, engine_name, max_iterations, board) -> dict:
    """One attempt on a worker: train into a scratch folder, return the summary and the files."""
    from .portfolio import _attempt
    with tempfile.TemporaryDirectory(prefix="stlsynth-attempt-") as tmp:
        out = Path(tmp) / "run"
        result = _attempt(i, seed, task_path, str(out), params, overrides, device, engine_name,
                          max_iterations, board, board, texts=texts)
        result["files"] = {f: (out / f).read_bytes() for f in OUTPUTS if (out / f).exists()}
    return result


def run_attempts(task_path, out: Path, restarts, workers, params, overrides, device, engine_name,
                 max_iterations, seed, on_event, address, on_notice) -> list[dict]:
    from ..backends import WorkerLost
    from ..backends.ray import Board, RayExecutor
    texts = task_texts(task_path, params, overrides)
    path = str(Path(task_path).resolve())
    with RayExecutor(address, workers) as ex:
        board = Board()
        jobs = {ex.submit(ray_attempt, i, seed + i, path, texts, params, overrides, device, engine_name,
                          max_iterations, board): i for i in range(restarts)}
        results: dict[int, dict] = {}
        try:
            _collect(ex, jobs, results, board, out, seed, on_event, on_notice, WorkerLost)
        except KeyboardInterrupt:
            board.set()  # the running attempts checkpoint; their files still come back
            deadline = time.monotonic() + STOP_GRACE_S
            while jobs and time.monotonic() < deadline:
                try:
                    _collect(ex, jobs, results, board, out, seed, on_event, on_notice, WorkerLost, once=True)
                except KeyboardInterrupt:
                    break
            for job in jobs:
                ex.cancel(job)
            raise
    return [results[i] for i in sorted(results)]


def _collect(ex, jobs, results, board, out, seed, on_event, on_notice, WorkerLost, once=False) -> None:
    while jobs:
        done = ex.wait(list(jobs), timeout=0.2)
        for i, record in board.drain():
            if on_event is not None:
                on_event(i, record)
        for job in done:
            i = jobs.pop(job)
            try:
                r = ex.result(job)
            except WorkerLost as exc:
                r = {"attempt": i, "seed": seed + i, "satisfied": False,
                     "error": f"attempt {i}: its worker died ({exc})"}
                if on_notice is not None:
                    on_notice(f"train: attempt {i} (seed {seed + i}) lost: its worker died; the others go on")
            except StlsynthError as exc:
                r = {"attempt": i, "seed": seed + i, "satisfied": False, "error": str(exc)}
            if r.get("satisfied"):
                board.set()
            files = r.pop("files", {})
            if files:
                folder = out / "attempts" / str(i)
                folder.mkdir(parents=True, exist_ok=True)
                for name, data in files.items():
                    atomic_write(folder / name, lambda tmp, data=data: tmp.write_bytes(data))
            results[i] = r
        if once:
            return
    for i, record in board.drain():
        if on_event is not None:
            on_event(i, record)
