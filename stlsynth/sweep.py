"""`stlsynth sweep`: the grid of (setting, seed) training runs, each one `train` run, on the local
process pool or a Ray cluster (`backends`).

Every run trains in a scratch folder on its worker and sends its files back as bytes (no shared
file system); DIR/runs/<setting>/seed-<S>/ holds them.  DIR/sweep.csv and sweep.json are
rewritten after every finished run, so Ctrl-C (which cancels the rest) keeps what is done.

Plain jobs rather than Ray Tune: the grid is fixed up front and a run stops itself at its
iteration cap or time limit, so Tune's searchers and trial schedulers would have nothing to decide
(early stopping on intermediate scores would bias the success counts), the same code runs on the
local pool without Ray, and Tune took 3.9x the wall clock on a 16-run grid (docs/results.md).
"""

from __future__ import annotations

import copy
import csv
import io
import itertools
import re
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import jsonout, reproducible as reproducible_mode
from .atomic import atomic_bytes, atomic_text, write_error
from .errors import StlsynthError
from .train.request import TrainRequest

# validation: [train] validate's share of held-out initial states satisfied (--validate N; else empty);
# seconds: the trainer's iterations (report.json runtime_s); wall_s: the whole run on its worker (task
# load, kernel build, training, reports); stop: why it stopped (satisfied, max_iterations, time_limit, ...)
COLUMNS = ("setting", "seed", "success", "iterations", "seconds", "robustness", "validation", "error",
           "wall_s", "stop")
TABLES = ("sweep.csv", "sweep.json")


@dataclass(frozen=True)
class Setting:
    """One point of the grid: its label in the tables, its folder name, its task overrides, and
    the task it trains when not the sweep's own (a benchmark over many tasks, bench/zoo.py)."""
    label: str
    slug: str
    overrides: dict
    task: Path | None = None

    @classmethod
    def of(cls, items: list[str], overrides: dict) -> Setting:
        """The setting of `--set` items (already parsed into `overrides`)."""
        label = " ".join(items) if items else "default"
        return cls(label, re.sub(r"[^A-Za-z0-9_.=+-]+", "_", "+".join(items)) or "default", overrides)


def parse_seeds(text: str) -> list[int]:
    """`0-7`, `0,3,5` or `100-103,200` -> the sorted seed list."""
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            out += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
        except ValueError:
            raise StlsynthError(f"--seeds: expected e.g. 0-7 or 0,3,5, got `{text}`") from None
    if not out:
        raise StlsynthError(f"--seeds: no seeds in `{text}`")
    return sorted(set(out))


def grid(sets: list[str] | None) -> list[list[str]]:
    """`["train.lr=1e-3,3e-3", "train.N1=30"]` -> every combination, as `--set KEY=VALUE` items."""
    axes = []
    for item in sets or []:
        key, sep, values = item.partition("=")
        if not sep or not key.strip() or not values.strip():
            raise StlsynthError(f"--set expects KEY=V1,V2,..., got `{item}`")
        axes.append([f"{key.strip()}={v.strip()}" for v in _split(values)])
    combos = [list(c) for c in itertools.product(*axes)] if axes else [[]]
    return [c for i, c in enumerate(combos) if c not in combos[:i]]  # a value given twice runs once


def _split(values: str) -> list[str]:
    """Split on commas outside brackets and quotes, so `{x=1,y=2}` and `[1,2]` stay one value."""
    out, depth, quote, cur = [], 0, None, ""
    for ch in values:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    out.append(cur)
    return [v for v in out if v.strip()]


def merge(base: dict, extra: dict) -> dict:
    """`extra`'s keys over a copy of `base`, nested tables merged."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


# ------------------------------------------------------------------ one run, on a worker

def sweep_run(request: TrainRequest) -> dict:
    """One (setting, seed) run on a worker (its seed in the request's overrides): its row and files."""
    from .backends import fault_point, single_threaded
    from .train.run import Interrupted, train
    from .train.rundir import OUTPUTS
    single_threaded()
    seed = request.overrides["train"]["seed"]
    fault_point("sweep", seed)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="stlsynth-sweep-") as tmp:
        out = Path(tmp) / "run"
        try:  # a time limit counts from this run's start on its worker, not from the sweep's
            s = train(replace(request, out=out, started=time.time()))
        except Interrupted as exc:
            s = exc.summary
        except StlsynthError as exc:
            return {"row": {"seed": seed, "success": False, "error": str(exc)}, "files": {}}
        files = {f: (out / f).read_bytes() for f in OUTPUTS if (out / f).exists()}
    row = {"seed": seed, "success": bool(s["satisfied"]), "iterations": int(s["iterations"]),
           "seconds": round(float(s["runtime_s"]), 3), "robustness": float(s["robustness"]),
           "wall_s": round(time.perf_counter() - t0, 3), "stop": s.get("stop_reason") or ""}
    if s.get("validation_rate") is not None:
        row["validation"] = float(s["validation_rate"])
    return {"row": row, "files": files}


# ------------------------------------------------------------------ the tables

def summarize(rows: list[dict], settings: list[str]) -> list[dict]:
    """Per setting: runs, successes, and the median and p90 of iterations, seconds, robustness (and
    validation) over the runs that trained (a run that hit the cap counts with what it used)."""
    out = []
    for s in settings:
        mine = [r for r in rows if r["setting"] == s]
        ran = [r for r in mine if "iterations" in r]
        entry = {"setting": s, "runs": len(mine), "successes": sum(bool(r["success"]) for r in ran)}
        for col in ("iterations", "seconds", "wall_s", "robustness", "validation"):
            vals = np.array([r[col] for r in ran if col in r], dtype=float)
            entry[f"median_{col}"] = float(np.median(vals)) if len(vals) else None
            entry[f"p90_{col}"] = float(np.percentile(vals, 90)) if len(vals) else None
        out.append(entry)
    return out


