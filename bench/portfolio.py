"""`train --restarts R` on the first call: R seeded attempts in parallel, the first success stops the
rest.  Issue 8's target: every shipped task satisfied in 10 of 10 calls with --restarts 4.

    python bench/portfolio.py [--tasks dubins_500,quad_landing] [--runs 10] [--restarts 4] [--workers 2]
                              [--seed-base 100] [--markdown FILE] [--quick]

Call r uses seeds base + 4r .. base + 4r+3, so no two calls share an attempt; the default base 100
keeps them off seeds 0-7, on which the shipped settings were chosen.  Prints one line per call
and a table: calls satisfied, median / max wall-clock seconds per call (the portfolio's own
wall_s: worker start-up, kernel loads as cached, training; this process's imports excluded).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.train.portfolio import train_portfolio  # noqa: E402
from stlsynth.train.request import TrainRequest  # noqa: E402

ROOT = bl.ROOT

TASKS = ("dubins_10,dubins_50,dubins_100,dubins_500,dubins_1000,quad_landing,multi_dubins10,quad12_hoops,"
         "linear2d_noisefree,linear2d_noisy")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default=TASKS)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--restarts", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cap", type=int, default=5000)
    ap.add_argument("--seed-base", type=int, default=100)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="dubins_10, 2 calls of 2 attempts, cap 30")
    args = ap.parse_args()
    if args.quick:
        args.tasks, args.runs, args.restarts, args.cap = "dubins_10", 2, 2, 30
    first, last = args.seed_base, args.seed_base + args.restarts * args.runs - 1
    caption = [f"`train --restarts {args.restarts}`, {args.workers} workers, {args.runs} calls per task, seeds "
               f"{first}-{last} (call r: {args.seed_base} + {args.restarts}r ..), cap {args.cap}; wall = the "
               f"portfolio's wall_s per call" + (" (--quick)" if args.quick else "")]
    head = bl.header("bench/portfolio.py", caption, 1)
    out = Path(tempfile.mkdtemp(prefix="stlsynth-portfolio-"))
    rows = []
    for task in args.tasks.split(","):
        ok, walls = 0, []
        for r in range(args.runs):
            request = TrainRequest(ROOT / "specs" / task / "task.toml", out / f"{task}_{r}", force=True,
                                   max_iterations=args.cap, restarts=args.restarts, workers=args.workers)
            rep = train_portfolio(request, seed=args.seed_base + args.restarts * r)
            sat = bool(rep.get("satisfied", rep["robustness"] > 0))
            ok += sat
            wall = rep["portfolio"]["wall_s"]
            walls.append(wall)
            print(f"{task:14s} call {r}: {'ok ' if sat else 'DNF'} winner attempt {rep['portfolio']['winner']} "
                  f"(seed {rep['portfolio']['seed']}), {rep['iterations']} it, wall {wall:.1f} s", flush=True)
        rows.append((task, ok, float(np.median(walls)), max(walls)))
    t = bl.Table(caption, ["task", f"satisfied on the first call (--restarts {args.restarts})", "median wall s",
                           "max wall s"])
    for task, ok, med, mx in rows:
        t.add(task, f"{ok}/{args.runs}", f"{med:.1f}", f"{mx:.1f}")
    bl.write_markdown(args.markdown, head, [t.show()])

if __name__ == "__main__":
    main()
