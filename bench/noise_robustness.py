"""The paper's noise experiment: NN feedback vs open-loop control on the noisy 2-D linear system.

Trains four controllers with Algorithm 2 (full-trajectory LB4TL gradient, Adam):
  feedback / open loop  x  trained without noise (fixed start, 5000 iterations, keeping the best
  iterate) / with noise (fresh perturbed start and process noise every iteration, stopping once
  > 95 % of 100 noisy rollouts satisfy the spec, as the reference code does),
then deploys each 1000 times in the noisy system (`verify` with noise) and prints the success
rates beside the paper's.

    python bench/noise_robustness.py [--seed 100] [--runs 1000] [--noisy-cap 5000] [--out DIR] [--markdown FILE]
    python bench/noise_robustness.py --noisy-cap 30000      # the cap of docs/results.md's earlier run
    python bench/noise_robustness.py --quick                # 50 iterations, 100 deployments: a smoke test

Each training is `python -m stlsynth.cli train` in its own process on warm kernel caches (filled
first by an untimed 1-iteration run per task): iteration s = report.json's runtime_s, wall s =
the whole process timed from outside.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.task import load_task  # noqa: E402
from stlsynth.train.checkpoint import load_checkpoint  # noqa: E402
from stlsynth.train.run import controller_from_checkpoint, make_engine  # noqa: E402
from stlsynth.verify import verify  # noqa: E402

ROOT = bl.ROOT

NOISY = ROOT / "specs" / "linear2d_noisy" / "task.toml"
CLEAN = ROOT / "specs" / "linear2d_noisefree" / "task.toml"
PAPER = {("open loop", False): 3.7, ("feedback", False): 65.4, ("open loop", True): 5.4, ("feedback", True): 94.4}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=100, help="a report seed (settings were chosen on 0-7; the paper reports one run)")
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--clean-iterations", type=int, default=5000, help="the paper's fixed 5000")
    ap.add_argument("--noisy-cap", type=int, default=5000,
                    help="cap of the noisy trainings (the paper's budget 5000; the reference code allows 30000)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="50 iterations, 100 deployments")
    args = ap.parse_args()
    if args.quick:
        args.runs, args.clean_iterations, args.noisy_cap = 100, 50, 50
    threads = os.cpu_count() or 1
    caption = [f"Noise experiment: seed {args.seed}; trained without noise for {args.clean_iterations} iterations "
               f"(best iterate kept), with noise until > 95 % of 100 noisy rollouts satisfy (cap {args.noisy_cap}); "
               f"success over {args.runs} noisy deployments" + (" (--quick)" if args.quick else ""),
               "iteration s = report.json's runtime_s; wall s = the training process timed from outside, warm caches"]
    head = bl.header("bench/noise_robustness.py", caption, threads)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="stlsynth-noise-"))
    caches = bl.Caches(root, threads)
    deploy_task = load_task(NOISY)
    t = bl.Table(caption, ["controller", "trained", "paper success", "stlsynth success", "iterations",
                           "iteration s", "wall s"])
    try:
        for kind in ("open loop", "feedback"):
            for noisy in (False, True):
                over: dict = {"train": {}}
                if kind == "open loop":
                    over["controller"] = {"kind": "open_loop"}
                if not noisy:  # the paper's fixed 5000 iterations: never stop early, keep the best iterate
                    over["train"]["target"] = 1e9
                cap = args.noisy_cap if noisy else args.clean_iterations
                task = str(NOISY if noisy else CLEAN)
                out = root / f"{kind.replace(' ', '_')}_{'noisy' if noisy else 'clean'}"
                r = bl.run_case(task, args.seed, cap, bl.set_args(over), caches, "warm", out, kind)[-1]
                data = load_checkpoint(out / "warm" / "controller.pt")
                ctrl = controller_from_checkpoint(data, deploy_task)
                eng = make_engine(deploy_task, ctrl, torch.float64, "cpu")
                res = verify(deploy_task, eng, data["theta"], samples=args.runs, seed=args.seed + 1000, noise=True)
                print(f"{kind:9s} trained {'with' if noisy else 'without'} noise: {r.it} it, {r.iter_s:.1f} s "
                      f"(wall {r.wall_s:.1f} s) -> {100 * res.empirical_satisfaction:.1f} % of {args.runs} noisy runs",
                      flush=True)
                t.add(kind, f"{'with' if noisy else 'without'} noise", f"{PAPER[(kind, noisy)]} %",
                      f"{100 * res.empirical_satisfaction:.1f} %",
                      f"{r.it}" + (" (cap)" if noisy and r.it >= cap and not r.ok else ""), bl.fmt_s(r.iter_s),
                      bl.fmt_s(r.wall_s))
    finally:
        caches.close()
    bl.write_markdown(args.markdown, head, [t.show()])
    print(f"runs kept in {root}")


if __name__ == "__main__":
    main()
