"""The compiled fast path against the eager torch engine, side by side in one process.

Dubins [3,20,2] at K = 1000, batch 1: no-grad rollout and sampled gradients (critical-style
set, full BPTT, M = 200 smooth subsets) per step; quad_landing batch-1000 verification rollouts.
Targets (issue 7): rollout <= 1 us/step, sampled-gradient <= 5 us/step, quad_landing batch
1000 >= 20x faster than eager torch.

    python bench/fast_path.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stlsynth.fast.engine import NumbaEngine  # noqa: E402
from stlsynth.task import load_task  # noqa: E402
from stlsynth.train.engine import TorchEngine  # noqa: E402
from stlsynth.train.run import build_controller_for  # noqa: E402
from stlsynth.train.sampling import live_steps, smooth_subsets  # noqa: E402


def best(fn, repeat=5) -> float:
    out = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def row(name, t_torch, t_fast, per=None):
    unit = f" ({1e6 * t_fast / per:.2f} us/step fast, {1e6 * t_torch / per:.1f} us/step torch)" if per else ""
    print(f"{name:44s} torch {1e3 * t_torch:9.2f} ms   fast {1e3 * t_fast:8.3f} ms   ratio {t_torch / t_fast:7.1f}x{unit}")


def main() -> None:
    task = load_task(ROOT / "specs" / "dubins_1000" / "task.toml")
    K = task.steps
    ctrl = build_controller_for(task, 0)
    te, ne = TorchEngine(task.dynamics(), ctrl, K), NumbaEngine(task.dynamics(), ctrl, K)
    theta = te.get_theta()
    s0 = torch.zeros(1, 2, dtype=torch.float64)
    print(f"dubins K = {K}, [3,20,2] tanh, batch 1 (numba kernels ready in {ne.compile_s:.1f} s)")
    row("no-grad rollout", best(lambda: te.simulate(theta, s0), 3), best(lambda: ne.simulate(theta, s0)), K)
    _, acts = ne.simulate(theta, s0)
    rng = np.random.default_rng(0)
    T = np.sort(rng.choice(np.arange(1, 801), 10, replace=False))
    T[-1] = 800
    cot = torch.zeros(1, K + 1, 2, dtype=torch.float64)
    cot[0, 800] = torch.tensor([1.0, -0.5])
    live = torch.as_tensor(live_steps(T, K))[None]
    row("critical sampled gradient (k* = 800, N = 10)", best(lambda: te.vjp(theta, s0[0], acts[0], live, cot), 3),
        best(lambda: ne.vjp(theta, s0[0], acts[0], live, cot)), 800)
    G = torch.randn(1, K + 1, 2, dtype=torch.float64)
    full = torch.ones(1, K, dtype=torch.bool)
    row("full BPTT (Algorithm 2 step)", best(lambda: te.vjp(theta, s0[0], acts[0], full, G), 3),
        best(lambda: ne.vjp(theta, s0[0], acts[0], full, G)), K)
    subs = smooth_subsets(K, 200, rng)
    lives = torch.stack([torch.as_tensor(live_steps(S, K)) for S in subs])
    cots = []
    for S in subs:
        m = torch.zeros(K + 1, 1, dtype=torch.float64)
        m[S] = 1
        cots.append(G[0] * m)
    cots = torch.stack(cots)
    row("smooth gradient, M = 200 subsets", best(lambda: te.vjp(theta, s0[0], acts[0], lives, cots), 1),
        best(lambda: ne.vjp(theta, s0[0], acts[0], lives, cots)), K)

    task = load_task(ROOT / "specs" / "quad_landing" / "task.toml")
    ctrl = build_controller_for(task, 0)
    te, ne = TorchEngine(task.dynamics(), ctrl, task.steps), NumbaEngine(task.dynamics(), ctrl, task.steps)
    theta = te.get_theta()
    s0 = task.sample_initial(1000, 0)
    print(f"\nquad_landing K = {task.steps}, [8,20,20,10,4] tanh, batch 1000, {torch.get_num_threads()} threads")
    row("verification rollouts (batch 1000)", best(lambda: te.simulate(theta, s0), 1),
        best(lambda: ne.simulate(theta, s0), 2), task.steps * 1000)
    flops = 2 * sum(a * b for a, b in zip(ne.widths[:-1], ne.widths[1:]))
    t = best(lambda: ne.simulate(theta, s0), 2) / (task.steps * 1000)
    print(f"  controller: {flops} flops + {sum(ne.widths[1:-1])} tanh per trajectory-step -> "
          f"{flops / t / 1e9:.1f} GFlop/s sustained; 20x eager torch would need "
          f"{20 * flops / best(lambda: te.simulate(theta, s0), 1) * task.steps * 1000 / 1e9:.0f} GFlop/s")

    # Algorithm 1's two candidates: one after the other vs on two threads (quad12_hoops: 100 RK4
    # sub-steps per control step, so each rollout / VJP is heavy enough to pay for the threads)
    task = load_task(ROOT / "specs" / "quad12_hoops" / "task.toml")
    ctrl = build_controller_for(task, 0)
    ne = NumbaEngine(task.dynamics(), ctrl, task.steps)
    ta = ne.get_theta()
    tb = ta * 1.01
    s0 = task.train_states()[:1]
    K = task.steps
    live = torch.zeros(1, K, dtype=torch.bool)
    live[0, ::5] = True
    cot = torch.zeros(1, K + 1, len(task.states), dtype=torch.float64)
    cot[0, K] = 1.0

    def inner_step(paired: bool):
        pairs = ne.simulate_many([ta, tb], s0) if paired else [ne.simulate(ta, s0), ne.simulate(tb, s0)]
        jobs = [(th, s0[0], ac[0], live, cot, None) for th, (_, ac) in zip((ta, tb), pairs)]
        return ne.vjp_many(jobs) if paired else [ne.vjp(*job) for job in jobs]

    import numba
    print(f"\nquad12_hoops K = {K} (100 RK4 sub-steps per step), {numba.get_num_threads()} numba threads")
    row("two candidates: 2 rollouts + 2 VJPs", best(lambda: inner_step(False), 3), best(lambda: inner_step(True), 3))
    print("  (here 'torch' = the compiled kernels one after the other, 'fast' = on two threads)")


if __name__ == "__main__":
    main()
