"""`train --restarts R` on the first call: R seeded attempts in parallel, the first success stops the
rest.  Issue 8's target: every shipped task satisfied in 10 of 10 calls with --restarts 4.

    python bench/portfolio.py [--tasks dubins_500,quad_landing] [--runs 10] [--restarts 4] [--workers 2]

Call r uses seeds 4r .. 4r+3 (seed = R * r), so no two calls share an attempt.  Prints one line per
call and a table: calls satisfied, median / max wall-clock seconds per call.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlsynth.train.portfolio import train_portfolio  # noqa: E402

TASKS = ("dubins_10,dubins_50,dubins_100,dubins_500,dubins_1000,quad_landing,multi_dubins10,quad12_hoops,"
         "linear2d_noisefree,linear2d_noisy")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default=TASKS)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--restarts", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cap", type=int, default=5000)
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="stlsynth-portfolio-"))
    rows = []
    for task in args.tasks.split(","):
        ok, walls = 0, []
        for r in range(args.runs):
            rep = train_portfolio(ROOT / "specs" / task / "task.toml", out / f"{task}_{r}", args.restarts,
                                  args.workers, force=True, max_iterations=args.cap, seed=args.restarts * r)
            sat = bool(rep.get("satisfied", rep["robustness"] > 0))
            ok += sat
            wall = rep["portfolio"]["wall_s"]
            walls.append(wall)
            print(f"{task:14s} call {r}: {'ok ' if sat else 'DNF'} winner attempt {rep['portfolio']['winner']} "
                  f"(seed {rep['portfolio']['seed']}), {rep['iterations']} it, wall {wall:.1f} s", flush=True)
        rows.append((task, ok, float(np.median(walls)), max(walls)))
    print(f"\n| task | satisfied (--restarts {args.restarts}, {args.workers} workers) | median wall s | max wall s |")
    print("|---|---|---|---|")
    for task, ok, med, mx in rows:
        print(f"| {task} | {ok}/{args.runs} | {med:.1f} | {mx:.1f} |")


if __name__ == "__main__":
    main()
