"""`train --restarts R [--workers W]`: R independently seeded attempts in parallel processes.

Attempt i trains with seed + i into DIR/attempts/i (a complete run of its own).  The first
attempt to satisfy the spec stops the others (they checkpoint and exit cleanly); the winner --
the satisfying attempt with the best robustness, else the best attempt -- is copied to DIR/controller.pt and DIR's reports,
and its checkpoint records which attempt won.

With `force`, an earlier portfolio's files are replaced only by what this one produces: attempt
i's folder at its own first checkpoint, the top level once a winner is chosen; leftover
attempts of the earlier run (more restarts, or not run this time) go at the end.

`request.backend == "ray"` runs the attempts as Ray tasks instead (`remote.py`); choosing and
copying the winner is the same for both.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue
import shutil
import time
from dataclasses import replace
from pathlib import Path

from .. import jsonout
from ..atomic import atomic_copy, atomic_text, write_error
from ..errors import Rendered, StlsynthError
from .request import TrainRequest
from .rundir import OUTPUTS, VERIFY_OUTPUTS, prepare_out


def _attempt(i: int, request: TrainRequest, stop, events, queued: bool = False) -> dict:
    """Attempt i in its worker process: `request` is already its own (seed, folder).  `stop` and
    `events` are an Event and a Queue (locally: a manager's; on Ray: `backends.ray.Board`);
    `queued`: it waited for a worker (the first attempts always run, at least one iteration each,
    like a single run; a queued one is skipped once the time limit has passed)."""
    from ..backends import fault_point, single_threaded
    single_threaded()
    fault_point("train", i)
    from .run import Interrupted, train
    seed = request.overrides["train"]["seed"]
    if stop.is_set() or (queued and request.expired()):
        return {"attempt": i, "seed": seed, "skipped": True, "satisfied": False}

    def on_record(record, state):
        events.put((i, record))
        if stop.is_set():
            raise KeyboardInterrupt  # another attempt won: checkpoint and stop

    try:
        s = train(request, on_record=on_record)
    except Interrupted as exc:
        s = exc.summary
    except StlsynthError as exc:
        return {"attempt": i, "seed": seed, "error": str(exc), "satisfied": False}
    if s["satisfied"]:
        stop.set()
    return {"attempt": i, "seed": seed, **{k: s[k] for k in ("robustness", "satisfied", "iterations",
                                                              "runtime_s", "updates", "interrupted", "stop_reason")}}


def train_portfolio(request: TrainRequest, seed: int = 0, on_event=None, on_notice=None) -> dict:
    """`request.restarts` attempts with seeds seed, seed + 1, ... on `request.workers` processes
    (None: min(restarts, CPU cores); on Ray: all at once, as the cluster's cores allow); returns
    the winner's report with a `portfolio` section.  `on_event(i, record)` after each iteration
    of attempt i; `on_notice(line)` when an attempt is lost with its worker (Ray)."""
    from ..backends import check_backend
    check_backend(request.backend, request.address)
    local = request.backend == "local"
    workers = request.workers if request.workers is not None else (
        min(request.restarts, os.cpu_count() or 1) if local else request.restarts)
    if request.restarts < 1 or workers < 1:
        raise StlsynthError("--restarts and --workers must be >= 1")
    prepare_out(request.out, resume=False, force=request.force)
    started = request.started if request.started is not None else time.time()  # one deadline for all
    base = replace(request, task=Path(request.task).resolve(), workers=workers, started=started)
    if not local:
        from .remote import run_attempts
        t0 = time.perf_counter()
        results = run_attempts(base, workers, seed, on_event, on_notice)
        return _finish(base, results, workers, t0)
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:  # shut down on the way out, so no process outlives the call
        return _run_attempts(manager, ctx, base, workers, seed, on_event)


def _run_attempts(manager, ctx, request: TrainRequest, workers: int, seed: int, on_event) -> dict:
    stop, events = manager.Event(), manager.Queue()
    restarts = request.restarts
    t0 = time.perf_counter()
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=min(workers, restarts), mp_context=ctx) as pool:
        futures = [pool.submit(_attempt, i, request.attempt(i, seed + i), stop, events, i >= workers)
                   for i in range(restarts)]
        try:
            while not all(f.done() for f in futures):
                try:
                    i, record = events.get(timeout=0.2)
                    if on_event is not None:
                        on_event(i, record)
                except queue.Empty:
                    pass
        except KeyboardInterrupt:
            stop.set()
            raise
        results = [f.result() for f in futures]
    while True:  # drain
        try:
            i, record = events.get_nowait()
            if on_event is not None:
                on_event(i, record)
        except queue.Empty:
            break
    return _finish(request, results, workers, t0)


def _finish(request: TrainRequest, results: list[dict], workers: int, t0: float) -> dict:
    """The winner's checkpoint and reports at the top of the run folder, from its attempt's folder."""
    restarts, out = request.restarts, request.out
    ran = [r for r in results if "robustness" in r]
    if not ran:
        errors = [r["error"] for r in results if "error" in r]
        raise Rendered(errors[0]) if errors else StlsynthError("no attempt ran")
    ok = [r for r in ran if r["satisfied"]]
    winner = max(ok or ran, key=lambda r: r["robustness"])  # the best satisfying attempt, else the best
    src = out / "attempts" / str(winner["attempt"])
    _mark_winner(src / "controller.pt", out / "controller.pt", winner, restarts, request.backend)
    report = json.loads((src / "report.json").read_text())
    report.update(controller=str(out / "controller.pt"),
                  portfolio={"winner": winner["attempt"], "seed": winner["seed"], "restarts": restarts,
                             "workers": workers, "backend": request.backend,
                             "wall_s": round(time.perf_counter() - t0, 3), "attempts": results})
    atomic_text(out / "report.json", jsonout.dumps(report, indent=2) + "\n")
    for f in OUTPUTS:
        if f not in ("controller.pt", "report.json") and (src / f).exists():
            atomic_copy(src / f, out / f)
    _remove_stale(out, src, {str(r["attempt"]) for r in ran})
    return report


def _remove_stale(out: Path, src: Path, fresh: set[str]) -> None:
    """An earlier run's files that this portfolio did not replace: top-level outputs the winner
    lacks, verification reports, and attempt folders this run did not train."""
    try:
        for f in (*OUTPUTS, *VERIFY_OUTPUTS):
            if not (src / f).exists() or f in VERIFY_OUTPUTS:
                (out / f).unlink(missing_ok=True)
        for d in (out / "attempts").iterdir():
            if d.name in fresh:
                continue
            if d.is_dir() and not d.is_symlink():
                shutil.rmtree(d)
            else:
                d.unlink()
    except OSError as exc:
        raise write_error(out, exc) from None


def _mark_winner(src: Path, dst: Path, winner: dict, restarts: int, backend: str) -> None:
    """The winner's checkpoint at `dst`, recording which attempt it is (seed included) and where it ran."""
    from .checkpoint import load_checkpoint, save_checkpoint
    data = load_checkpoint(src)
    data["portfolio"] = {"winner": int(winner["attempt"]), "attempt": int(winner["attempt"]),
                         "seed": int(winner["seed"]), "restarts": int(restarts), "backend": backend}
    for k in ("format", "version", "stlsynth_version", "torch_version"):
        data.pop(k, None)
    save_checkpoint(dst, data)
