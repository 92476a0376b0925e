"""The paper's two ablation tables, rerun with stlsynth.

Dubins growing horizon (paper Table 3): K = 10 .. 1000, columns
  standard gradient (full BPTT of LB4TL) | standard + time sampling (M subsets) |
  Algorithm 1 without waypoints | Algorithm 1 with waypoints,  DNF after 8000 iterations.
Quad landing (paper's ablation): Algorithm 1 with the waypoint candidate, the critical-predicate
candidate or time sampling switched off, cap 300 iterations.

    python bench/ablations.py [--table dubins|quad|both] [--seed 100] [--faithful]
        [--init task|random|paper] [--set train.lr=3e-3 ...] [--markdown FILE] [--quick]

The rows of docs/results.md:
  Dubins, "lr 3e-3, guarded, random init":   --table dubins --init random --set train.guard.enabled=true
  quad, "defaults = paper settings":          --table quad
  quad, "lr 3e-3, guarded, random init":     --table quad --init random --set train.guard.enabled=true
(lr 3e-3 is the library default; `--faithful` gives the paper's 1e-3.)  `--init random` starts
from seeded random weights with the normalized time input, `paper` from the reference code's
initial guess (raw time input), `task` from what the task file says.  Every run has tie mode off
(`--tie-tolerance`, default 0: the paper's algorithm) whatever the task file says.

Each run is `python -m stlsynth.cli train` in its own process on warm kernel caches (filled
first by an untimed 1-iteration run per task).  Cell: iterations (iteration s; wall s), or
DNF[final robustness]; iteration s = report.json's runtime_s, wall s = the whole process timed
from outside.  The paper's cells: iterations (seconds), MATLAB on a Core i9.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib as bl  # noqa: E402

DUBINS_COLUMNS = {
    "standard": {"algorithm": "standard", "time_sampling": False},
    "standard + sampling": {"algorithm": "standard", "time_sampling": True},
    "Alg. 1 w/o waypoints": {"waypoints": {"enabled": False}},
    "Alg. 1 with waypoints": {},
}
PAPER_DUBINS = {  # K: the four columns, as in the paper's Table 3
    10: ["34 (2.39)", "11 (1.39)", "6 (0.92)", "4 (5.61)"],
    50: ["73 (2.46)", "53 (14.01)", "20 (2.71)", "25 (6.09)"],
    100: ["152 (8.65)", "105 (112.6)", "204 (79.33)", "157 (90.55)"],
    500: ["DNF[-1.59] (4986)", "3237 (8566)", "2569 (2674)", "624 (890.2)"],
    1000: ["DNF[-11.49] (8008)", "DNF[-88.42] (28825)", "812 (1804)", "829 (3728)"],
}
QUAD_COLUMNS = {
    "all on": {},
    "no waypoint": {"waypoints": {"enabled": False}},
    "no critical": {"critical": False},
    "no time sampling": {"time_sampling": False},
}
PAPER_QUAD = ["84 it (443 s)", "107 it (607 s)", "DNF[-0.74]", "DNF[-4.52]"]


def cell(r: bl.Run) -> str:
    head = str(r.it) if r.ok else f"DNF[{r.rho:.3g}]"
    return f"{head} ({bl.fmt_s(r.iter_s)}; {bl.fmt_s(r.wall_s)})"


def init_args(init: str, task: str) -> list[str]:
    if init == "random":
        return bl.set_args({"controller": {"weights": "", "time_input": "normalized"}})
    if init == "paper":
        return bl.set_args({"controller": bl.paper_overrides(task).get("controller", {})})
    return []


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--table", default="both", choices=["dubins", "quad", "both"])
    ap.add_argument("--seed", type=int, default=100, help="a report seed (settings were chosen on 0-7; the paper reports one run)")
    ap.add_argument("--faithful", action="store_true")
    ap.add_argument("--init", choices=["task", "random", "paper"], default="task")
    ap.add_argument("--set", action="append", default=[], dest="sets", help="extra --set for every run")
    ap.add_argument("--ks", default="10,50,100,500,1000")
    ap.add_argument("--dubins-cap", type=int, default=8000)
    ap.add_argument("--quad-cap", type=int, default=300)
    ap.add_argument("--tie-tolerance", type=float, default=0.0,
                    help="tie mode for every run (default 0: the paper's algorithm; quad_landing ships with 0.1)")
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="K = 10 only, caps 20 (Dubins) and 3 (quad)")
    args = ap.parse_args()
    if args.quick:
        args.ks, args.dubins_cap, args.quad_cap = "10", 20, 3
    threads = os.cpu_count() or 1
    settings = (f"seed {args.seed}; {'--faithful' if args.faithful else 'library defaults (lr 3e-3)'}; "
                f"initial weights: {args.init}; ties.tolerance {args.tie_tolerance:g}"
                + (f"; --set {' '.join(args.sets)}" if args.sets else "") + (" (--quick)" if args.quick else ""))
    head = bl.header("bench/ablations.py", [settings, "cells: iterations (iteration s; wall s, warm caches), "
                     "DNF[final robustness] at the cap; paper: iterations (s)"], threads)
    root = Path(tempfile.mkdtemp(prefix="stlsynth-ablation-"))
    caches = bl.Caches(root, threads)
    extra_all = (["--faithful"] if args.faithful else []) + [a for s in args.sets for a in ("--set", s)]

    def run(task: str, over: dict, cap: int, out: Path) -> bl.Run:
        extra = extra_all + init_args(args.init, task) + bl.set_args(
            {"train": {"ties": {"tolerance": args.tie_tolerance}, **over}})
        return bl.run_case(task, args.seed, cap, extra, caches, "warm", out, "ablation")[-1]

    tables = []
    try:
        if args.table in ("dubins", "both"):
            t = bl.Table([f"Dubins growing horizon (paper Table 3), cap {args.dubins_cap}; {settings}"],
                         ["K"] + [f"{c}: {w}" for c in DUBINS_COLUMNS for w in ("paper", "stlsynth")])
            for K in [int(k) for k in args.ks.split(",")]:
                cells = []
                for i, (name, over) in enumerate(DUBINS_COLUMNS.items()):
                    r = run(f"dubins_{K}", over, args.dubins_cap, root / f"d{K}_{i}")
                    cells += [PAPER_DUBINS[K][i], cell(r)]
                    print(f"dubins_{K} {name}: {cell(r)}", flush=True)
                t.add(K, *cells)
            tables.append(t.show())
        if args.table in ("quad", "both"):
            t = bl.Table([f"quad_landing ablation, cap {args.quad_cap}; {settings}"], ["", *QUAD_COLUMNS])
            t.add("paper", *PAPER_QUAD)
            cells = []
            for i, (name, over) in enumerate(QUAD_COLUMNS.items()):
                r = run("quad_landing", over, args.quad_cap, root / f"q{i}")
                cells.append(cell(r))
                print(f"quad_landing {name}: {cell(r)}", flush=True)
            t.add("stlsynth", *cells)
            tables.append(t.show())
    finally:
        caches.close()
    bl.write_markdown(args.markdown, head, tables)
    print(f"runs kept in {root}")


if __name__ == "__main__":
    main()
