"""Per-step cost of the eager torch closed-loop rollout (Dubins, [3,20,2] tanh, K = 1000).

Reference (issue 4, this machine): a plain eager loop ~48 us/step at batch 1 without gradient,
233 ms per rollout with backward.  Issue 4 target: batch 1000 at most ~3x the cost of batch 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.dynamics import MLPController, rollout  # noqa: E402
from stlsynth.task import load_task  # noqa: E402

TASK = Path(__file__).resolve().parents[1] / "specs" / "dubins_1000" / "task.toml"


def timed(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="1 repeat")
    args = ap.parse_args()
    if args.quick:
        args.repeat = 1
    task = load_task(TASK)
    dyn, K = task.dynamics(), task.steps
    torch.manual_seed(0)
    ctrl = MLPController(2, 2, [20], "normalized", K).double()
    threads = torch.get_num_threads()
    caption = [f"eager torch rollout, dubins K = {K}, [3,20,2] tanh, float64, {threads} thread(s), best of "
               f"{args.repeat}"]
    head = bl.header("bench/rollout.py", caption, threads)
    rows = []
    for batch in (1, 1000):
        s0 = torch.zeros(batch, 2, dtype=torch.float64)
        with torch.no_grad():
            t = timed(lambda: rollout(dyn, ctrl, s0, K), args.repeat)
        rows.append((f"no-grad rollout, batch {batch}", t))

    def with_backward():
        states, _ = rollout(dyn, ctrl, torch.zeros(1, 2, dtype=torch.float64), K)
        states[:, -1].sum().backward()

    rows.append(("rollout + backward, batch 1", timed(with_backward, args.repeat)))
    tab = bl.Table(caption, ["measurement", "ms", "us/step"])
    for name, t in rows:
        tab.add(name, f"{t * 1e3:.1f}", f"{t / K * 1e6:.1f}")
    tab.add("batch-1000 / batch-1 cost ratio (target <= ~3)", f"{rows[1][1] / rows[0][1]:.2f}", "")
    bl.write_markdown(args.markdown, head, [tab.show()])

if __name__ == "__main__":
    main()
