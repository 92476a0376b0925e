"""Reliability of Algorithm 1 across seeds: default settings vs the paper-faithful mode (and
optional ablations), on the same tasks, seeds and iteration cap, in the same run.

    python bench/reliability.py [--tasks dubins_500,dubins_1000,quad_landing] [--seeds 8]
        [--modes default,faithful] [--cap 5000] [--workers 2]

Modes: default (stlsynth's defaults), faithful (--faithful: the paper's algorithm, lr 1e-3),
fast (lr 3e-3 with the guarded smooth phase), and the single switches lr3e-3, guard, ownmoments,
stall200, acceptall, guard+all, or any `key=value[+key=value]` [train] overrides
(e.g. tie_tolerance=0.1+lr=0.002), with `spec=FILE` for another spec (e.g.
spec=bench/reference_specs/multi_dubins10_37pairs.stl+N1=30).  A task is a shipped name
(specs/NAME/task.toml) or a path to a task file.  Prints, per task and
mode, the success count and the median / 90th percentile of iterations and seconds (over all
runs; a run that hits the cap counts with the cap). `--workers`
runs that many at once, each with cores / workers threads (so --workers 1 lets a run use both).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MODES = {
    "default": {},
    "faithful": {"faithful": True},
    "fast": {"lr": 3e-3, "smooth_guard": True},   # faster on Dubins, stalls the hard tasks
    "lr3e-3": {"lr": 3e-3},
    "guard": {"smooth_guard": True},
    "ownmoments": {"smooth_moments": "own"},
    "stall200": {"stall_iterations": 200},
    "acceptall": {"accept_all": True},          # candidates judged by the min over all training states
    "guard+all": {"smooth_guard": True, "accept_all": True},
}


def mode_overrides(mode: str) -> dict:
    """Task overrides of a named mode, or of `key=value[+key=value...]`: [train] keys (e.g.
    tie_tolerance=0.1), and `spec=FILE` to train on another spec (path from the current directory)."""
    if mode in MODES:
        return {"train": MODES[mode]}
    out = {"train": {}}
    for part in mode.split("+"):
        key, _, value = part.partition("=")
        if not value:
            raise SystemExit(f"unknown mode {mode!r}: use one of {', '.join(MODES)} or key=value")
        if key == "spec":
            out["spec"] = str(Path(value).resolve())
        else:
            out["train"][key] = _value(value)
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


def one(args) -> dict:
    task, mode, seed, cap, out, threads = args
    os.environ["NUMBA_NUM_THREADS"] = str(threads)
    import torch
    torch.set_num_threads(threads)
    from stlsynth.train.run import train
    over = mode_overrides(mode)
    over["train"] = {"seed": seed, "max_iterations": cap, **over["train"]}
    path = Path(task) if task.endswith(".toml") else ROOT / "specs" / task / "task.toml"
    name = path.parent.name
    run_dir = f"{name}_{mode}_{seed}".replace("/", "_")
    s = train(path, Path(out) / run_dir, overrides=over, force=True)
    return {"task": name, "mode": mode, "seed": seed, "ok": s["satisfied"], "it": s["iterations"],
            "s": s["runtime_s"], "rho": s["robustness"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="dubins_500,dubins_1000,quad_landing")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1")
    ap.add_argument("--modes", default="default,faithful")
    ap.add_argument("--cap", type=int, default=5000)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    out = tempfile.mkdtemp(prefix="stlsynth-reliability-")
    threads = max(1, (os.cpu_count() or 1) // args.workers)  # one worker alone may use both cores
    jobs = [(t, m, s, args.cap, out, threads) for t in args.tasks.split(",") for m in args.modes.split(",")
            for s in range(args.first_seed, args.first_seed + args.seeds)]
    results = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for r in pool.map(one, jobs):
            results.append(r)
            print(f"{r['task']:14s} {r['mode']:10s} seed {r['seed']}: {'ok ' if r['ok'] else 'DNF'} "
                  f"it {r['it']:5d} {r['s']:8.1f} s rho {r['rho']:.4g}", flush=True)
    print()
    print("| task | mode | success | median it | p90 it | median s | p90 s |")
    print("|---|---|---|---|---|---|---|")
    for t in args.tasks.split(","):
        for m in args.modes.split(","):
            name = Path(t).parent.name if t.endswith(".toml") else t
            rs = [r for r in results if r["task"] == name and r["mode"] == m]
            its = np.array([r["it"] for r in rs])
            secs = np.array([r["s"] for r in rs])
            print(f"| {name} | {m} | {sum(r['ok'] for r in rs)}/{len(rs)} | {np.median(its):.0f} | "
                  f"{np.percentile(its, 90):.0f} | {np.median(secs):.1f} | {np.percentile(secs, 90):.1f} |")


if __name__ == "__main__":
    main()
