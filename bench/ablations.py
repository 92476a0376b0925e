"""The paper's two ablation tables, rerun with stlsynth.

Dubins growing horizon (paper Table 3): K = 10 .. 1000, columns
  standard gradient (full BPTT of LB4TL) | standard + time sampling (M subsets) |
  Algorithm 1 without waypoints | Algorithm 1 with waypoints,  DNF after 8000 iterations.
Quad landing (paper's ablation): Algorithm 1 with the waypoint candidate, the critical-predicate
candidate or time sampling switched off, cap 300 iterations.

    python bench/ablations.py [--table dubins|quad|both] [--seed 0] [--faithful]

Each cell: iterations (seconds), or DNF[final robustness].
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlsynth.train.run import train  # noqa: E402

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


def cell(s) -> str:
    if s["satisfied"]:
        return f"{s['iterations']} ({s['runtime_s']:.1f})"
    return f"DNF[{s['robustness']:.3g}] ({s['runtime_s']:.1f})"


TIE_TOLERANCE = 0.0  # the paper's algorithm (the tables in docs/results.md), whatever the task file says


def run(task: str, over: dict, cap: int, seed: int, faithful: bool, out: Path) -> dict:
    t = {"seed": seed, "max_iterations": cap, "tie_tolerance": TIE_TOLERANCE, **over}
    if faithful:
        t["faithful"] = True
    return train(ROOT / "specs" / task / "task.toml", out, overrides={"train": t}, force=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--table", default="both", choices=["dubins", "quad", "both"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--faithful", action="store_true")
    ap.add_argument("--ks", default="10,50,100,500,1000")
    ap.add_argument("--tie-tolerance", type=float, default=0.0,
                    help="tie mode for every run (default 0: the paper's algorithm; quad_landing ships with 0.1)")
    args = ap.parse_args()
    global TIE_TOLERANCE
    TIE_TOLERANCE = args.tie_tolerance
    root = Path(tempfile.mkdtemp(prefix="stlsynth-ablation-"))
    if args.table in ("dubins", "both"):
        print("| K | " + " | ".join(f"{c} (paper) | {c} (stlsynth)" for c in DUBINS_COLUMNS) + " |")
        print("|---|" + "---|---|" * len(DUBINS_COLUMNS))
        for K in [int(k) for k in args.ks.split(",")]:
            cells = []
            for i, (name, over) in enumerate(DUBINS_COLUMNS.items()):
                s = run(f"dubins_{K}", over, 8000, args.seed, args.faithful, root / f"d{K}_{i}")
                cells += [PAPER_DUBINS[K][i], cell(s)]
            print(f"| {K} | " + " | ".join(cells) + " |", flush=True)
    if args.table in ("quad", "both"):
        print()
        print("| quad_landing (cap 300) | " + " | ".join(QUAD_COLUMNS) + " |")
        print("|---|" + "---|" * len(QUAD_COLUMNS))
        cells = [cell(run("quad_landing", over, 300, args.seed, args.faithful, root / f"q{i}"))
                 for i, over in enumerate(QUAD_COLUMNS.values())]
        print("| stlsynth | " + " | ".join(cells) + " |", flush=True)
    print(f"\nruns kept in {root}")


if __name__ == "__main__":
    main()
