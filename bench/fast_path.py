"""The compiled fast path against the eager torch engine, side by side in one process.

    python bench/fast_path.py [--repeat 5] [--markdown FILE] [--quick]

Tables:
  primitives  Dubins [3,20,2] at K = 1000, batch 1: no-grad rollout, sampled gradients (critical-
              style set, full BPTT, M = 200 smooth subsets); quad_landing batch-1000 rollouts.
              Both engines get the same calls: the first call (in this process, after the
              engine is built) and the best of `--repeat`; ratio = eager torch / compiled, best
              of `--repeat` each.
  pairing     Algorithm 1's two candidates of an inner step (2 rollouts + 2 VJPs), one after
              the other vs on two threads, per task; speed-up = sequential / paired (> 1: pairing pays).
  split       the rollout of every training state (each iteration's first call), on one thread
              vs its second half on the helper thread; the results are checked bit-identical.
  evaluator   the compiled exact/critical evaluator per trace (batch 1, random traces) on each
              shipped spec, beside the torch exact robustness.
  build       the kernels' build time in a fresh process: cold (empty STLSYNTH_CACHE and
              NUMBA_CACHE_DIR) and warm (the caches the cold process filled).
Targets (issue 7): rollout <= 1 us/step, sampled gradient <= 5 us/step, quad_landing batch
1000 >= 20x eager torch.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import benchlib as bl  # noqa: E402
from stlsynth.fast.engine import NumbaEngine  # noqa: E402
from stlsynth.task import load_task  # noqa: E402
from stlsynth.train.engine import TorchEngine  # noqa: E402
from stlsynth.train.run import build_controller_for  # noqa: E402
from stlsynth.train.sampling import live_steps, smooth_subsets  # noqa: E402

ROOT = bl.ROOT
PAIRING = "dubins_100,dubins_500,dubins_1000,multi_dubins10,quad_landing,quad12_hoops"
SPLIT = "quad_landing,quad12_hoops"  # the case studies with more than one training state
EVALUATOR = "dubins_10,dubins_1000,quad_landing,quad12_hoops,multi_dubins10,linear2d_noisy"

BUILD_CODE = """
import json, time
from pathlib import Path
from stlsynth.fast.engine import NumbaEngine
from stlsynth.fast.spec_engine import fast_critical
from stlsynth.semantics import compile_spec
from stlsynth.task import load_task
from stlsynth.train.run import build_controller_for
out = {}
for name in %r:
    task = load_task(Path(%r) / "specs" / name / "task.toml")
    t0 = time.perf_counter()
    NumbaEngine(task.dynamics(), build_controller_for(task, 0), task.steps)
    t1 = time.perf_counter()
    fast_critical(compile_spec(task.spec), task.states)
    out[name] = [t1 - t0, time.perf_counter() - t1]
print(json.dumps(out))
"""


def timings(fn, repeat: int) -> tuple[float, float]:
    """(first call, best of the next `repeat` calls)."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return first, best


def ms(x: float) -> str:
    return f"{1e3 * x:.3f} ms"


