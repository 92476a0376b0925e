"""The warm start: plan open loop, imitate the plans, climb the smooth objective in closed loop.

Why: from random weights, greedy ascent of the critical predicate (Algorithm 1) settles in local
optima of a saturated controller (docs/results.md: a pendulum parked at its static balance, a
key-door task creeping at full speed past the door).  A free action sequence per training state
is a far easier problem, without the controller's Jacobians: the plans find the *shape* of a
satisfying behaviour, and the controller is then taught it.  This is trajectory optimisation
followed by imitation (as in guided policy search); Algorithm 1 takes over from the result.

Three named steps on one smooth objective::

    J_b(s) = mean_i min(LB4TL_b(s_i), margin)          (i over the training states)

1. `plan`:   one action sequence a_i[0..K-1] per training state s_i, Adam on J_b with the
             sharpness annealed geometrically from soft (b_0: every step gets gradient far from
             satisfaction) to the task's b (the bound tightens near it).
2. `imitate`: least squares of pi_theta(s_i[k], k) against a_i[k] on the planned states.
3. `climb`:  Adam on J_b, at the task's b, through the closed loop s[k+1] = f(s[k], pi_theta(s[k], k))
             from the training states and, for an initial box, fresh draws from it every step.
             The imitation is near the plans, so the climb is sharp from the start (annealed
             from b_0, it left nested_sequence seed 1 at -2.23 after 500 steps; sharp: 0.0027
             after 90).

b_0 = sharpness / spread and margin = margin_fraction * spread, where spread is the standard
deviation of the predicates' values along the first plan's rollout: both in the user's units.
The result is the best weights seen by the exact robustness (min over the training states),
the random initial weights included, so a warm start never hands Algorithm 1 worse weights than
it had.  Pure torch (any device); the compiled engine is Algorithm 1's.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch.nn.utils import parameters_to_vector

from ..config import WarmStart
from ..dynamics.controller import MLPController
from ..dynamics.rollout import rollout
from ..semantics import CompiledSpec, robustness
from ..task import Task
from .objectives import predicate_spread

CHECK_EVERY = 10  # steps between exact evaluations (the early stop and the best iterate)
PLAN_PATIENCE = 100  # plan steps without a better plan after which satisfying plans are final
MIN_PLAN_STEPS = 400  # a budget that allows fewer plan steps than this skips the warm start


def affordable(settings, steps: int) -> bool:
    """Whether `[train.warm_start]`'s budget allows MIN_PLAN_STEPS plan steps at horizon `steps`
    (with budget 240000: K <= 600; longer horizons cost minutes per stage in eager torch)."""
    return settings.budget // max(1, steps) >= MIN_PLAN_STEPS


@dataclass
class WarmStartResult:
    """What the warm start did, for the progress line, report.json and the checkpoint."""

    theta: torch.Tensor
    robustness: float          # exact min over the training states of `theta`
    initial_robustness: float  # ... of the weights it started from
    stages: dict = field(default_factory=dict)  # stage -> {steps, robustness, seconds}
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"robustness": self.robustness, "initial_robustness": self.initial_robustness,
                "seconds": round(self.seconds, 3), "stages": self.stages}


class _Plans(torch.nn.Module):
    """One free action sequence per initial state: row i of the batch reads sequence i."""

    def __init__(self, actions: torch.Tensor):
        super().__init__()
        self.actions = torch.nn.Parameter(actions)

    def forward(self, s: torch.Tensor, k: int) -> torch.Tensor:
        return self.actions[:, k]


def _anneal(b0: float, b1: float, i: int, n: int) -> float:
    """Geometric from b0 (i = 0) to b1 (i = n - 1)."""
    if n <= 1 or b0 >= b1:
        return b1
    return b0 * (b1 / b0) ** (i / (n - 1))


@dataclass
class _Best:
    rho: float
    theta: torch.Tensor


@dataclass
class _Problem:
    """What the three steps share: the task's pieces, the objective's scales, the clock."""

    task: Task
    cs: CompiledSpec
    dyn: object
    S0: torch.Tensor
    cfg: WarmStart
    b: float
    seed: int
    deadline: float | None
    b0: float = 0.0
    margin: float = 0.0

    @property
    def K(self) -> int:
        return self.task.steps

    def exact(self, ctrl, s0=None) -> float:
        """Exact min robustness over the training states (or `s0`)."""
        with torch.no_grad():
            states, _ = rollout(self.dyn, ctrl, self.S0 if s0 is None else s0, self.K)
            return float(robustness(self.cs, states, self.task.states).min())

    def objective(self, states, b: float) -> torch.Tensor:
        """-J_b of the rollouts `states`."""
        rob = robustness(self.cs, states, self.task.states, semantics="lb4tl", b=b)
        return -torch.clamp(rob, max=self.margin).mean()

    def steps(self, wanted: int) -> int:
        """`wanted` steps, within the budget of simulated plant steps."""
        return min(wanted, self.cfg.budget // max(1, self.K))

    def late(self) -> bool:
        return self.deadline is not None and time.time() > self.deadline


def plan(p: _Problem, gen: torch.Generator) -> tuple[torch.Tensor, dict]:
    """Step 1: the best action sequences [N, K, m] found (exact robustness), and the stage record.
    Also sets the objective's scales from the first plans' rollout."""
    t = time.perf_counter()
    m = len(p.task.model.actions)
    init = p.cfg.plan_init_std * torch.randn(len(p.S0), p.K, m, generator=gen, dtype=p.S0.dtype)
    plans = _Plans(init.to(p.S0.device))
    with torch.no_grad():
        first, _ = rollout(p.dyn, plans, p.S0, p.K)
    spread = predicate_spread(p.cs, p.task.states, first)
    p.b0 = min(p.b, p.cfg.sharpness / spread) if spread > 0 else p.b
    p.margin = p.cfg.margin_fraction * spread if spread > 0 else 0.0
    opt = torch.optim.Adam(plans.parameters(), lr=p.cfg.plan_lr)
    best_rho, best, steps, n = -math.inf, plans.actions.detach().clone(), 0, p.steps(p.cfg.plan_steps)
    since = 0  # steps since the best plans improved
    for i in range(n + 1):
        if i % CHECK_EVERY == 0 or i == n:
            r = p.exact(plans)
            since = 0 if r > best_rho else since + CHECK_EVERY
            if r > best_rho:
                best_rho, best = r, plans.actions.detach().clone()
            # done at the margin, or satisfied and no longer improving (the margin may be out of reach)
            if best_rho >= p.margin or (best_rho > 0 and since >= PLAN_PATIENCE) or i == n or p.late():
                break
        states, _ = rollout(p.dyn, plans, p.S0, p.K)
        loss = p.objective(states, _anneal(p.b0, p.b, i, n))
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps = i + 1
    return best, {"steps": steps, "robustness": best_rho, "seconds": round(time.perf_counter() - t, 3)}


def imitate(p: _Problem, ctrl: torch.nn.Module, plans: torch.Tensor) -> dict:
    """Step 2: fit `ctrl` (in place) to the plans' actions at the plans' states and times."""
    t = time.perf_counter()
    with torch.no_grad():
        planned, actions = rollout(p.dyn, _Plans(plans), p.S0, p.K)
    X = planned[:, :p.K]
    opt = torch.optim.Adam(ctrl.parameters(), lr=p.cfg.lr)
    steps = 0
    for i in range(p.cfg.imitate_steps):
        if i % CHECK_EVERY == 0 and p.late():
            break
        pred = (ctrl.forward_steps(X) if isinstance(ctrl, MLPController)
                else torch.stack([ctrl(X[:, k], k) for k in range(p.K)], 1))
        loss = ((pred - actions) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps = i + 1
    return {"steps": steps, "robustness": p.exact(ctrl), "seconds": round(time.perf_counter() - t, 3)}


def climb(p: _Problem, ctrl: torch.nn.Module, keep: Callable[[torch.nn.Module, float], None]) -> dict:
    """Step 3: Adam on J_b through the closed loop at the task's b (in place); `keep(ctrl, rho)` at every check.
    Stops once the training states satisfy."""
    t = time.perf_counter()
    opt = torch.optim.Adam(ctrl.parameters(), lr=p.cfg.lr)
    box = len(p.S0) > 1 and p.cfg.draws > 0
    steps, best, n = 0, -math.inf, p.steps(p.cfg.climb_steps)
    for i in range(n + 1):
        if i % CHECK_EVERY == 0 or i == n:
            r = p.exact(ctrl)
            keep(ctrl, r)
            best = max(best, r)
            if r > 0.0 or i == n or p.late():
                break
        s0 = p.S0
        if box:
            draws = p.task.sample_initial(p.cfg.draws, p.seed * 100003 + i, p.S0.dtype)
            s0 = torch.cat([p.S0, draws.to(p.S0.device)])
        states, _ = rollout(p.dyn, ctrl, s0, p.K)
        loss = p.objective(states, p.b)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(ctrl.parameters(), p.cfg.clip)
        opt.step()
        steps = i + 1
    return {"steps": steps, "robustness": best, "seconds": round(time.perf_counter() - t, 3)}


def warm_start(task, controller: torch.nn.Module, S0: torch.Tensor, settings, b: float, seed: int,
               say: Callable[[str], None] | None = None, deadline: float | None = None) -> WarmStartResult:
    """Run the three steps from `controller`'s weights (left unchanged); `settings` is
    `[train.warm_start]`, `b` the task's LB4TL sharpness; past `deadline` (time.time()) each
    step stops where it is (the time limit of the run)."""
    t_start = time.perf_counter()
    p = _Problem(task, task.compiled_spec(), task.dynamics(), S0, settings, b, seed, deadline)
    ctrl = copy.deepcopy(controller)
    theta0 = parameters_to_vector(ctrl.parameters()).detach().clone()
    rho0 = p.exact(ctrl)
    best = _Best(rho0, theta0)

    def keep(c: torch.nn.Module, rho: float) -> None:
        if rho > best.rho:
            best.rho, best.theta = rho, parameters_to_vector(c.parameters()).detach().clone()

    def tell(line: str) -> None:
        if say is not None:
            say(line)

    stages: dict = {}
    plans, stages["plan"] = plan(p, torch.Generator().manual_seed(seed))
    tell(f"warm start: plan (one action sequence per training state) reached robustness "
         f"{stages['plan']['robustness']:.4g} in {stages['plan']['steps']} steps")
    stages["imitate"] = imitate(p, ctrl, plans)
    keep(ctrl, stages["imitate"]["robustness"])
    tell(f"warm start: imitate (the controller fitted to the plans) gives robustness "
         f"{stages['imitate']['robustness']:.4g} in closed loop")
    stages["climb"] = climb(p, ctrl, keep)
    tell(f"warm start: climb (closed loop) reached robustness {stages['climb']['robustness']:.4g} in "
         f"{stages['climb']['steps']} steps; Algorithm 1 goes on from the best weights, robustness "
         f"{best.rho:.4g} (the weights before the warm start: {rho0:.4g})")
    return WarmStartResult(best.theta.clone(), best.rho, rho0, stages, time.perf_counter() - t_start)
