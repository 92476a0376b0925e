"""Find a feasibility witness for a zoo task, independently of stlsynth's trainer.

A witness shows that a task can be satisfied at all, so a failure of `stlsynth train` on it is
the trainer's failure, not an impossible task.  Two kinds:

* `open_loop` (point initial sets, or per training state): one free action sequence per training
  initial state, optimised by Adam on the LB4TL robustness with its sharpness annealed from soft
  (b = 0.5, every step gets gradient) to sharp (b = 50, the bound tightens).  Written as
  `witness/trajectory_NNNN.csv` (`k`, states, actions: the format of `stlsynth simulate --csv`,
  so `stlsynth monitor` reads it; the actions replay through the model to the same states).
* `mlp` (box initial sets): the task's own MLP architecture, trained the same way on the
  training states plus fresh uniform draws from the box every step; written as
  `witness/controller.json` (stlsynth's export JSON: `stlsynth simulate TASK --weights ...`).

Either way `witness/witness.json` records the exact robustness per training state, the method,
seed and steps.  Run:  python specs/zoo/make_witness.py specs/zoo/NAME/task.toml --kind open_loop
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from stlsynth.dynamics.controller import build_controller
from stlsynth.dynamics.rollout import rollout
from stlsynth.export import to_json
from stlsynth.semantics import robustness
from stlsynth.task import load_task


class PerStateOpenLoop(torch.nn.Module):
    """One free action sequence per initial state (row b of the batch uses sequence b)."""

    def __init__(self, batch: int, steps: int, n_action: int, std: float, gen: torch.Generator):
        super().__init__()
        self.actions = torch.nn.Parameter(std * torch.randn(batch, steps, n_action, generator=gen,
                                                            dtype=torch.float64))

    def forward(self, s: torch.Tensor, k: int) -> torch.Tensor:
        return self.actions[:, k]


def read_actions(path: Path, task) -> torch.Tensor:
    """The action columns of a CSV (one row per step, at least K rows) as [K, m]."""
    import csv
    rows = [r for r in csv.DictReader(path.read_text().splitlines()) if r[task.model.actions[0]] != ""]
    return torch.tensor([[float(r[a]) for a in task.model.actions] for r in rows[:task.steps]],
                        dtype=torch.float64)


def exact(task, cs, ctrl, s0) -> torch.Tensor:
    with torch.no_grad():
        states, _ = rollout(task.dynamics(), ctrl, s0, task.steps)
        return robustness(cs, states, task.states)


def optimise(task, kind: str, seed: int, iters: int, lr: float, margin: float, batch: int,
             log_every: int, init_actions: Path | None = None) -> tuple[torch.nn.Module, dict]:
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    cs = task.compiled_spec()
    dyn = task.dynamics()
    s_train = task.train_states(seed)
    n, m = len(task.states), len(task.model.actions)
    if kind == "open_loop":
        ctrl = PerStateOpenLoop(len(s_train), task.steps, m, 0.1, gen)
        if init_actions is not None:  # a warm start (e.g. actions that follow a hand-drawn path)
            with torch.no_grad():
                ctrl.actions.copy_(read_actions(init_actions, task).expand_as(ctrl.actions))
    else:
        cfg = task.config.controller.model_copy(update={"init_std": 0.3})
        ctrl = build_controller(cfg, n, m, task.steps, seed)
    opt = torch.optim.Adam(ctrl.parameters(), lr=lr)
    best, best_rob, t0 = None, -math.inf, time.perf_counter()
    it = 0
    for it in range(iters + 1):
        if it % 10 == 0 or it == iters:  # judge the current parameters before stepping on
            r = float(exact(task, cs, ctrl, s_train).min())
            if r > best_rob:
                best_rob, best = r, {k: v.detach().clone() for k, v in ctrl.state_dict().items()}
            if log_every and it % log_every == 0:
                print(f"it {it}: exact {r:.4f} best {best_rob:.4f}", flush=True)
            if best_rob >= margin or it == iters:
                break
        b = 0.5 * (100.0 ** (it / max(1, iters - 1)))  # 0.5 -> 50, geometric
        s0 = s_train
        if kind == "mlp":
            s0 = torch.cat([s_train, task.sample_initial(batch, seed * 100003 + it)])
        states, _ = rollout(dyn, ctrl, s0, task.steps)
        rob = robustness(cs, states, task.states, semantics="lb4tl", b=b)
        loss = -torch.clamp(rob, max=margin).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(ctrl.parameters(), 10.0)
        opt.step()
    ctrl.load_state_dict(best)
    info = {"iterations": it, "seconds": round(time.perf_counter() - t0, 1)}
    return ctrl, info


def write(task, kind: str, ctrl, info: dict, seed: int, out: Path) -> dict:
    cs = task.compiled_spec()
    s_train = task.train_states(seed)
    out.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        states, actions = rollout(task.dynamics(), ctrl, s_train, task.steps)
        rob = robustness(cs, states, task.states)
    record = {"kind": kind, "seed": seed, "robustness": [float(r) for r in rob],
              "min_robustness": float(rob.min()), **info,
              "method": "specs/zoo/make_witness.py (Adam on LB4TL, b annealed 0.5 -> 50)"}
    if info.get("warm_start") and info["iterations"] == 0:
        record["method"] = f"the warm start {info['warm_start']} as is (it already had the margin)"
    if kind == "open_loop":
        header = ["k", *task.states, *task.model.actions]
        for b in range(states.shape[0]):
            rows = [",".join(header)]
            for k in range(states.shape[1]):
                acts = [repr(float(a)) for a in actions[b, k]] if k < actions.shape[1] else [""] * actions.shape[2]
                rows.append(",".join([str(k), *(repr(float(v)) for v in states[b, k]), *acts]))
            (out / f"trajectory_{b:04d}.csv").write_text("\n".join(rows) + "\n")
    else:
        (out / "controller.json").write_text(json.dumps(to_json(ctrl, task)) + "\n")
        samples = task.sample_initial(1000, seed + 7919)
        r = exact(task, cs, ctrl, samples)
        record["box_samples"] = {"n": 1000, "satisfied": int((r > 0).sum()),
                                 "min_robustness": float(r.min())}
    (out / "witness.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("task", type=Path)
    ap.add_argument("--kind", choices=["open_loop", "mlp"], default="open_loop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iters", type=int, default=2000)
    ap.add_argument("--lr", type=float, default=0.05)
    ap.add_argument("--margin", type=float, default=0.2, help="stop once every state has this robustness")
    ap.add_argument("--batch", type=int, default=32, help="box draws per step (mlp)")
    ap.add_argument("--log-every", type=int, default=100)
    ap.add_argument("--init-actions", type=Path, help="open_loop: start from these actions (a CSV)")
    ap.add_argument("--out", type=Path, help="default: witness/ beside the task")
    args = ap.parse_args()
    torch.set_num_threads(1)
    task = load_task(args.task)
    ctrl, info = optimise(task, args.kind, args.seed, args.iters, args.lr, args.margin, args.batch,
                          args.log_every, args.init_actions)
    if args.init_actions is not None:
        info["warm_start"] = str(args.init_actions)
    rec = write(task, args.kind, ctrl, info, args.seed, args.out or args.task.parent / "witness")
    print(json.dumps({k: v for k, v in rec.items() if k != "robustness"}))


if __name__ == "__main__":
    main()