def write_tables(out: Path, rows: list[dict], settings: list[str], meta: dict) -> dict:
    """sweep.csv (a row per run) and sweep.json (the rows and the per-setting summary), atomically."""
    rows = sorted(rows, key=lambda r: (settings.index(r["setting"]), r["seed"]))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in COLUMNS})
    atomic_text(out / "sweep.csv", buf.getvalue())
    doc = {**meta, "rows": rows, "summary": summarize(rows, settings)}
    atomic_text(out / "sweep.json", jsonout.dumps(doc, indent=2) + "\n")
    return doc


# ------------------------------------------------------------------ the grid

def run_sweep(task_path: Path, out: Path, seeds: list[int], settings: list[Setting], *, params=None,
              max_iterations=None, time_limit=None, device="cpu", engine="auto", backend="local", address=None, workers=None,
              force=False, reproducible=False, on_row=None, on_notice=None) -> dict:
    """Every (setting, seed) run, at most `workers` at once (default: every core of the machine or
    cluster); the tables are rewritten as runs finish (and on Ctrl-C, which is re-raised).
    `reproducible`: every run in reproducible mode (the caller has pinned this process, whose
    pool workers inherit the pins; Ray workers start with them).
    `on_row(row)` after each run, `on_notice(line)` when a run is lost with its worker."""
    from .backends import check_backend, open_executor
    check_backend(backend, address)
    if reproducible and backend == "local" and not reproducible_mode.active():
        raise reproducible_mode.NotReproducible(
            "a reproducible sweep on local workers needs this process pinned first: call "
            f"stlsynth.reproducible.enable() before anything else, or set {reproducible_mode.ENV}=1")
    labels = [st.label for st in settings]
    if len(set(labels)) < len(labels) or len({st.slug for st in settings}) < len(settings):
        raise StlsynthError("sweep: two settings have the same name (or folder name): make them differ")
    if not force and any((out / f).exists() for f in TABLES):
        raise StlsynthError(f"{out / next(f for f in TABLES if (out / f).exists())} exists; "
                            "pass --force to overwrite it")
    path = Path(task_path).resolve()
    base = TrainRequest(task=path, out=out, params=dict(params or {}), device=device, engine=engine,
                        force=True, max_iterations=max_iterations, time_limit_s=time_limit,
                        reproducible=reproducible)
    jobs = requests(base, seeds, settings)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out, exc) from None
    meta = {"task": str(path), "seeds": seeds, "settings": labels, "backend": backend,
            "max_iterations": max_iterations, "time_limit": time_limit, "reproducible": reproducible}
    with open_executor(backend, address, workers) as ex:
        return _Grid(ex, out, labels, meta, on_row, on_notice).run(jobs)


def requests(base: TrainRequest, seeds: list[int], settings: list[Setting]) -> list[tuple[Setting, TrainRequest]]:
    """Every (setting, seed) run's request: `base` with the setting's task and overrides, the
    texts of its files (a worker needs no shared disk) and the seed.  Every setting's task is
    loaded here, so a bad one fails before any run starts."""
    from .train.remote import task_texts
    jobs = []
    for st in settings:
        task = base.task if st.task is None else Path(st.task).resolve()
        request = replace(base, task=task, overrides=st.overrides,
                          texts=task_texts(task, base.params or None, st.overrides))
        jobs += [(st, replace(request, overrides=merge(st.overrides, {"train": {"seed": s}}))) for s in seeds]
    return jobs


class _Grid:
    """The driver's loop: keep every worker busy, write each finished run's files and the tables."""

    def __init__(self, ex, out: Path, labels: list[str], meta: dict, on_row, on_notice):
        self.ex, self.out, self.labels, self.meta = ex, out, labels, meta
        self.on_row, self.on_notice = on_row, on_notice
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()

    def tables(self, **extra) -> dict:
        return write_tables(self.out, self.rows, self.labels,
                            {**self.meta, **extra, "wall_s": round(time.perf_counter() - self.t0, 3)})

    def run(self, jobs: list) -> dict:
        running: dict = {}  # job -> (its setting, its seed)
        pending = list(jobs)
        doc: dict = {}
        try:
            while pending or running:
                while pending and len(running) < self.ex.slots:
                    setting, request = pending.pop(0)
                    running[self.ex.submit(sweep_run, request)] = (setting, request.overrides["train"]["seed"])
                for job in self.ex.wait(list(running), timeout=0.5):
                    doc = self.finish(job, *running.pop(job))
        except KeyboardInterrupt:
            for job in running:
                self.ex.cancel(job)
            self.tables(interrupted=True)
            raise
        return doc

    def finish(self, job, setting: Setting, seed: int) -> dict:
        from .backends import WorkerLost
        try:
            res = self.ex.result(job)
        except WorkerLost as exc:
            res = {"row": {"seed": seed, "success": False, "error": f"its worker died ({exc})"}, "files": {}}
            if self.on_notice is not None:
                self.on_notice(f"sweep: run {setting.label} seed {seed} lost: its worker died; the others go on")
        row = {"setting": setting.label, **res["row"]}
        folder = self.out / "runs" / setting.slug / f"seed-{seed}"
        for name, data in res["files"].items():
            atomic_bytes(folder / name, data)
        self.rows.append(row)
        doc = self.tables()
        if self.on_row is not None:
            self.on_row(row)
        return doc