def primitives(repeat: int, table: bl.Table) -> None:
    task = load_task(ROOT / "specs" / "dubins_1000" / "task.toml")
    K = task.steps
    ctrl = build_controller_for(task, 0)
    te, ne = TorchEngine(task.dynamics(), ctrl, K), NumbaEngine(task.dynamics(), ctrl, K)
    theta = te.get_theta()
    s0 = torch.zeros(1, 2, dtype=torch.float64)

    def row(name, f_torch, f_fast, per, unit="us/step"):
        tt, tf = timings(f_torch, repeat), timings(f_fast, repeat)
        table.add(name, ms(tt[0]), ms(tt[1]), ms(tf[0]), ms(tf[1]), bl.ratio(tt[1], tf[1]),
                  f"{1e6 * tf[1] / per:.2f} {unit}")

    row("dubins K = 1000 no-grad rollout, batch 1", lambda: te.simulate(theta, s0), lambda: ne.simulate(theta, s0), K)
    _, acts = ne.simulate(theta, s0)
    rng = np.random.default_rng(0)
    T = np.sort(rng.choice(np.arange(1, 801), 10, replace=False))
    T[-1] = 800
    cot = torch.zeros(1, K + 1, 2, dtype=torch.float64)
    cot[0, 800] = torch.tensor([1.0, -0.5])
    live = torch.as_tensor(live_steps(T, K))[None]
    row("critical sampled gradient (k* = 800, N = 10)", lambda: te.vjp(theta, s0[0], acts[0], live, cot),
        lambda: ne.vjp(theta, s0[0], acts[0], live, cot), 800)
    G = torch.randn(1, K + 1, 2, dtype=torch.float64)
    full = torch.ones(1, K, dtype=torch.bool)
    row("full BPTT (Algorithm 2 step)", lambda: te.vjp(theta, s0[0], acts[0], full, G),
        lambda: ne.vjp(theta, s0[0], acts[0], full, G), K)
    subs = smooth_subsets(K, 200, rng)
    lives = torch.stack([torch.as_tensor(live_steps(S, K)) for S in subs])
    cots = []
    for S in subs:
        m = torch.zeros(K + 1, 1, dtype=torch.float64)
        m[S] = 1
        cots.append(G[0] * m)
    cots = torch.stack(cots)
    row("smooth gradient, M = 200 subsets", lambda: te.vjp(theta, s0[0], acts[0], lives, cots),
        lambda: ne.vjp(theta, s0[0], acts[0], lives, cots), K)

    task = load_task(ROOT / "specs" / "quad_landing" / "task.toml")
    ctrl = build_controller_for(task, 0)
    te, ne = TorchEngine(task.dynamics(), ctrl, task.steps), NumbaEngine(task.dynamics(), ctrl, task.steps)
    theta = te.get_theta()
    s0 = task.sample_initial(1000, 0)
    tt, tf = timings(lambda: te.simulate(theta, s0), repeat), timings(lambda: ne.simulate(theta, s0), repeat)
    steps = task.steps * 1000
    table.add("quad_landing rollouts, batch 1000", ms(tt[0]), ms(tt[1]), ms(tf[0]), ms(tf[1]), bl.ratio(tt[1], tf[1]),
              f"{1e6 * tf[1] / steps:.2f} us per trajectory-step (torch {1e6 * tt[1] / steps:.2f})")
    flops = 2 * sum(a * b for a, b in zip(ne.widths[:-1], ne.widths[1:]))
    table.add(f"  controller: {flops} flops + {sum(ne.widths[1:-1])} tanh per trajectory-step", "", "", "", "",
              "", f"{flops * steps / tf[1] / 1e9:.1f} GFlop/s sustained (20x torch would need "
              f"{20 * flops * steps / tt[1] / 1e9:.0f})")


def pairing(tasks: list[str], repeat: int, table: bl.Table) -> None:
    for name in tasks:
        task = load_task(ROOT / "specs" / name / "task.toml")
        ne = NumbaEngine(task.dynamics(), build_controller_for(task, 0), task.steps)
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

        decides = ne._paired()
        ne._paired = lambda: True  # measure the paired path whatever the engine would decide
        seq, par = timings(lambda: inner_step(False), repeat), timings(lambda: inner_step(True), repeat)
        table.add(name, ms(seq[1]), ms(par[1]), f"{seq[1] / par[1]:.2f}", ms(ne.rollout_s),
                  "yes" if decides else "no")


def split(tasks: list[str], repeat: int, table: bl.Table) -> None:
    for name in tasks:
        task = load_task(ROOT / "specs" / name / "task.toml")
        ne = NumbaEngine(task.dynamics(), build_controller_for(task, 0), task.steps)
        theta, S0 = ne.get_theta(), task.train_states()
        decides = ne._paired()
        ne._paired = lambda: False
        one = timings(lambda: ne.simulate(theta, S0), repeat)
        ref = ne.simulate(theta, S0)
        ne._paired = lambda: True  # the split path whatever the engine would decide
        two = timings(lambda: ne.simulate(theta, S0), repeat)
        got = ne.simulate(theta, S0)
        same = all(torch.equal(a, b) for a, b in zip(ref, got))
        table.add(name, S0.shape[0], ms(one[1]), ms(two[1]), f"{one[1] / two[1]:.2f}", "yes" if same else "NO",
                  "yes" if decides else "no")


