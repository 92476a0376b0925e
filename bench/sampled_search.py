"""The warm start's sampled search alone, on zoo tasks: does it find satisfying plans?

    python bench/sampled_search.py --tasks two_doors,pendulum_swingup --seeds 0-7
    python bench/sampled_search.py --tasks two_doors --seeds 0-7 --set sample_rows=256

For each (task, seed): the cross-entropy search (`warmstart.sample`, at the objective's scale
that `plan` sets first), then the sharp gradient plan from its sequences (`_plan_at`), as the
warm start runs them where no gradient plan satisfies; here they run whatever the gradient plans
would have reached, so a seed's row says what the search finds, not whether a run needs it.
Prints one row per seed (the search's robustness, the refined plan's, iterations, restarts,
seconds of each) and the count of seeds whose sequences satisfy.  `--set KEY=VALUE` overrides
a `[train.warm_start]` key (e.g. sample_rows, sample_steps, sample_knots).  `--stage plan` runs
the warm start's whole first step instead (`warmstart.plan`: the gradient plans at both scales,
then, where none satisfies, the search and the refinement), within the task's budget, and
prints its record.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent


def seeds_of(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def probe(name: str, seeds: list[int], overrides: dict[str, str], stage: str) -> tuple[int, int, int]:
    from stlsynth.task import load_task
    from stlsynth.train import warmstart as ws
    task = load_task(ROOT / "specs" / "zoo" / name / "task.toml")
    base = task.config.train.warm_start
    cfg = type(base).model_validate({**base.model_dump(), **overrides})  # validated, "false" a bool
    plans = ws.plan_engine(task, torch.float64, "cpu", "auto")
    found = refined = 0
    for seed in seeds:
        p = ws._Problem(task, task.compiled_spec(), plans, None, task.train_states(seed), cfg,
                        task.config.train.b, seed, None)
        gen = torch.Generator().manual_seed(seed)
        if stage == "plan":
            t = time.perf_counter()
            record = ws.plan(p, gen)[3]
            found += record.get("sample", {}).get("robustness", -math.inf) > 0
            refined += record["robustness"] > 0
            print(f"{name:18s} seed {seed:4d}  plan {record['robustness']:9.4f}  "
                  f"{time.perf_counter() - t:6.1f} s  {json.dumps(record)}", flush=True)
            continue
        init = cfg.plan_init_std * torch.randn(len(p.P0), p.K * len(task.model.actions), generator=gen,
                                               dtype=p.P0.dtype)
        states, _ = ws._rollouts(p.plans, init, p.P0)
        spread = ws.predicate_spread(p.cs, task.states, states)  # the first scale plan() tries
        p.b0 = min(p.b, cfg.sharpness / spread) if spread > 0 else p.b
        p.margin = cfg.margin_fraction * spread
        t = time.perf_counter()
        sequences, _, record = ws.sample(p, gen)
        t_sample = time.perf_counter() - t
        rho = ws._plan_at(p, sequences, p.b, p.margin)[0]
        t_refine = time.perf_counter() - t - t_sample
        found += record["robustness"] > 0
        refined += rho > 0
        print(f"{name:18s} seed {seed:4d}  sampled {record['robustness']:9.4f}  refined {rho:9.4f}  "
              f"iterations {record['steps']:4d}  restarts {record['restarts']:3d}  "
              f"{t_sample:6.1f} s + {t_refine:5.1f} s", flush=True)
    return found, refined, len(seeds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="two_doors,pendulum_swingup,cartpole_balance,patrol_500")
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--stage", choices=["sample", "plan"], default="sample",
                    help="sample: the search and its refinement alone; plan: the whole plan step")
    args = ap.parse_args()
    overrides = dict(a.split("=", 1) for a in args.set)
    for name in args.tasks.split(","):
        found, refined, n = probe(name, seeds_of(args.seeds), overrides, args.stage)
        print(f"{name}: sequences satisfy from {found}/{n} seeds, refined plans from {refined}/{n}"
              + (f" ({', '.join(args.set)})" if args.set else ""))


if __name__ == "__main__":
    main()
