"""The local backend: a pool of spawned processes on this machine."""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from . import WorkerLost


class LocalExecutor:
    name = "local"

    def __init__(self, workers: int | None = None):
        self.slots = max(1, workers or os.cpu_count() or 1)
        self.ctx = mp.get_context("spawn")
        self.pool: ProcessPoolExecutor | None = None

    def __enter__(self):
        self.pool = ProcessPoolExecutor(max_workers=self.slots, mp_context=self.ctx)
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None

    def share(self, obj):
        return obj  # each job gets its own pickled copy

    def submit(self, fn, *args):
        assert self.pool is not None, "submit inside `with`"
        try:
            return self.pool.submit(fn, *args)
        except BrokenProcessPool:  # a worker died earlier (its jobs were reported): a fresh pool
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = ProcessPoolExecutor(max_workers=self.slots, mp_context=self.ctx)
            return self.pool.submit(fn, *args)

    def wait(self, jobs, timeout: float | None = None) -> list:
        done, _ = wait(jobs, timeout=timeout, return_when=FIRST_COMPLETED)
        return [j for j in jobs if j in done]

    def result(self, job):
        try:
            return job.result()
        except BrokenProcessPool as exc:
            raise WorkerLost(f"a worker process died ({exc})") from None

    def cancel(self, job) -> None:
        job.cancel()  # only a job not yet started; running ones stop through their stop flag
