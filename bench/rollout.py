"""Per-step cost of the eager torch closed-loop rollout (Dubins, [3,20,2] tanh, K = 1000).

Reference (issue 4, this machine): a plain eager loop ~48 us/step at batch 1 without gradient,
233 ms per rollout with backward.  Issue 4 target: batch 1000 at most ~3x the cost of batch 1.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from stlsynth.dynamics import MLPController, rollout
from stlsynth.task import load_task

TASK = Path(__file__).resolve().parents[1] / "specs" / "dubins_1000" / "task.toml"


def timed(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    task = load_task(TASK)
    dyn, K = task.dynamics(), task.steps
    torch.manual_seed(0)
    ctrl = MLPController(2, 2, [20], "normalized", K).double()
    rows = []
    for batch in (1, 1000):
        s0 = torch.zeros(batch, 2, dtype=torch.float64)
        with torch.no_grad():
            t = timed(lambda: rollout(dyn, ctrl, s0, K))
        rows.append((f"no-grad rollout, batch {batch}", t))

    def with_backward():
        states, _ = rollout(dyn, ctrl, torch.zeros(1, 2, dtype=torch.float64), K)
        states[:, -1].sum().backward()

    rows.append(("rollout + backward, batch 1", timed(with_backward)))
    print(f"dubins, K = {K}, [3,20,2] tanh, float64, {torch.get_num_threads()} threads")
    for name, t in rows:
        print(f"  {name:32s} {t * 1e3:8.1f} ms  ({t / K * 1e6:6.1f} us/step)")
    print(f"  batch-1000 / batch-1 cost ratio: {rows[1][1] / rows[0][1]:.2f} (target <= ~3)")


if __name__ == "__main__":
    main()
