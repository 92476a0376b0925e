"""The ray backend: jobs are Ray tasks on a cluster (`--address`, else RAY_ADDRESS, else a Ray
instance on this machine started for the call and shut down after it).

Jobs get their inputs and return their outputs through Ray's object store (no shared file
system); a task that dies is not retried by Ray (max_retries=0) but reported as WorkerLost, so
the caller decides -- verify retries its deterministic blocks, training reports the attempt.
A driver in reproducible mode starts its jobs in workers pinned the same way (`worker_env`):
Ray's pooled workers have loaded numpy natively before any job arrives.
"""

from __future__ import annotations

import os

from ..errors import StlsynthError
from . import WorkerLost


class RayExecutor:
    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        self.workers = workers
        self.owned = False  # whether this call started (and so must stop) the Ray instance
        self.slots = 1
        self._remote: dict = {}  # function -> its ray.remote wrapper
        self.env = worker_env()

    def __enter__(self):
        import ray
        if not ray.is_initialized():
            kwargs = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                          configure_logging=True)
            if self.address:
                _reachable(self.address)
            try:
                if self.address:
                    ray.init(address=self.address, **kwargs)
                else:  # a fresh local instance, whatever RAY_ADDRESS said
                    ray.init(address="local", num_cpus=self.workers or os.cpu_count() or 1, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise StlsynthError(f"cannot connect to the Ray cluster at {self.address or 'local'}: "
                                    f"{' '.join(str(exc).split())}") from None
            self.owned = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = max(1, min(cpus, self.workers) if self.workers else cpus)
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self) -> None:
        import ray
        if self.owned and ray.is_initialized():
            ray.shutdown()
            self.owned = False

    def share(self, obj):
        import ray
        return ray.put(obj)  # sent to each node once, however many jobs read it

    def submit(self, fn, *args):
        import ray
        remote = self._remote.get(fn)
        if remote is None:
            options: dict = {"num_cpus": 1, "max_retries": 0}
            if self.env:  # workers of their own, started with these variables set
                options["runtime_env"] = {"env_vars": self.env}
            remote = self._remote[fn] = ray.remote(**options)(fn)
        return remote.remote(*args)

    def wait(self, jobs, timeout: float | None = None) -> list:
        import ray
        if not jobs:
            return []
        done, _ = ray.wait(list(jobs), num_returns=1, timeout=timeout)
        return done

    def result(self, job):
        import ray
        from ray import exceptions as rx
        try:
            return ray.get(job)
        except (rx.WorkerCrashedError, rx.NodeDiedError, rx.ObjectLostError, rx.OwnerDiedError) as exc:
            raise WorkerLost(" ".join(str(exc).split())[:200] or type(exc).__name__) from None
        except rx.RayTaskError as exc:  # the job raised: the same exception as a local run
            inner = getattr(exc, "cause", None)
            if isinstance(inner, BaseException):
                raise inner from None
            raise

    def cancel(self, job) -> None:
        import ray
        try:
            ray.cancel(job, force=True)
        except Exception:  # already finished or gone: nothing to cancel
            pass


def worker_env() -> dict[str, str]:
    """The environment a job's worker must start with: reproducible mode's pins when the driver
    runs in it (they are read as each library loads, so they cannot be set inside a job)."""
    from .. import reproducible
    if not reproducible.active():
        return {}
    return {**reproducible.pins(), reproducible.ENV: "1"}


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    """A `host:port` that nothing answers on fails in seconds (ray.init retries for minutes)."""
    import socket
    if address in ("auto", "local") or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise StlsynthError(f"--address must be HOST:PORT (or ray://HOST:PORT), got `{address}`")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise StlsynthError(f"cannot connect to the Ray cluster at {address}: {exc.strerror or exc} "
                            f"(start one with `ray start --head`)") from None


class _BoardActor:
    """Progress records from the jobs to the driver, and the driver's stop flag to the jobs."""

    def __init__(self):
        self.records, self.stop = [], False

    def post(self, item) -> None:
        self.records.append(item)

    def drain(self) -> list:
        out, self.records = self.records, []
        return out

    def set_stop(self) -> None:
        self.stop = True

    def stopped(self) -> bool:
        return self.stop


class Board:
    """A picklable handle on a _BoardActor, with the Event / Queue calls the local path uses."""

    POLL_S = 0.25  # a job asks for the stop flag at most this often (one round trip each)

    def __init__(self):
        import ray
        self.actor = ray.remote(num_cpus=0)(_BoardActor).remote()
        self._seen, self._last = False, 0.0

    def put(self, item) -> None:
        self.actor.post.remote(item)  # fire and forget: records arrive in order from one job

    def drain(self) -> list:
        import ray
        return ray.get(self.actor.drain.remote())

    def set(self) -> None:
        import ray
        ray.get(self.actor.set_stop.remote())

    def is_set(self) -> bool:
        import time

        import ray
        if not self._seen and time.monotonic() - self._last > self.POLL_S:
            self._last = time.monotonic()
            self._seen = ray.get(self.actor.stopped.remote())
        return self._seen
