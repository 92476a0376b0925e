"""The paper's noise experiment: NN feedback vs open-loop control on the noisy 2-D linear system.

Trains four controllers with Algorithm 2 (full-trajectory LB4TL gradient, Adam):
  feedback / open loop  x  trained without noise (fixed start, 5000 iterations, keeping the best
  iterate) / with noise (fresh perturbed start and process noise every iteration, stopping once
  > 95 % of 100 noisy rollouts satisfy the spec, as the reference code does),
then deploys each 1000 times in the noisy system (`verify` with noise) and prints the success
rates beside the paper's.

    python bench/noise_robustness.py [--seed 0] [--runs 1000] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlsynth.task import load_task  # noqa: E402
from stlsynth.train.checkpoint import load_checkpoint  # noqa: E402
from stlsynth.train.run import controller_from_checkpoint, make_engine, train  # noqa: E402
from stlsynth.verify import verify  # noqa: E402

NOISY = ROOT / "specs" / "linear2d_noisy" / "task.toml"
CLEAN = ROOT / "specs" / "linear2d_noisefree" / "task.toml"
PAPER = {("open loop", False): 3.7, ("feedback", False): 65.4, ("open loop", True): 5.4, ("feedback", True): 94.4}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="stlsynth-noise-"))
    deploy_task = load_task(NOISY)
    rows = []
    for kind in ("open loop", "feedback"):
        for noisy in (False, True):
            over = {"train": {"seed": args.seed}}
            if kind == "open loop":
                over["controller"] = {"kind": "open_loop"}
            if not noisy:  # the paper's fixed 5000 iterations: never stop early, keep the best iterate
                over["train"].update(max_iterations=5000, target=1e9)
            else:  # the paper's 5000-iteration budget as the cap (the reference code allows 30000)
                over["train"].update(max_iterations=5000)
            out = root / f"{kind.replace(' ', '_')}_{'noisy' if noisy else 'clean'}"
            s = train(NOISY if noisy else CLEAN, out, overrides=over, force=True)
            data = load_checkpoint(out / "controller.pt")
            ctrl = controller_from_checkpoint(data, deploy_task)
            eng = make_engine(deploy_task, ctrl, torch.float64, "cpu")
            res = verify(deploy_task, eng, data["theta"], samples=args.runs, seed=args.seed + 1000, noise=True)
            rows.append((kind, noisy, s, res))
            print(f"{kind:9s} trained {'with' if noisy else 'without'} noise: {s['iterations']} it, "
                  f"{s['runtime_s']:.1f} s -> {100 * res.empirical_satisfaction:.1f} % of {args.runs} noisy runs",
                  flush=True)
    print()
    print("| controller | trained | paper success | stlsynth success | iterations | train s |")
    print("|---|---|---|---|---|---|")
    for kind, noisy, s, res in rows:
        print(f"| {kind} | {'with' if noisy else 'without'} noise | {PAPER[(kind, noisy)]} % | "
              f"{100 * res.empirical_satisfaction:.1f} % | {s['iterations']} | {s['runtime_s']:.1f} |")
    print(f"\nruns kept in {root}")


if __name__ == "__main__":
    main()
