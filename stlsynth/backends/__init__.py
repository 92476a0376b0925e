"""Where the embarrassingly parallel parts run: `local` (this machine's processes) or `ray` (a Ray
cluster, the optional extra `pip install 'stlsynth[ray]'`).

An executor runs picklable functions on workers and hands back their results; the callers
(verify's blocks, train's restarts, sweep's runs) keep the order-dependent work on the driver,
so a result never depends on which worker ran what.  Nothing here imports Ray unless the ray
backend is asked for.
"""

from __future__ import annotations

import os

from ..errors import StlsynthError

BACKENDS = ("local", "ray")


class WorkerLost(Exception):
    """A worker died (killed, out of memory, its node gone) before its job finished."""


def check_backend(name: str, address: str | None = None) -> None:
    """Refuse an unknown backend, an address without Ray, and Ray when it is not installed."""
    if name not in BACKENDS:
        raise StlsynthError(f"--backend must be local or ray, got `{name}`")
    if name == "local" and address:
        raise StlsynthError("--address names a Ray cluster: use it with --backend ray")
    if name == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise StlsynthError("--backend ray needs Ray: pip install 'stlsynth[ray]'") from None


def open_executor(name: str, address: str | None = None, workers: int | None = None):
    """A context manager yielding an executor of `name`; everything it started ends with it."""
    check_backend(name, address)
    if name == "ray":
        from .ray import RayExecutor
        return RayExecutor(address, workers)
    from .local import LocalExecutor
    return LocalExecutor(workers)


def distributed(name: str, address: str | None = None, workers: int | None = None):
    """Like open_executor, but None for local: the caller's own in-process loop is the local run."""
    from contextlib import nullcontext
    return nullcontext(None) if name == "local" else open_executor(name, address, workers)


def fault_point(kind: str, index: int) -> None:
    """Tests kill a worker mid-job: STLSYNTH_TEST_KILL=KIND:INDEX:MARKER makes the first job of
    that kind and index (while MARKER does not exist) create MARKER and exit the process hard."""
    spec = os.environ.get("STLSYNTH_TEST_KILL")
    if not spec:
        return
    k, _, rest = spec.partition(":")
    i, _, marker = rest.partition(":")
    if k == kind and i == str(index) and marker and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)


def single_threaded() -> None:
    """One job per core: a worker's torch and numba use one thread each."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    import torch
    torch.set_num_threads(1)
    try:
        import numba
        numba.set_num_threads(1)
    except (ImportError, ValueError):
        pass
