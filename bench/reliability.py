"""Reliability of Algorithm 1 across seeds: several modes on the same tasks, seeds and iteration
cap, in the same run.

    python bench/reliability.py [--tasks dubins_500,dubins_1000,quad_landing] [--seeds 100-107]
        [--modes default,faithful] [--cap 5000] [--workers 2] [--cache warm|cold|both]
        [--backend local|ray] [--address ADDR] [--markdown FILE]
    python bench/reliability.py --quick      # dubins_10, seeds 100-101, cap 20: a smoke test

Modes: default or shipped (the task file as shipped, with its own settings), faithful (`--faithful`: the
paper's algorithm, lr 1e-3), paper (`--faithful` plus the reference code's initial weights and
the paper's hyperparameters, as `bench/train_cases.py --mode faithful`), random (the task's settings
from seeded random weights with the normalized time input), fast (lr 3e-3 with the
guarded smooth phase), the single switches lr3e-3, guard, stall200, or any
`key=value[+key=value]` [train] overrides (e.g. ties.tolerance=0.1+lr=0.002),
with `spec=FILE` for another spec (e.g. spec=bench/reference_specs/multi_dubins10_37pairs.stl+N1=30).
A task is a shipped name (specs/NAME/task.toml) or a path to a task file.

Warm caches (the default): the (task, mode, seed) runs are one `stlsynth sweep` grid
(`stlsynth.sweep.run_sweep`, a setting per task and mode), `--workers` at once on the local
pool of single-threaded workers or on a Ray cluster (`--backend ray`); a run's wall clock is
its sweep row's `wall_s`, the run on its worker (task load, kernel build from the warm cache,
training, reports; the pool's interpreter start and imports, about 3 s, are not in it).
`--cache cold|both` needs a fresh process per run: each run is then `python -m stlsynth.cli
train` in its own process with empty kernel caches, `--workers` at once, each with cores /
workers threads, timed from outside (interpreter start and imports included).
Prints, per task and mode, the per-seed iterations, the success count and the median / 90th
percentile of iterations, iteration time (report.json's runtime_s) and wall-clock.  A run that
hits the cap counts with the cap.  The default seeds 100-107 are report seeds: the shipped
settings were chosen on seeds 0-7 (or fewer).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib as bl  # noqa: E402

MODES = {
    "default": {},
    "shipped": {},                              # the same: the task file as shipped
    "faithful": {"faithful": True},
    "fast": {"lr": 3e-3, "guard": {"enabled": True}},   # faster on Dubins, stalls the hard tasks
    "lr3e-3": {"lr": 3e-3},
    "guard": {"guard": {"enabled": True}},
    "stall200": {"stall": {"iterations": 200}},
}


def mode_overrides(mode: str, task: str) -> dict:
    """Task overrides of a named mode, or of `key=value[+key=value...]`: [train] keys (e.g.
    ties.tolerance=0.1), and `spec=FILE` to train on another spec (path from the current directory)."""
    if mode == "paper":
        over = bl.paper_overrides(task)
        over.setdefault("train", {})["faithful"] = True
        return over
    if mode == "random":  # the task's settings from seeded random weights, normalized time input
        return {"train": {}, "controller": {"weights": "", "time_input": "normalized"}}
    if mode in MODES:
        return {"train": dict(MODES[mode])}
    out: dict = {"train": {}}
    for part in mode.split("+"):
        key, _, value = part.partition("=")
        if not value:
            raise SystemExit(f"unknown mode {mode!r}: use one of paper, {', '.join(MODES)} or key=value")
        if key == "spec":
            out["spec"] = str(Path(value).resolve())
        else:  # a dotted key names a [train.*] table's entry: ties.tolerance=0.1
            *tables, leaf = key.split(".")
            node = out["train"]
            for t in tables:
                node = node.setdefault(t, {})
            node[leaf] = _value(value)
    return out


def _value(text: str):
    """A mode value as TOML would read it: true/false, a number, else the string."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def name_of(task: str) -> str:
    return bl.task_path(task).parent.name


SWEEP_WALL_NOTE = ("iteration s = `runtime_s` of report.json (time inside the training iterations only); "
                   "wall s = the run on its sweep worker (task load, kernel build from the warm cache, "
                   "training, reports; not the worker's interpreter start and imports, about 3 s)")


def show(r: bl.Run, mode: str) -> None:
    print(f"{r.task:14s} {mode:10s} seed {r.seed}: {'ok ' if r.ok else 'DNF'} it {r.it:5d} "
          f"iteration {r.iter_s:8.1f} s wall {r.cache} {r.wall_s:.1f} s rho {r.rho:.4g}", flush=True)


def sweep_runs(tasks: list[str], modes: list[str], seeds: list[int], cap: int, args, out: Path) -> dict:
    """The warm-cache runs as one sweep grid: {(task, mode, seed): [Run]}."""
    from stlsynth.sweep import Setting, run_sweep
    settings, which = [], {}
    for t in tasks:
        for m in modes:
            label = f"{name_of(t)} {m}"
            slug = f"{name_of(t)}/{re.sub(r'[^A-Za-z0-9_.=+-]+', '_', m)}"
            settings.append(Setting(label, slug, mode_overrides(m, t), bl.task_path(t)))
            which[label] = (t, m)
    results: dict = {}

    def on_row(row: dict) -> None:
        t, m = which[row["setting"]]
        if "error" in row:
            raise SystemExit(f"{row['setting']} seed {row['seed']} failed: {row['error']}")
        report = {"satisfied": row["success"], "iterations": row["iterations"], "runtime_s": row["seconds"],
                  "robustness": row["robustness"]}
        run = bl.Run(name_of(t), m, row["seed"], "warm", float(row["wall_s"]), report)
        show(run, m)
        results[(t, m, row["seed"])] = [run]

    common = dict(backend=args.backend, address=args.address, workers=max(1, args.workers), force=True)
    # warm the kernel caches the runs will use: one untimed 1-iteration run per setting
    run_sweep(bl.task_path(tasks[0]), out / "prime", seeds[:1], settings, max_iterations=1, **common)
    run_sweep(bl.task_path(tasks[0]), out, seeds, settings, max_iterations=cap, on_row=on_row, **common)
    return results


