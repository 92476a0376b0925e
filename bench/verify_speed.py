"""`verify` throughput on quad_landing (K = 1500): M = 10^5 runs in <= 60 s is the issue 6 target.

    python bench/verify_speed.py [--samples 100000] [--baseline 4000] [--markdown FILE] [--quick]

The controller is the paper's trained one (tests/data/reference/quad6_platform_theta_final.json,
raw time input).  The compiled engine (batch-major rollouts over all cores + the compiled exact
robustness) runs M samples, the eager torch engine `--baseline` samples, one pass each, in this
process.  Kernel build is reported separately and added: cold (a fresh process with empty
STLSYNTH_CACHE and NUMBA_CACHE_DIR) and warm (a fresh process on the caches the cold one filled).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from torch.nn.utils import parameters_to_vector

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.dynamics import load_weights_json  # noqa: E402
from stlsynth.task import load_task  # noqa: E402
from stlsynth.train.run import make_engine  # noqa: E402
from stlsynth.verify import verify  # noqa: E402

ROOT = bl.ROOT
TASK = ROOT / "specs" / "quad_landing" / "task.toml"
WEIGHTS = ROOT / "tests" / "data" / "reference" / "quad6_platform_theta_final.json"

BUILD_CODE = f"""
import json, time
import torch
from torch.nn.utils import parameters_to_vector
from stlsynth.dynamics import load_weights_json
from stlsynth.task import load_task
from stlsynth.train.run import make_engine
from stlsynth.verify import verify
t0 = time.perf_counter()
task = load_task({str(TASK)!r})
ctrl = load_weights_json({str(WEIGHTS)!r}, len(task.states), len(task.dynamics().actions), task.steps,
                         dtype=torch.float64)
theta = parameters_to_vector(ctrl.parameters()).detach()
fast = make_engine(task, ctrl, torch.float64, "cpu", "numba")
verify(task, fast, theta, samples=64, batch_size=64)
print(json.dumps({{"build_s": time.perf_counter() - t0}}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--baseline", type=int, default=4000)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="M = 2000, baseline 200")
    args = ap.parse_args()
    if args.quick:
        args.samples, args.baseline = 2000, 200
    threads = torch.get_num_threads()
    head = bl.header("bench/verify_speed.py", [
        f"quad_landing K = 1500, the paper's trained controller; M = {args.samples} compiled runs, "
        f"{args.baseline} eager torch runs, one pass each; torch {threads} thread(s)"
        + (" (--quick)" if args.quick else "")], threads)
    task = load_task(TASK)
    n, m = len(task.states), len(task.dynamics().actions)
    ctrl = load_weights_json(WEIGHTS, n, m, task.steps, dtype=torch.float64)
    theta = parameters_to_vector(ctrl.parameters()).detach()
    t0 = time.perf_counter()
    fast = make_engine(task, ctrl, torch.float64, "cpu", "numba")
    verify(task, fast, theta, samples=64, batch_size=64)  # compile / load the kernels once
    here_build = time.perf_counter() - t0
    res = verify(task, fast, theta, samples=args.samples)
    slow = make_engine(task, ctrl, torch.float64, "cpu", "torch")
    base = verify(task, slow, theta, samples=args.baseline, batch_size=2000)
    build = bl.cold_warm(BUILD_CODE, threads)
    cold, warm = build["cold"]["build_s"], build["warm"]["build_s"]
    per_fast, per_slow = res.runtime_s / args.samples, base.runtime_s / args.baseline
    t = bl.Table([f"verify on quad_landing (K = 1500), M = {args.samples}: the compiled engine excluding and "
                  f"including kernel build; kernel build = task load + engine + evaluator + a 64-run warm-up, "
                  f"in a fresh process (cold: empty caches; warm: filled caches)"],
                 ["measurement", "seconds", "per run"])
    t.add(f"compiled, M = {args.samples}, excluding kernel build", f"{res.runtime_s:.2f}",
          f"{1e3 * per_fast:.3f} ms")
    t.add("  of which rollouts / exact robustness", f"{res.simulate_s:.2f} / {res.robustness_s:.2f}", "")
    t.add("kernel build, cold (fresh process, empty caches)", f"{cold:.2f}", "")
    t.add("kernel build, warm (fresh process, filled caches)", f"{warm:.2f}", "")
    t.add("kernel build in this process (caches as found)", f"{here_build:.2f}", "")
    t.add(f"compiled, M = {args.samples}, including cold kernel build (sum)", f"{res.runtime_s + cold:.2f}",
          f"{1e3 * (res.runtime_s + cold) / args.samples:.3f} ms")
    t.add(f"compiled, M = {args.samples}, including warm kernel build (sum)", f"{res.runtime_s + warm:.2f}",
          f"{1e3 * (res.runtime_s + warm) / args.samples:.3f} ms")
    t.add(f"eager torch, M = {args.baseline} (no kernel build)", f"{base.runtime_s:.2f}", f"{1e3 * per_slow:.3f} ms")
    t.add("ratio per run: eager torch / compiled excluding build", bl.ratio(per_slow, per_fast), "")
    t.add(f"target: M = 10^5 in <= 60 s (excluding build)",
          "met" if res.runtime_s * 100_000 / args.samples <= 60 else "NOT met", "(scaled to 10^5)"
          if args.samples != 100_000 else "")
    t.add("empirical satisfaction; guarantee", f"{res.empirical_satisfaction:.4f}; "
          f"{'holds' if res.guarantee_holds else 'fails'} (delta2 = {res.confidence:.4f})", "")
    bl.write_markdown(args.markdown, head, [t.show()])


if __name__ == "__main__":
    main()
