"""`verify` throughput on quad_landing (K = 1500): M = 10^5 runs in <= 60 s is the issue 6 target.

    python bench/verify_speed.py [--samples 100000] [--baseline 4000]

The controller is the paper's trained one (tests/data/reference/quad6_platform_theta_final.json,
raw time input).  The compiled engine (batch-major rollouts over both cores + the compiled exact
robustness) runs M samples; the eager torch engine runs `--baseline` samples in the same process,
and the per-sample ratio is printed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from torch.nn.utils import parameters_to_vector

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlsynth.dynamics import load_weights_json  # noqa: E402
from stlsynth.task import load_task  # noqa: E402
from stlsynth.train.run import make_engine  # noqa: E402
from stlsynth.verify import verify  # noqa: E402

WEIGHTS = ROOT / "tests" / "data" / "reference" / "quad6_platform_theta_final.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--baseline", type=int, default=4000)
    args = ap.parse_args()
    task = load_task(ROOT / "specs" / "quad_landing" / "task.toml")
    n, m = len(task.states), len(task.dynamics().actions)
    ctrl = load_weights_json(WEIGHTS, n, m, task.steps, dtype=torch.float64)
    theta = parameters_to_vector(ctrl.parameters()).detach()
    t0 = time.perf_counter()
    fast = make_engine(task, ctrl, torch.float64, "cpu", "numba")
    verify(task, fast, theta, samples=64, batch_size=64)  # compile / load the kernels once
    print(f"quad_landing K = {task.steps}, {torch.get_num_threads()} threads; kernels ready in "
          f"{time.perf_counter() - t0:.1f} s")
    res = verify(task, fast, theta, samples=args.samples)
    print(f"compiled: M = {args.samples}: {res.runtime_s:.1f} s (rollouts {res.simulate_s:.1f} s, "
          f"robustness {res.robustness_s:.1f} s), {1e3 * res.runtime_s / args.samples:.3f} ms/run; "
          f"empirical satisfaction {res.empirical_satisfaction:.4f}, guarantee "
          f"{'holds' if res.guarantee_holds else 'fails'} (delta2 = {res.confidence:.4f}); "
          f"target <= 60 s: {'met' if res.runtime_s <= 60 else 'NOT met'}")
    slow = make_engine(task, ctrl, torch.float64, "cpu", "torch")
    base = verify(task, slow, theta, samples=args.baseline, batch_size=2000)
    print(f"eager torch: M = {args.baseline}: {base.runtime_s:.1f} s, {1e3 * base.runtime_s / args.baseline:.3f} ms/run"
          f" -> ratio {base.runtime_s / args.baseline / (res.runtime_s / args.samples):.1f}x per run")


if __name__ == "__main__":
    main()
