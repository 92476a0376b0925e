"""Algorithm 1 on every shipped case study, beside the paper's iterations and seconds.

    python bench/train_cases.py --mode shipped  [--cases dubins_10,quad_landing] [--seeds 100-107]
    python bench/train_cases.py --mode faithful [--cache both|warm|cold] [--cap 5000] [--markdown FILE]
    python bench/train_cases.py --quick           # 2 Dubins cases, 2 seeds, 30 iterations: a smoke test

Modes (two tables, never mixed):
  shipped   the task files as shipped: stlsynth's tuned settings (quad12_hoops's tie mode, the default lr 3e-3, ...) and
            their initial weights; beyond the paper, so not a like-for-like comparison.
  faithful  like for like: `--faithful` (the paper's Algorithm 1: lr 1e-3, no beyond-the-paper
            switches), the reference code's initial weights where it has them (raw step k as time
            input; multi_dubins10's are not in the reference repository: random weights) and the
            paper's hyperparameters (multi_dubins10: N1 = 30).  A run whose report.json shows
            other settings is flagged in the table.

Each run is `python -m stlsynth.cli train` in its own process, one at a time, with all cores.
Wall-clock is timed from outside, with empty kernel caches (cold) and again on the caches that
run filled (warm); iteration time is report.json's runtime_s.  The default seeds 100-107 are
report seeds: the shipped settings were chosen on seeds 0-7.  Iterations are counted as in the
paper: the iteration at which the stop test succeeds.  The paper's runs: MATLAB on a Core i9.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib as bl  # noqa: E402

PAPER = {  # case: (iterations, runtime s) -- the paper's Table 3 / case-study runs
    "dubins_10": (4, 5.6), "dubins_50": (25, 6.1), "dubins_100": (157, 90.6),
    "dubins_500": (624, 890.0), "dubins_1000": (829, 3728.0), "quad_landing": (84, 443.0),
    "quad12_hoops": (1120, 6413.0), "multi_dubins10": (2532, 6298.0),
}
MODE_TEXT = {
    "shipped": "mode shipped: the shipped task files (stlsynth's tuned settings, beyond the paper)",
    "faithful": "mode faithful: the paper's Algorithm 1 and settings (`--faithful`, the reference code's "
                "initial weights where it has them, the paper's N1), like for like with the paper",
}


def mode_args(mode: str, case: str, sets: list[str]) -> tuple[list[str], dict]:
    over = bl.paper_overrides(case) if mode == "faithful" else {}
    extra = (["--faithful"] if mode == "faithful" else []) + bl.set_args(over)
    for s in sets:
        extra += ["--set", s]
    return extra, over


def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=["shipped", "faithful"], default="shipped")
    ap.add_argument("--cases", default=None, help="default: all eight case studies")
    ap.add_argument("--seeds", default=None, help="report seeds, e.g. 100-107 or 0,3 (default 100-107)")
    ap.add_argument("--cap", type=int, default=None, help="iteration cap (default: the task's)")
    ap.add_argument("--cache", choices=["both", "cold", "warm"], default="both")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--set", action="append", default=[], dest="sets", help="extra --set for every run")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    ap.add_argument("--markdown", default=None, help="also write the tables to this markdown file")
    ap.add_argument("--quick", action="store_true", help="smoke test: dubins_10,dubins_50, seeds 100-101, cap 30")
    args = ap.parse_args()
    if args.quick:
        args.cases, args.seeds, args.cap = args.cases or "dubins_10,dubins_50", args.seeds or "100-101", args.cap or 30
    args.cases, args.seeds = args.cases or ",".join(PAPER), args.seeds or "100-107"
    seeds = bl.parse_seeds(args.seeds)
    cases = args.cases.split(",")
    out_root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="stlsynth-bench-"))
    caption = [f"Algorithm 1, {MODE_TEXT[args.mode]}; seeds {bl.seeds_text(seeds)}"
               + (" (report seeds; the shipped settings were selected on seeds 0-7)" if min(seeds) >= 8 else
                  " (WARNING: overlaps seeds 0-7, on which the shipped settings were selected)")
               + f"; cap {args.cap if args.cap else 'the task file' + chr(39) + 's'}; engine {args.engine}"
               + (f"; extra --set {' '.join(args.sets)}" if args.sets else "") + (" (--quick)" if args.quick else ""),
               bl.WALL_NOTE + f"; runs one at a time, {args.threads} thread(s) each."]
    head = bl.header("bench/train_cases.py", caption, args.threads)
    caches = bl.Caches(out_root, args.threads)
    per_case: dict[str, list[tuple[int, list[bl.Run], dict]]] = {}
    try:
        for case in cases:
            extra, over = mode_args(args.mode, case, args.sets)
            if args.engine != "auto":
                extra += ["--engine", args.engine]
            for seed in seeds:
                runs = bl.run_case(case, seed, args.cap, extra, caches, args.cache, out_root / f"{case}_s{seed}",
                                   args.mode)
                per_case.setdefault(case, []).append((seed, runs, over))
                r = runs[-1]
                walls = ", ".join(f"wall {x.cache} {x.wall_s:.1f} s" for x in runs)
                print(f"{case} seed {seed}: {'ok ' if r.ok else 'DNF'} it {r.it} iteration {r.iter_s:.2f} s, {walls}, "
                      f"rho {r.rho:.4g}", flush=True)
                if args.markdown:  # after every run, so a stopped benchmark keeps the tables of what ran
                    done = sorted({s for items in per_case.values() for s, _, _ in items})
                    bl.write_markdown(args.markdown, head, [per_run_table(per_case, caption, args.mode, False),
                                                            summary_table(per_case, done, args.mode, False)], quiet=True)
    finally:
        caches.close()
    tables = [per_run_table(per_case, caption, args.mode), summary_table(per_case, seeds, args.mode)]
    bl.write_markdown(args.markdown, head, tables)
    print(f"\nruns kept in {out_root}")


def wall(runs: list[bl.Run], cache: str):
    return next((r.wall_s for r in runs if r.cache == cache), None)


def per_run_table(per_case, caption, mode, show: bool = True) -> str:
    t = bl.Table(caption, ["case", "seed", "satisfied", "iterations", "iteration s", "wall s cold", "wall s warm",
                           "final robustness", "updates w/c/s", "initial weights"])
    flagged = []
    for case, items in per_case.items():
        for seed, runs, over in items:
            r = runs[-1]
            u = r.report["updates"]
            bad = r.not_paper() if mode == "faithful" else []
            if bad:
                flagged.append(f"{case} seed {seed}: {', '.join(bad)}")
            t.add(case, seed, ("yes" if r.ok else "DNF") + (" (NOT the paper's settings)" if bad else ""), r.it,
                  bl.fmt_s(r.iter_s), bl.fmt_s(wall(runs, "cold")), bl.fmt_s(wall(runs, "warm")), f"{r.rho:.4g}",
                  f"{u['waypoint']}/{u['critical']}/{u['smooth']}", bl.init_label(case, over))
    if flagged:
        t.caption = t.caption + ["WARNING: runs of mode faithful whose report.json settings are not the paper's: "
                                 + "; ".join(flagged)]
    return t.show() if show else t.text()


def summary_table(per_case, seeds, mode, show: bool = True) -> str:
    t = bl.Table([f"Per case over seeds {bl.seeds_text(seeds)} ({mode}): medians over all runs (a run that hits "
                  f"the cap counts with its iterations); paper: MATLAB on a Core i9, one run"],
                 ["case", "paper: iterations, s", "success", "median iterations", "median iteration s",
                  "median wall s cold", "median wall s warm", "paper s / median wall s (cold; warm)"])
    for case, items in per_case.items():
        runs = [rs for _, rs, _ in items]
        last = [rs[-1] for rs in runs]
        pit, ps = PAPER.get(case, ("-", None))
        wc, ww = med(wall(rs, "cold") for rs in runs), med(wall(rs, "warm") for rs in runs)
        ratio = "; ".join(bl.ratio(ps, w) for w in (wc, ww))
        t.add(case, f"{pit}, {ps if ps is not None else '-'}", f"{sum(r.ok for r in last)}/{len(last)}",
              f"{med(r.it for r in last):g}", bl.fmt_s(med(r.iter_s for r in last)), bl.fmt_s(wc), bl.fmt_s(ww), ratio)
    return t.show() if show else t.text()


if __name__ == "__main__":
    main()
