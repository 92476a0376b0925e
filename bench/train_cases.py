"""Rerun Algorithm 1 on every shipped case study and print a table beside the paper's numbers.

    python bench/train_cases.py [--cases dubins_10,quad_landing] [--seeds 0,1] [--engine auto]
                                [--max-iterations 5000] [--set train.lr=3e-3 ...] [--out runs/bench]

Each run is `stlsynth train` with the task's own settings (random initial weights from the seed,
normalized time input); the paper's runs are MATLAB on a Core i9 with the reference initial guess.
Iterations are counted as in the paper: the iteration at which the stop test succeeds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlsynth.cli import parse_sets  # noqa: E402
from stlsynth.train.run import train  # noqa: E402

PAPER = {  # case: (iterations, runtime s) -- the paper's Table 3 / case-study runs
    "dubins_10": (4, 5.6), "dubins_50": (25, 6.1), "dubins_100": (157, 90.6),
    "dubins_500": (624, 890.0), "dubins_1000": (829, 3728.0), "quad_landing": (84, 443.0),
    "quad12_hoops": (1120, 6413.0), "multi_dubins10": (2532, 6298.0),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default=",".join(PAPER))
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--max-iterations", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args()
    out_root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="stlsynth-bench-"))
    rows = []
    for case in args.cases.split(","):
        for seed in [int(s) for s in args.seeds.split(",")]:
            overrides = parse_sets(args.sets)
            overrides.setdefault("train", {})["seed"] = seed
            s = train(ROOT / "specs" / case / "task.toml", out_root / f"{case}_s{seed}", overrides=overrides,
                      engine_name=args.engine, force=True, max_iterations=args.max_iterations)
            rows.append((case, seed, s))
            print(f"{case} seed {seed}: {'ok ' if s['satisfied'] else 'DNF'} it {s['iterations']} "
                  f"{s['runtime_s']:.1f} s rho {s['robustness']:.4g}", flush=True)
    print()
    print("| case | paper: it, s | seed | satisfied | iterations | runtime (s) | robustness | updates w/c/s |")
    print("|---|---|---|---|---|---|---|---|")
    for case, seed, s in rows:
        pit, ps = PAPER.get(case, ("-", "-"))
        u = s["updates"]
        print(f"| {case} | {pit}, {ps} | {seed} | {'yes' if s['satisfied'] else 'DNF'} | {s['iterations']} | "
              f"{s['runtime_s']:.1f} | {s['robustness']:.4g} | {u['waypoint']}/{u['critical']}/{u['smooth']} |")
    by_case: dict[str, list] = {}
    for case, _, s in rows:
        by_case.setdefault(case, []).append(s)
    if any(len(v) > 1 for v in by_case.values()):
        print()
        print("| case | success | median it | median s |")
        print("|---|---|---|---|")
        for case, ss in by_case.items():
            ok = [s for s in ss if s["satisfied"]]
            med_it = statistics.median(s["iterations"] for s in ss)
            med_s = statistics.median(s["runtime_s"] for s in ss)
            print(f"| {case} | {len(ok)}/{len(ss)} | {med_it:g} | {med_s:.1f} |")
    print(f"\nruns kept in {out_root}")


if __name__ == "__main__":
    main()