def evaluator(tasks: list[str], repeat: int, table: bl.Table) -> None:
    from stlsynth.fast.spec_engine import fast_critical
    from stlsynth.semantics import compile_spec, robustness
    rng = np.random.default_rng(0)
    for name in tasks:
        task = load_task(ROOT / "specs" / name / "task.toml")
        cs = compile_spec(task.spec)
        fast = fast_critical(cs, task.states)
        X = rng.normal(0.0, 3.0, size=(1, cs.horizon + 1, len(task.states)))
        tf = timings(lambda: fast(X), repeat)
        tt = timings(lambda: robustness(cs, torch.as_tensor(X), task.states), repeat)
        table.add(name, cs.horizon, len(cs.predicates), ms(tf[1]), ms(tt[1]), bl.ratio(tt[1], tf[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="timed calls per side after the first (default 5)")
    ap.add_argument("--pairing-tasks", default=PAIRING)
    ap.add_argument("--split-tasks", default=SPLIT)
    ap.add_argument("--evaluator-tasks", default=EVALUATOR)
    ap.add_argument("--build-tasks", default="dubins_1000,quad_landing")
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--quick", action="store_true", help="2 repeats, dubins_100 only for pairing / evaluator / build, quad12_hoops for split")
    args = ap.parse_args()
    if args.quick:
        args.repeat, args.pairing_tasks, args.evaluator_tasks, args.build_tasks = 2, "dubins_100", "dubins_100", \
            "dubins_100"
        args.split_tasks = "quad12_hoops"
    import numba
    threads = torch.get_num_threads()
    head = bl.header("bench/fast_path.py", [
        f"torch {threads} thread(s), numba {numba.get_num_threads()} thread(s), float64; every side: first call, "
        f"then best of {args.repeat} calls; kernels loaded from the cache as found (see the build table)"
        + (" (--quick)" if args.quick else "")], threads)
    tables = []
    t = bl.Table([f"Primitives: eager torch vs compiled (numba), first call and best of {args.repeat} each; "
                  f"ratio = torch best / compiled best"],
                 ["primitive", "torch first", f"torch best of {args.repeat}", "compiled first",
                  f"compiled best of {args.repeat}", "ratio", "per step (compiled best)"])
    primitives(args.repeat, t)
    tables.append(t.show())
    t = bl.Table([f"Pairing Algorithm 1's two candidates (2 rollouts + 2 VJPs, seed-0 weights, every 5th step "
                  f"live), best of {args.repeat}; speed-up = sequential / paired (> 1: pairing pays); "
                  f"'engine pairs' = what the engine decides from its timed start-up rollout"],
                 ["task", "sequential", "paired (two threads)", "speed-up sequential / paired", "timed rollout",
                  "engine pairs"])
    pairing(args.pairing_tasks.split(","), args.repeat, t)
    tables.append(t.show())
    t = bl.Table([f"Every training state's rollout (seed-0 weights), one thread vs split over two, best of "
                  f"{args.repeat}; speed-up = one / split; 'engine splits' as 'engine pairs' above"],
                 ["task", "training states", "one thread", "split (two threads)", "speed-up one / split",
                  "bit-identical", "engine splits"])
    split(args.split_tasks.split(","), args.repeat, t)
    tables.append(t.show())
    t = bl.Table([f"Compiled exact/critical evaluator, batch 1, random N(0, 3^2) traces, best of {args.repeat}; "
                  f"ratio = torch exact / compiled"],
                 ["spec (task)", "horizon", "predicates", "compiled per trace", "torch exact per trace", "ratio"])
    evaluator(args.evaluator_tasks.split(","), args.repeat, t)
    tables.append(t.show())
    names = args.build_tasks.split(",")
    res = bl.cold_warm(BUILD_CODE % (names, str(ROOT)), threads)
    t = bl.Table(["Kernel build in a fresh process: cold = empty STLSYNTH_CACHE and NUMBA_CACHE_DIR, warm = the "
                  "caches the cold process filled; process = the whole child process (imports included)"],
                 ["task", "engine build cold", "engine build warm", "evaluator build cold", "evaluator build warm"])
    for name in names:
        c, w = res["cold"][name], res["warm"][name]
        t.add(name, f"{c[0]:.2f} s", f"{w[0]:.2f} s", f"{c[1]:.2f} s", f"{w[1]:.2f} s")
    t.add("(process)", f"{res['cold']['wall_s']:.2f} s", f"{res['warm']['wall_s']:.2f} s", "", "")
    tables.append(t.show())
    bl.write_markdown(args.markdown, head, tables)


if __name__ == "__main__":
    main()