def process_runs(jobs: list, cap: int, cache: str, threads: int, workers: int, out: Path) -> dict:
    """Each run `python -m stlsynth.cli train` in its own process, cold (or cold then warm)."""
    caches = bl.Caches(out, threads)

    def one(job):
        t, m, s = job
        runs = bl.run_case(t, s, cap, bl.set_args(mode_overrides(m, t)), caches, cache,
                           out / f"{name_of(t)}_{m}_{s}".replace("/", "_"), m)
        for r in runs:
            show(r, m)
        return job, runs

    try:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            return dict(pool.map(one, jobs))
    finally:
        caches.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default=None, help="default: dubins_500,dubins_1000,quad_landing")
    ap.add_argument("--seeds", default=None, help="e.g. 100-107 or 0,3,5 (default 100-107)")
    ap.add_argument("--modes", default="default,faithful")
    ap.add_argument("--cap", type=int, default=None, help="iteration cap (default 5000)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", choices=["warm", "cold", "both"], default="warm")
    ap.add_argument("--backend", choices=["local", "ray"], default="local", help="warm caches only")
    ap.add_argument("--address", default=None, help="the Ray cluster (--backend ray)")
    ap.add_argument("--paper-iterations", type=int, default=None,
                    help="add a column counting the runs that succeeded below this many iterations")
    ap.add_argument("--markdown", default=None, help="also write the table to this markdown file")
    ap.add_argument("--quick", action="store_true", help="smoke test: dubins_10, seeds 100-101, cap 20")
    args = ap.parse_args()
    if args.quick:
        args.tasks, args.seeds, args.cap = args.tasks or "dubins_10", args.seeds or "100-101", args.cap or 20
    tasks = (args.tasks or "dubins_500,dubins_1000,quad_landing").split(",")
    seeds = bl.parse_seeds(args.seeds or "100-107")
    cap = args.cap or 5000
    modes = args.modes.split(",")
    for m in modes:
        mode_overrides(m, tasks[0])  # refuse an unknown mode before any run
    if args.cache != "warm" and args.backend != "local":
        raise SystemExit("--cache cold|both times fresh local processes: use it with --backend local")
    out = Path(tempfile.mkdtemp(prefix="stlsynth-reliability-"))
    # one worker alone may use both cores (cold runs); sweep workers are single-threaded
    threads = max(1, (os.cpu_count() or 1) // args.workers) if args.cache != "warm" else 1
    caption = [f"Algorithm 1 across seeds {bl.seeds_text(seeds)}"
               + (" (report seeds; the shipped settings were selected on seeds 0-7 or fewer)" if min(seeds) >= 8 else
                  " (WARNING: overlaps seeds 0-7, on which the shipped settings were selected)")
               + f"; cap {cap}; modes {', '.join(modes)}; {args.workers} worker(s) of {threads} thread(s)"
               + (f" on {args.backend}" if args.cache == "warm" else "") + (" (--quick)" if args.quick else ""),
               (SWEEP_WALL_NOTE if args.cache == "warm" else bl.WALL_NOTE + f"; this table: {args.cache} caches.")]
    head = bl.header("bench/reliability.py", caption, threads)
    if args.cache == "warm":
        results = sweep_runs(tasks, modes, seeds, cap, args, out)
    else:
        jobs = [(t, m, s) for t in tasks for m in modes for s in seeds]
        results = process_runs(jobs, cap, args.cache, threads, args.workers, out)
    table = bl.Table(caption, ["task", "mode", "per-seed iterations", "success", "median it", "p90 it",
                               "median iteration s", "p90 iteration s", "iteration s per iteration (median)"]
                     + ([f"succeeded below {args.paper_iterations}"] if args.paper_iterations else [])
                     + [f"{q} wall s {c}" for c in (["cold", "warm"] if args.cache == "both" else [args.cache])
                        for q in ("median", "p90")])
    for t in tasks:
        for m in modes:
            rs = [results[(t, m, s)] for s in seeds]
            last = [runs[-1] for runs in rs]
            its = np.array([r.it for r in last])
            secs = np.array([r.iter_s for r in last])
            cells = [name_of(t), m, " / ".join(r.cell() for r in last), f"{sum(r.ok for r in last)}/{len(last)}",
                     f"{np.median(its):.0f}", f"{np.percentile(its, 90):.0f}", bl.fmt_s(float(np.median(secs))),
                     bl.fmt_s(float(np.percentile(secs, 90))),
                     f"{float(np.median([r.iter_s / max(r.it, 1) for r in last])):.3g}"]
            if args.paper_iterations:
                cells.append(f"{sum(r.ok and r.it < args.paper_iterations for r in last)}/{len(last)}")
            for c in (["cold", "warm"] if args.cache == "both" else [args.cache]):
                w = np.array([x.wall_s for runs in rs for x in runs if x.cache == c])
                cells += [bl.fmt_s(float(np.median(w))), bl.fmt_s(float(np.percentile(w, 90)))]
            table.add(*cells)
    bl.write_markdown(args.markdown, head, [table.show()])
    print(f"runs kept in {out}")


if __name__ == "__main__":
    main()
