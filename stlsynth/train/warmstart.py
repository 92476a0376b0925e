"""The warm start: plan open loop, imitate the plans, climb the smooth objective in closed loop.

Why: from random weights, greedy ascent of the critical predicate (Algorithm 1) settles in local
optima of a saturated controller (docs/results.md: a pendulum parked at its static balance, a
key-door task creeping at full speed past the door).  A free action sequence per training state
is a far easier problem, without the controller's Jacobians: the plans find the *shape* of a
satisfying behaviour, and the controller is then taught it.  This is trajectory optimisation
followed by imitation (as in guided policy search); Algorithm 1 takes over from the result.

Five named steps on one smooth objective::

    J_b(s) = mean_i min(LB4TL_b(s_i), margin)          (i over the training states)

1. `plan`:   one action sequence a_i[0..K-1] per training state s_i, Adam on J_b with the
             sharpness annealed geometrically from soft (b_0: every step gets gradient far from
             satisfaction) to the task's b (the bound tightens near it); with `calm_steps`,
             `calm`: the satisfying plans' effort lowered, most of their robustness kept.
2. `imitate`: least squares of pi_theta(s_i[k], k) against a_i[k] on the planned states (with
             `track_steps`, `track`: the closed loop pulled toward the plans' states).
3. `climb`:  Adam on J_b, at the task's b, through the closed loop s[k+1] = f(s[k], pi_theta(s[k], k))
             from the training states and, for an initial box, fresh draws from it every step.
             The imitation is near the plans, so the climb is sharp from the start (annealed
             from b_0, it left nested_sequence seed 1 at -2.23 after 500 steps; sharp: 0.0027
             after 90).  With `curriculum`, when the climb did not satisfy, `curriculum`: the
             climb again from the fit, on the first k steps of the trace, k growing (an unstable
             plant learned a few steps at a time).
4. `teach`:  where the plans satisfied but the fit and its climbs did not, the fit goes on with
             a time-varying LQR teacher's actions along its noisy rollouts near the plans added
             to its data, then the climb from that fit.
5. `search`: where neither the plans nor anything fitted to them satisfied, a cross-entropy
             search over piecewise-linear sequences (`sample`), and the gradient plan again from
             its best, at a finer step (`refine_lr`); where those plans satisfy, steps 1b-4 again
             on them.  It runs last because it is the costliest step and often not needed:
             zoo cartpole_balance's plans never balance the pole, yet the curriculum climb from
             their fit does; before the fit, its search took 42 of the warm start's 67 s.

b_0 = sharpness / spread and margin = margin_fraction * spread, where spread is the standard
deviation of the predicates' values along the first plan's rollout: both in the user's units.
The result is the best weights seen by the exact robustness (min over the training states and
the run's validation states, the run's own test of satisfaction), the weights it started from
included, so a warm start never hands Algorithm 1 worse weights than
it had.  The plant runs on the run's engines (the compiled kernels where they apply: a plan
step of an RK4 pendulum, K = 120, went from 0.1 s in eager torch to a few ms), the spec's
LB4TL in torch.
"""

from __future__ import annotations

import copy
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from ..config import WarmStart
from ..dynamics.controller import MLPController, OpenLoopController
from ..dynamics.rollout import rollout
from ..semantics import CompiledSpec, robustness
from ..task import Task
from .engine import Engine
from .objectives import predicate_spread

CHECK_EVERY = 10  # steps between exact evaluations (the early stop and the best iterate)
PLAN_PATIENCE = 100  # plan steps without a better plan after which satisfying plans are final
MIN_PLAN_STEPS = 400  # a budget that allows fewer plan steps than this skips the warm start
FRESH_SEED = 7919  # imitate_from = "fresh": the fresh weights' seed is the warm start's seed + this
PLAN_DRAWS_SEED = 104729  # plan_draws: drawn with seed * 100003 + this (not the climb's draws)
ELITE = 0.1  # the sampled search's elite: this fraction of its rows, the most robust
COLLAPSE = 1e-3  # ... restarts a state's search when its spread falls below this x sample_std
TEACH_SEED = 15485863  # teach: its rollouts' noise is drawn with the warm start's seed + this
IMITATE_CHECK = 500  # teach: steps between closed-loop scores of the fit (the best scored is kept)
GAIN = 0.1  # ... progresses while some state's best rises by this x the objective's margin
# polish: steps between closed-loop scores of the fit.  The fit's closed loop is chaotic in its
# steps near a sharp optimum (zoo patrol_500 seed 100's best iterate, -0.053: its plan's fit
# scored -0.099 after 1000 steps, 0.027 after 5000, -0.086 after 20000; scored every 50 steps,
# 0.0075 after 200 and 0.155 after 700), so it is scored often and the best scored is kept
POLISH_CHECK = 50


def warm_seed(seed: int, iteration: int) -> int:
    """The seed of a run's warm start (its plans' first actions, fresh weights, climb draws) from
    the run's seed and the iteration it starts at: distinct across runs, where seed + iteration
    gave zoo seeds 0, 1 and 2, stalling at iterations 203, 202 and 201, the same plans and fresh
    weights.  Modulo the prime 2^31 - 1, so that the derived seeds (x 100003 + i) stay in range."""
    return (seed * 1_000_003 + iteration) % 2_147_483_647


def affordable(settings, steps: int) -> bool:
    """Whether `[train.warm_start]`'s budget allows MIN_PLAN_STEPS plan steps at horizon `steps`
    (with budget 240000: K <= 600; longer horizons cost minutes per stage in eager torch)."""
    return settings.budget // max(1, steps) >= MIN_PLAN_STEPS


@dataclass
class WarmStartResult:
    """What the warm start did, for the progress line, report.json and the checkpoint."""

    theta: torch.Tensor
    robustness: float          # exact min over the training (and validation) states of `theta`
    initial_robustness: float  # ... of the weights it started from
    stages: dict = field(default_factory=dict)  # stage -> {steps, robustness, seconds}
    seconds: float = 0.0
    trusted: bool = False      # trust_plan: the plans won, so `theta` is the warm start's own best

    def to_dict(self) -> dict:
        out = {"robustness": self.robustness, "initial_robustness": self.initial_robustness,
               "seconds": round(self.seconds, 3), "stages": self.stages}
        return {**out, "trusted": True} if self.trusted else out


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
    """What the three steps share: the task's pieces, the two engines, the objective's scales,
    the clock.  `plans` is an engine of an open-loop controller (one action sequence as its
    parameters), `closed` the trainer's engine of the MLP: both simulate without gradients and
    pull state cotangents back to their parameters (`Engine.vjp`), so the compiled kernels do
    the plant's part and torch only the spec's."""

    task: Task
    cs: CompiledSpec
    plans: Engine
    closed: Engine
    S0: torch.Tensor
    cfg: WarmStart
    b: float
    seed: int
    deadline: float | None
    b0: float = 0.0
    margin: float = 0.0
    V: torch.Tensor | None = None  # the run's validation states: the closed loop's score covers them
    # the states the plans start from: the training states, then plan_draws' draws (default S0)
    P0: torch.Tensor = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.P0 is None:
            self.P0 = self.S0

    @property
    def K(self) -> int:
        return self.task.steps

    @functools.cached_property
    def dynamics(self):
        """The plant in eager torch (the sampled search's batched rollouts, the teacher's Jacobians)."""
        return self.task.dynamics()

    def robustness(self, states: torch.Tensor) -> float:
        """Exact min robustness of `states` [B, K+1, n]."""
        return float(robustness(self.cs, states, self.task.states).min())

    def score(self, theta: torch.Tensor, states: torch.Tensor | None = None) -> float:
        """The closed loop's exact min robustness over the training states (`states`, their
        rollout, when the caller has it) and the validation states: the run's own test of
        satisfaction.  Scored on the training states alone, a fit of the five corners and centre
        of zoo nested_sequence's box satisfied them (0.18) while its validation states sat at
        -5.25, the climb stopped at once, and Algorithm 1 never recovered."""
        if states is None:
            states = self.closed.simulate(theta, self.S0)[0]
        rho = self.robustness(states)
        if self.V is not None and len(self.V):
            rho = min(rho, self.robustness(self.closed.simulate(theta, self.V)[0]))
        return rho

    def cotangent(self, states: torch.Tensor, b: float, margin: float | None = None,
                  known: int | None = None) -> torch.Tensor:
        """d(-J_b)/d states [B, K+1, n], with the cap `margin` (default: the problem's); with
        `known` = k, of the optimistic robustness of the first k steps (`semantics.robustness`)."""
        x = states.detach().clone().requires_grad_(True)
        rob = robustness(self.cs, x, self.task.states, semantics="lb4tl", b=b, known=known)
        loss = -torch.clamp(rob, max=self.margin if margin is None else margin).mean()
        if not loss.requires_grad:
            return torch.zeros_like(x)
        (g,) = torch.autograd.grad(loss, x)
        return g

    def pull(self, engine: Engine, theta, s0, actions, cot) -> torch.Tensor:
        """The parameter gradient of one trajectory's state cotangent [K+1, n]."""
        live = torch.ones(1, self.K, dtype=torch.bool, device=s0.device)
        return engine.vjp(theta, s0, actions, live, cot[None])

    @property
    def search_iterations(self) -> int:
        """The sampled search's iterations from the plans' states (`sample_iterations`)."""
        return sample_iterations(self.cfg, len(self.P0), self.K, self.dynamics.evaluations_per_step)

    def steps(self, wanted: int) -> int:
        """`wanted` steps, within the budget of simulated plant steps."""
        return min(wanted, self.cfg.budget // max(1, self.K))

    def late(self) -> bool:
        return self.deadline is not None and time.time() > self.deadline


def _load(ctrl: torch.nn.Module, theta: torch.Tensor) -> None:
    """Give `ctrl` the weights `theta`, a copy of them: `vector_to_parameters` makes the
    parameters views of the vector, so a fit's Adam steps would change `theta` in place (the
    weights a warm start began from were so overwritten by their own fit's, and handed back to
    Algorithm 1 as if unchanged where nothing beat them)."""
    vector_to_parameters(theta.detach().clone(), ctrl.parameters())


def _rollouts(engine: Engine, thetas: torch.Tensor, S0: torch.Tensor):
    """Trajectory i under parameters thetas[i] from S0[i]: states [N, K+1, n], actions [N, K, m]."""
    sims = [engine.simulate(thetas[i], S0[i:i + 1]) for i in range(len(S0))]
    return torch.cat([st for st, _ in sims]), torch.cat([a for _, a in sims])


def plan(p: _Problem, gen: torch.Generator, search: bool = True) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """Step 1: the best plans (parameters [N, K m]) found by exact robustness, their states and
    actions, and the stage record; with `search`, where no gradient plan satisfies, also the
    sampled search and its refinement (`search_plans`; the warm start runs that later, only where
    the fit of the gradient plans did not satisfy either).

    The objective's scale is not known in advance, so the plans are tried at two: the spread of
    the predicates' values along the first (small, random) actions' rollout, and the distance to
    satisfaction |rho| where that is larger, as where small actions barely move the plant (a
    pendulum: spread 0.002, rho -1.9).  Measured (plans of seeds 0 / 1, selection seeds): two_doors
    reached -0.47 / -0.50 at the spread's scale and -3.5 / -3.5 at |rho|'s; pendulum_swingup
    -1.88 / -0.74 at the spread's and -0.13 / -0.12 at |rho|'s.  The
    second try runs only when the first did not reach its margin; the scales set the objective's
    b_0 and margin for the climb too (those of the better plan)."""
    t = time.perf_counter()
    m = len(p.task.model.actions)
    init = p.cfg.plan_init_std * torch.randn(len(p.P0), p.K * m, generator=gen, dtype=p.P0.dtype)
    states, _ = _rollouts(p.plans, init.to(p.P0.device), p.P0)
    spread = predicate_spread(p.cs, p.task.states, states)
    scales = [spread]
    far = abs(p.robustness(states))
    if far > 2 * spread:
        scales.append(far)
    best: tuple | None = None
    steps = 0
    for scale in scales:
        b0 = min(p.b, p.cfg.sharpness / scale) if scale > 0 else p.b
        margin = p.cfg.margin_fraction * scale
        P = (init if best is None else p.cfg.plan_init_std * torch.randn(init.shape, generator=gen,
                                                                          dtype=init.dtype)).to(p.P0.device)
        found = _plan_at(p, P, b0, margin)
        steps += found[3]
        if best is None or found[0] > best[0]:
            best, p.b0, p.margin = found, b0, margin
        if best[0] >= margin or p.late():
            break
    assert best is not None
    rho, plans, (states, actions), _ = best
    record = {"steps": steps, "robustness": rho, "scales": len(scales), "seconds": round(time.perf_counter() - t, 3)}
    if not search:
        return plans, states, actions, record
    sequences, states, actions, searched = search_plans(p, gen, plans, states, actions)
    if not searched:
        return plans, states, actions, record
    return sequences, states, actions, {**record, "steps": steps + searched["refine_steps"],
                                        "robustness": searched["then"] if searched["then"] > 0.0 else rho, "sample": searched,
                                        "seconds": round(time.perf_counter() - t, 3)}


def search_plans(p: _Problem, gen: torch.Generator, plans: torch.Tensor, states: torch.Tensor,
                 actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """Step 1c, where the gradient plans (parameters `plans`, their `states` and `actions`) do
    not satisfy: the sampled search (`sample`), then per state the better of its sequence and the
    gradient plan, refined by the gradient plan.  Returns the plans then (the gradient plans
    unless the refined ones satisfy), their states and actions, and the record ({} where the
    search did not run: satisfying plans, no iteration within `sample_steps` and `sample_budget`,
    or past the deadline).

    The refinement is sharp from the start, as the sequences are near (two_doors seed 1: from
    -0.087 to 0.24 in 60 steps; annealed from soft, no step improved on -0.087), and at
    refine_lr, a tenth of plan_lr: Adam moves every action by about its step at once, which a
    long sequence near satisfaction does not survive (patrol_500, K = 500, seed 0: from the
    search's -2.03 to 0.23 at refine_lr; at plan_lr it ended at -0.47).  Only plans that satisfy
    replace the gradient plans: the cart-pole's, better but still fallen (-3.5 against -4.2 to
    -11), gave fits its curriculum climb could not take to balance (report seeds: 4/8 against
    8/8)."""
    if p.search_iterations == 0 or p.late():
        return plans, states, actions, {}
    planned = robustness(p.cs, states, p.task.states)  # per state
    if float(planned.min()) > 0.0:
        return plans, states, actions, {}
    t = time.perf_counter()
    sequences, sampled, record = sample(p, gen)
    mixed = torch.where((sampled > planned)[:, None], sequences, plans)
    found = _plan_at(p, mixed, p.b, p.margin, lr=p.cfg.refine_lr)
    # seconds: the search and the refinement
    record = {**record, "then": found[0], "refine_steps": found[3], "seconds": round(time.perf_counter() - t, 3)}
    if found[0] > 0.0:
        plans, (states, actions) = found[1], found[2]
    return plans, states, actions, record


class _Knots(torch.nn.Module):
    """Piecewise-linear open-loop actions, one sequence per batch row: `knots` [B, J, m] spread
    evenly over the K steps, the first at step 0 and the last at step K-1; step k takes

        a[k] = (1 - w) knots[j] + w knots[j+1],   t = k (J-1) / (K-1),  j = min(floor t, J-2),  w = t - j

    (the sampled search's few parameters per sequence).  Why linear, not constant pieces: a
    feedback controller fits a continuous sequence better (zoo selection seeds, the four tasks
    that ran the search, 1024 rows: 22/32 runs against 21/32 with constant pieces, two_doors 6/8
    against 5/8)."""

    def __init__(self, knots: torch.Tensor, K: int):
        super().__init__()
        self.knots, self.K = knots, K

    def forward(self, s: torch.Tensor, k: int) -> torch.Tensor:
        J = self.knots.shape[1]
        if J == 1:
            return self.knots[:, 0]
        t = k * (J - 1) / max(1, self.K - 1)
        j = min(int(t), J - 2)
        w = t - j
        return (1 - w) * self.knots[:, j] + w * self.knots[:, j + 1]


def _expand(knots: torch.Tensor, K: int) -> torch.Tensor:
    """The sequences of `knots` [N, J, m] (`_Knots`) as plans' parameters [N, K m] (OpenLoopController's)."""
    sequence = _Knots(knots, K)
    return torch.stack([sequence(knots, k) for k in range(K)], dim=1).reshape(len(knots), -1)


def sample(p: _Problem, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Step 1, where no gradient plan satisfied: the cross-entropy method, per planned state, over
    piecewise-linear sequences through `sample_knots` knots; returns the most robust sequence found for each
    state (plans' parameters [N, K m]), its exact robustness [N] and the record.

    Why: the gradient plans follow LB4TL's slope from small actions, and where that slope leads
    to a local optimum no step size leaves it (zoo pendulum_swingup: plans stuck at -0.24 for a
    thousand steps while a swing-up needs the torque's sign reversed twice; two_doors: -0.47,
    between the doors).  A population of whole sequences, scored by the exact robustness, needs
    no slope: the next population is drawn around the most robust tenth of the last; a state
    not done yet whose spread collapsed, or an unsatisfied one whose best stopped rising for
    `sample_patience` iterations, starts over from the first distribution.  A handful of
    knots keeps the search space small; the gradient plan then refines the best sequences
    step by step.  At most `sample_steps` iterations, fewer where `sample_budget` binds
    (`sample_iterations`).  `sample_rows` = 1024 rather than 256 (zoo selection seeds, the four tasks
    that ran the search: 21/32 runs against 20/32; two_doors' sequences satisfied from 7 of 8
    seeds against 3 of 8, the pendulum's from 8 against 7: bench/sampled_search.py)."""
    t = time.perf_counter()
    cfg, N, K = p.cfg, len(p.P0), p.K
    m, J, R = len(p.task.model.actions), min(cfg.sample_knots, K), cfg.sample_rows
    elite = max(2, int(ELITE * R))
    dtype, device = p.P0.dtype, p.P0.device
    dynamics = p.dynamics
    s0 = p.P0.repeat_interleave(R, dim=0)                   # row r of state i: i * R + r
    mean = torch.zeros(N, J, m, dtype=dtype, device=device)
    std = torch.full((N, J, m), cfg.sample_std, dtype=dtype, device=device)
    best_rho = torch.full((N,), -math.inf, dtype=dtype, device=device)
    best = mean.clone()
    since = torch.zeros(N, dtype=torch.long, device=device)  # iterations without progress, per state
    restarts = steps = 0
    rows = torch.arange(N, device=device)[:, None]
    for _ in range(p.search_iterations):
        if p.late():
            break
        noise = torch.randn((N, R, J, m), generator=gen, dtype=dtype).to(device)
        knots = mean[:, None] + std[:, None] * noise
        knots[:, 0] = best  # each state's best so far stays in the population
        with torch.no_grad():
            states, _ = rollout(dynamics, _Knots(knots.reshape(N * R, J, m), K), s0, K)
            # a diverged rollout's NaN would rank first in topk: it ranks last
            rho = robustness(p.cs, states, p.task.states).reshape(N, R).nan_to_num(nan=-math.inf)
        steps += 1
        top = rho.topk(elite, dim=1)
        gained = top.values[:, 0] > best_rho + GAIN * p.margin
        since = torch.where(gained, 0, since + 1)
        better = top.values[:, 0] > best_rho
        best_rho = torch.where(better, top.values[:, 0], best_rho)
        best[better] = knots[rows[:, 0], top.indices[:, 0]][better]
        chosen = knots[rows, top.indices]                    # [N, elite, J, m]
        mean, std = chosen.mean(dim=1), chosen.std(dim=1)
        done = (best_rho >= p.margin) | ((best_rho > 0) & (since >= cfg.sample_patience))
        if bool(done.all()):
            break
        # an unsatisfied state whose search collapsed or stopped progressing starts over
        again = ~done & ((std.amax(dim=(1, 2)) < COLLAPSE * cfg.sample_std) | (since >= cfg.sample_patience))
        if bool(again.any()):
            restarts += int(again.sum())
            mean[again], std[again], since[again] = 0.0, cfg.sample_std, 0
    return _expand(best, K), best_rho, {"steps": steps, "rows": R, "robustness": float(best_rho.min()),
                              "restarts": restarts, "seconds": round(time.perf_counter() - t, 3)}


def sample_iterations(cfg: WarmStart, states: int, K: int, per_step: int) -> int:
    """The sampled search's iterations within `sample_budget` plant evaluations: each iteration
    simulates `sample_rows` sequences of K steps from each of `states` states, a step costing
    `per_step` evaluations of the plant (`Dynamics.evaluations_per_step`).  Why: the search's
    rollouts are batched eager torch, and a step's cost is its sub-steps' (quad12_hoops: 100 per
    step; its search took 932 s of a 1203 s warm start, and found nothing the climb had not)."""
    per_iteration = states * cfg.sample_rows * K * per_step
    return min(cfg.sample_steps, cfg.sample_budget // max(1, per_iteration))


def _plan_gradient(p: _Problem, P: torch.Tensor, actions: torch.Tensor, cot: torch.Tensor) -> torch.Tensor:
    """Each plan's parameter gradient [N, K m] of its trajectory's state cotangent (plan, calm)."""
    return torch.stack([p.pull(p.plans, P[j], p.P0[j], actions[j], cot[j]) for j in range(len(p.P0))])


def _plan_at(p: _Problem, init: torch.Tensor, b0: float, margin: float, lr: float | None = None):
    """Adam on the plans from `init` at sharpness b0 -> b, cap `margin` and step `lr` (default
    plan_lr): (best exact robustness, its plans, (states, actions), steps taken)."""
    P = init.clone().requires_grad_(True)
    states, actions = _rollouts(p.plans, P.detach(), p.P0)
    opt = torch.optim.Adam([P], lr=p.cfg.plan_lr if lr is None else lr)
    best_rho, steps, n = -math.inf, 0, p.steps(p.cfg.plan_steps)
    best = (P.detach().clone(), (states, actions))
    since = 0  # steps since the best plans improved
    for i in range(n + 1):
        if i % CHECK_EVERY == 0 or i == n:
            r = p.robustness(states)
            since = 0 if r > best_rho else since + CHECK_EVERY
            if r > best_rho:
                best_rho, best = r, (P.detach().clone(), (states, actions))
            # done at the margin, or satisfied and no longer improving (the margin may be out of reach)
            if best_rho >= margin or (best_rho > 0 and since >= PLAN_PATIENCE) or i == n or p.late():
                break
        P.grad = _plan_gradient(p, P.detach(), actions, p.cotangent(states, _anneal(b0, p.b, i, n), margin))
        opt.step()
        steps = i + 1
        states, actions = _rollouts(p.plans, P.detach(), p.P0)
    return best_rho, best[0], best[1], steps


def calm(p: _Problem, plans: torch.Tensor, planned: torch.Tensor,
         actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Step 1b (`calm_steps` > 0): lower each satisfying plan's effort mean_k |a_i[k]|^2 while its
    exact robustness stays at least `calm_keep` times the plan's own; a plan that drops below is
    stepped back up on J_b.  Returns the calmest such plans' states and actions, and the record.

    Why: nothing in J_b asks for moderate actions, and the plans that satisfy first are often
    violent (zoo nested_sequence: bang-bang accelerations of 5-9 per step, the double integrator
    then leaves at 22 per step once the spec is met; the fit of those plans sat at -2.8 in closed
    loop).  A trajectory optimiser normally carries a control cost for this reason.  The switch
    between the two gradients, each normalised by Adam, keeps the step free of a weight in the
    user's units."""
    t = time.perf_counter()
    rho_plan = robustness(p.cs, planned, p.task.states)
    keep = p.cfg.calm_keep * rho_plan.clamp_min(0.0)
    ok0 = rho_plan > 0  # only satisfying plans are calmed (the others are returned as they are)
    P = plans.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([P], lr=p.cfg.plan_lr)
    best = plans.detach().clone()
    effort = (best ** 2).mean(dim=1)
    first = float(effort.mean())
    steps = 0
    for i in range(p.steps(p.cfg.calm_steps) if bool(ok0.any()) else 0):
        if i % CHECK_EVERY == 0 and p.late():
            break
        states, acts = _rollouts(p.plans, P.detach(), p.P0)
        rho = robustness(p.cs, states, p.task.states)
        ok = ok0 & (rho >= keep)
        e = (P.detach() ** 2).mean(dim=1)
        better = ok & (e < effort)
        best[better], effort[better] = P.detach()[better], e[better]
        P.grad = torch.where(ok[:, None], 2.0 * P.detach() / P.shape[1],
                             _plan_gradient(p, P.detach(), acts, p.cotangent(states, p.b)))
        opt.step()
        steps = i + 1
    states, acts = _rollouts(p.plans, best, p.P0)
    return states, acts, {"steps": steps, "robustness": p.robustness(states), "effort": float(effort.mean()),
                          "effort_before": first, "seconds": round(time.perf_counter() - t, 3)}


def _jacobians(dynamics, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """d f / d s [B, n, n] and d f / d a [B, n, m] of the plant step at the rows of s, a."""
    s, a = s.detach().requires_grad_(True), a.detach().requires_grad_(True)
    out = dynamics.step(s, a)
    A = s.new_zeros(len(s), s.shape[1], s.shape[1])
    B = s.new_zeros(len(s), s.shape[1], a.shape[1])
    for j in range(s.shape[1]):  # one row of both per state variable, for the whole batch at once
        gs, ga = torch.autograd.grad(out[:, j].sum(), (s, a), retain_graph=True, allow_unused=True)
        A[:, j] = 0.0 if gs is None else gs
        B[:, j] = 0.0 if ga is None else ga
    return A, B


def _spread(planned: torch.Tensor) -> torch.Tensor:
    """The plans' spread per state variable [n] (the unit in which lqr_gains, taught and track
    measure states, so they are free of the user's units)."""
    return planned.reshape(-1, planned.shape[-1]).std(dim=0).clamp_min(1e-6)


def lqr_gains(dynamics, planned: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The time-varying LQR gains L [N, K, m, n] along the plans (states [N, K+1, n], actions
    [N, K, m]) of the plant linearised there: the Riccati recursion from P_K = Q,

        L_k = (R + B_k' P_{k+1} B_k)^-1 B_k' P_{k+1} A_k,   P_k = Q + A_k' P_{k+1} (A_k - B_k L_k),

    with Q = diag(1 / sd^2), R = diag(1 / sd_a^2), sd and sd_a the spreads of the plans' states
    and actions per variable (so the costs are free of the user's units)."""
    N, K, n = len(actions), actions.shape[1], planned.shape[-1]
    A, B = _jacobians(dynamics, planned[:, :K].reshape(-1, n), actions.reshape(N * K, -1))
    A, B = A.reshape(N, K, n, n), B.reshape(N, K, n, -1)
    sd = _spread(planned)
    sd_a = actions.reshape(N * K, -1).std(dim=0).clamp_min(1e-3)
    Q, R = torch.diag(1.0 / sd ** 2), torch.diag(1.0 / sd_a ** 2)
    L = planned.new_zeros(N, K, actions.shape[-1], n)
    P = Q.expand(N, n, n)
    for k in reversed(range(K)):
        BtP = B[:, k].transpose(1, 2) @ P
        L[:, k] = torch.linalg.solve(R + BtP @ B[:, k], BtP @ A[:, k])
        P = Q + A[:, k].transpose(1, 2) @ P @ (A[:, k] - B[:, k] @ L[:, k])
        P = 0.5 * (P + P.transpose(1, 2))
    return L


def teach(p: _Problem, ctrl: MLPController, fitted: tuple[float, torch.Tensor], planned: torch.Tensor,
          actions: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, dict]:
    """Step 4 (`teach_steps` > 0, where the plans satisfied and neither their fit nor its climbs
    did): the fit `fitted` (its closed-loop robustness, its weights) goes on for `teach_steps` steps on the
    plans' data and the teacher's (`taught`); returns the best-scored weights, `fitted`
    included, and the stage record."""
    t = time.perf_counter()
    X, U, record = taught(p, planned, actions, gen)
    if record.get("used") is False:
        return fitted[1], {**record, "robustness": fitted[0], "steps": 0}
    _load(ctrl, fitted[1])
    fit = imitate(p, ctrl, X, U, steps=p.cfg.teach_steps, start=fitted[0])
    return parameters_to_vector(ctrl.parameters()).detach().clone(), {
        **record, "robustness": fit["robustness"],
        "steps": fit["steps"], "seconds": round(time.perf_counter() - t, 3)}


def taught(p: _Problem, planned: torch.Tensor, actions: torch.Tensor,
           gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """The teach step's data, states [B, K, n] and actions [B, K, m]: the plans' own and those of
    a teacher along its `teach_rollouts` rollouts under process noise,

        a = a_i[k] - L_i[k] (s - s_i[k]),

    L_i the time-varying LQR gains of the plant linearised along plan i (`lqr_gains`), the noise
    `teach_noise` x the plans' spread per state variable, added after every step; each plan gets
    max(1, teach_rollouts // N) rollouts (N plans).

    Why: fitted to the plans' actions at the plans' states alone, the controller's small errors
    compound in closed loop and its trajectory leaves the plan, where it was taught nothing (zoo
    two_doors, selection seed 2: plans at 0.21, their fit at -0.47 and 2 units off; the same fit
    with the teacher's rollouts: 0.05 to 0.10).  The teacher's actions off the plan lead back to
    it; guided policy search fits its policy to such local linear controllers for that reason."""
    t = time.perf_counter()
    N, K = len(planned), p.K
    dynamics = p.dynamics
    L = lqr_gains(dynamics, planned, actions)
    sd = _spread(planned)
    reps = max(1, p.cfg.teach_rollouts // N)
    plan_of = torch.arange(N, device=planned.device).repeat(reps)
    s, X, U = planned[plan_of, 0], [], []
    with torch.no_grad():
        for k in range(K):
            u = actions[plan_of, k] - (L[plan_of, k] @ (s - planned[plan_of, k])[..., None])[..., 0]
            X.append(s)
            U.append(u)
            noise = torch.randn(s.shape, generator=gen, dtype=s.dtype).to(s.device)
            s = dynamics.step(s, u) + p.cfg.teach_noise * sd * noise
    X.append(s)
    states, taught = torch.stack(X, dim=1), torch.stack(U, dim=1)
    record = {"rollouts": len(plan_of), "rollout_robustness": p.robustness(states),
              "seconds": round(time.perf_counter() - t, 3)}
    if not (bool(torch.isfinite(states).all()) and bool(torch.isfinite(taught).all())):
        return planned[:, :K], actions, {**record, "used": False}  # a teacher that diverged
    return torch.cat([planned[:, :K], states[:, :K]]), torch.cat([actions, taught]), record


def imitate(p: _Problem, ctrl: MLPController, X: torch.Tensor, U: torch.Tensor, steps: int | None = None,
            start: float | None = None, every: int = IMITATE_CHECK) -> dict:
    """Step 2: fit `ctrl` (in place) to the actions U [B, K, m] at the states X [B, K, n] and
    their times, `steps` Adam steps (default `imitate_steps`), and score the closed loop.  With
    `start` (the closed-loop robustness of `ctrl`'s weights, as the teach step goes on from a
    fit), every `every` steps and at the end the closed loop is scored, the fit stops once
    it satisfies, and `ctrl` keeps the best-scored weights, those it started with included."""
    t = time.perf_counter()
    n = p.cfg.imitate_steps if steps is None else steps
    opt = torch.optim.Adam(ctrl.parameters(), lr=p.cfg.lr)
    best = None if start is None else (start, parameters_to_vector(ctrl.parameters()).detach().clone())
    done = 0
    for i in range(1, n + 1):
        if i % CHECK_EVERY == 1 and p.late():
            break
        loss = ((ctrl.forward_steps(X) - U) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        done = i
        if best is not None and (i % every == 0 or i == n):
            theta = parameters_to_vector(ctrl.parameters()).detach()
            rho = p.score(theta)
            if rho > best[0]:
                best = (rho, theta.clone())
            if rho > 0.0:  # satisfied: the climb would stop here too
                break
    if best is None:
        return {"steps": done, "robustness": p.score(parameters_to_vector(ctrl.parameters()).detach()),
                "seconds": round(time.perf_counter() - t, 3)}
    _load(ctrl, best[1])
    return {"steps": done, "robustness": best[0], "seconds": round(time.perf_counter() - t, 3)}


def _closed_step(p: _Problem, opt: torch.optim.Optimizer, th: torch.Tensor, s0: torch.Tensor,
                 actions: torch.Tensor, cot: torch.Tensor) -> None:
    """One Adam step of `th` on the state cotangents `cot` [B, K+1, n] of the closed loop from
    `s0` (recorded `actions`), the gradient's norm capped at `clip` (track and climb)."""
    g = sum(p.pull(p.closed, th.detach(), s0[j], actions[j], cot[j]) for j in range(len(s0)))
    assert isinstance(g, torch.Tensor)
    norm = float(g.norm())
    th.grad = g * (p.cfg.clip / norm) if norm > p.cfg.clip else g
    opt.step()


def track(p: _Problem, theta: torch.Tensor, planned: torch.Tensor,
          keep: Callable[[torch.Tensor, float], None]) -> tuple[torch.Tensor, dict]:
    """Step 2b (`track_steps` > 0): Adam through the closed loop on the distance to the plans'
    states, each state variable in units of its spread along the plans,

        T(theta) = mean_{i,k,j} ((s_i[k]_j - plan_i[k]_j) / sd_j)^2.

    Why: the imitation fits actions at the plans' states only; in closed loop its small errors
    compound and the trajectory leaves the plan (zoo nested_sequence: plans at 0.28-0.39, their
    fits -1.2 to -3.4).  The distance is a dense, well-scaled objective where LB4TL is not.
    Returns the tracked weights most robust by the exact robustness (the start included) and the
    stage record; `keep(theta, rho)` at every check."""
    t = time.perf_counter()
    sd = _spread(planned)
    th = theta.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([th], lr=p.cfg.lr)
    steps, n = 0, p.steps(p.cfg.track_steps)
    best = (-math.inf, theta.detach().clone())
    for i in range(n + 1):
        states, actions = p.closed.simulate(th.detach(), p.P0)
        if i % CHECK_EVERY == 0 or i == n:
            r = p.score(th.detach())
            keep(th.detach(), r)
            if r > best[0]:
                best = (r, th.detach().clone())
            if r > 0.0 or i == n or p.late():
                break
        _closed_step(p, opt, th, p.P0, actions, 2.0 * (states - planned) / sd ** 2 / states.numel())
        steps = i + 1
    return best[1], {"steps": steps, "robustness": best[0], "seconds": round(time.perf_counter() - t, 3)}


def climb(p: _Problem, theta: torch.Tensor, keep: Callable[[torch.Tensor, float], None],
          curriculum: bool = False) -> dict:
    """Step 3: Adam on J_b through the closed loop at the task's b, from `theta`; `keep(theta, rho)`
    at every check.  Stops once the training states satisfy.

    With `curriculum` (step 3b), J_b is that of the first k steps of each rollout (the later steps
    unknown: the optimistic bound, so an `always` counts its first k steps and an `eventually`
    whose window reaches past them does not count yet), k = grow at first and k += grow whenever
    every rollout of the step satisfies its first k steps.  Why: back-propagated through a whole
    trace of an unstable plant, the gradient is that of a fallen pole; over a short prefix it is
    that of the first steps that go wrong, and a controller that holds k steps is a good start
    for k + grow."""
    t = time.perf_counter()
    th = theta.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([th], lr=p.cfg.lr)
    box = len(p.S0) > 1 and p.cfg.draws > 0
    steps, best, n = 0, -math.inf, p.steps(p.cfg.climb_steps)
    grow = max(1, p.K // 20) if p.cfg.grow == "auto" else p.cfg.grow
    known = grow if curriculum else p.K + 1
    for i in range(n + 1):
        if i % CHECK_EVERY == 0 or i == n:
            r = p.score(th.detach())
            keep(th.detach(), r)
            best = max(best, r)
            if r > 0.0 or i == n or p.late():
                break
        s0 = p.S0
        if box:
            draws = p.task.sample_initial(p.cfg.draws, p.seed * 100003 + i, p.S0.dtype)
            s0 = torch.cat([p.S0, draws.to(p.S0.device)])
        states, actions = p.closed.simulate(th.detach(), s0)
        while known <= p.K and float(robustness(p.cs, states, p.task.states, known=known).min()) > 0.0:
            known += grow
        _closed_step(p, opt, th, s0, actions, p.cotangent(states, p.b, known=known if known <= p.K else None))
        steps = i + 1
    record = {"steps": steps, "robustness": best, "seconds": round(time.perf_counter() - t, 3)}
    return {**record, "known": min(known, p.K + 1)} if curriculum else record


def hand_over(best: _Best, own: _Best, plan_rho: float, rho0: float, trust_plan: bool) -> tuple[_Best, bool]:
    """The weights Algorithm 1 goes on from, and whether they are the warm start's own although
    worse than the best (`trust_plan`, when the plans beat the weights it started from)."""
    if trust_plan and plan_rho > rho0 and own.rho < best.rho:
        return own, True
    return best, False


def _imitate_from(p: _Problem, ctrl: MLPController, theta0: torch.Tensor, X: torch.Tensor,
                  U: torch.Tensor, start: str) -> tuple[torch.Tensor, dict]:
    """Step 2 from the weights `start` names: the current ones (`theta0`), fresh random ones, or
    both, keeping the fit whose closed loop is more robust (the record then has both values)."""
    from ..artifacts import fresh_theta
    starts = [theta0] if start != "fresh" else []
    if start != "current":
        starts.append(fresh_theta(p.task, p.seed + FRESH_SEED, theta0.dtype).to(theta0.device))
    fits = []
    for theta in starts:
        _load(ctrl, theta)
        record = imitate(p, ctrl, X, U)
        fits.append((parameters_to_vector(ctrl.parameters()).detach().clone(), record))
    if len(fits) == 1:
        return fits[0]
    (cur, rc), (new, rf) = fits
    tried = {"current": rc["robustness"], "fresh": rf["robustness"]}
    (theta, record), which = ((new, rf), "fresh") if rf["robustness"] > rc["robustness"] else ((cur, rc), "current")
    return theta, {**record, "steps": rc["steps"] + rf["steps"], "seconds": round(rc["seconds"] + rf["seconds"], 3),
                   "from": which, "tried": tried}


def _teach_and_climb(p: _Problem, ctrl: MLPController, fitted: tuple[float, torch.Tensor], planned: torch.Tensor,
                     actions: torch.Tensor, keep: Callable[[torch.Tensor, float], None],
                     tell: Callable[[str], None], lead: str = "warm start: ") -> dict:
    """Step 4 from the fit `fitted` (robustness, weights), then the climb from the taught fit
    where that does not satisfy yet: the stages' records, `teach` and `teach_climb`."""
    theta, record = teach(p, ctrl, fitted, planned, actions, torch.Generator().manual_seed(p.seed + TEACH_SEED))
    keep(theta, record["robustness"])
    tell(f"{lead}teach (the fit went on with a tracking controller's actions along "
         f"{record['rollouts']} noisy rollouts near the plans) gives robustness {record['robustness']:.4g} "
         f"in closed loop" + (" (the tracking controller diverged: not used)" if record.get("used") is False else ""))
    stages = {"teach": record}
    if record["robustness"] <= 0.0 and record.get("used") is not False and not p.late():
        stages["teach_climb"] = climb(p, theta, keep)
        tell(f"{lead}climb from the taught fit reached robustness "
             f"{stages['teach_climb']['robustness']:.4g} in {stages['teach_climb']['steps']} steps")
    return stages


def _fit_plans(p: _Problem, ctrl: MLPController, theta0: torch.Tensor, sequences: torch.Tensor,
               planned: torch.Tensor, actions: torch.Tensor, plan_rho: float, best: _Best,
               keep: Callable[[torch.Tensor, float], None], tell: Callable[[str], None], lead: str) -> dict:
    """Steps 1b-4 on one set of plans (parameters `sequences`, their states and actions, exact
    robustness `plan_rho`): calm, imitate, track, climb, curriculum, teach, each where it
    applies; `keep` records every weights scored, `best` is the best of them so far.  Returns
    the stages' records; `tell` says what each reached, its lines starting with `lead`."""
    cfg = p.cfg
    stages: dict = {}
    if cfg.calm_steps > 0:
        planned, actions, stages["calm"] = calm(p, sequences, planned, actions)
        if stages["calm"]["steps"]:
            tell(f"{lead}calm (the plans' effort lowered from {stages['calm']['effort_before']:.4g} "
                 f"to {stages['calm']['effort']:.4g}) keeps robustness {stages['calm']['robustness']:.4g}")
    fitted, stages["imitate"] = _imitate_from(p, ctrl, theta0, planned[:, :p.K], actions, cfg.imitate_from)
    keep(fitted, stages["imitate"]["robustness"])
    tell(f"{lead}imitate (the controller fitted to the plans) gives robustness "
         f"{stages['imitate']['robustness']:.4g} in closed loop")
    if cfg.track_steps > 0:
        fitted, stages["track"] = track(p, fitted, planned, keep)
        tell(f"{lead}track (closed loop near the plans' states) reached robustness "
             f"{stages['track']['robustness']:.4g} in {stages['track']['steps']} steps")
    stages["climb"] = climb(p, fitted, keep)
    if cfg.curriculum and p.steps(cfg.climb_steps) > 0 and stages["climb"]["robustness"] <= 0.0 and not p.late():
        stages["curriculum"] = climb(p, fitted, keep, curriculum=True)
    again = ""
    if "curriculum" in stages:
        c = stages["curriculum"]
        again = (f", then from the fit over the first k steps, k growing (curriculum), {c['robustness']:.4g} in "
                 f"{c['steps']} steps with k = {c['known']} of {p.K + 1}")
    tell(f"{lead}climb (closed loop) reached robustness {stages['climb']['robustness']:.4g} in "
         f"{stages['climb']['steps']} steps{again}")
    if cfg.teach_steps > 0 and plan_rho > 0.0 >= best.rho and not p.late():
        # satisfying plans, but neither their fit nor its climbs satisfied: teach, climb again
        stages.update(_teach_and_climb(p, ctrl, (stages.get("track", stages["imitate"])["robustness"], fitted),
                                       planned, actions, keep, tell, lead))
    return stages


@dataclass
class _Session:
    """One warm start's (or polish's) problem, its weights and its bests: `best` of everything,
    the weights it started from included, `own` of the fits and climbs alone."""

    p: _Problem
    ctrl: MLPController
    theta0: torch.Tensor
    rho0: float
    best: _Best
    own: _Best
    say: Callable[[str], None] | None

    def keep(self, theta: torch.Tensor, rho: float) -> None:
        for b in (self.best, self.own):
            if rho > b.rho:
                b.rho, b.theta = rho, theta.detach().clone()

    def tell(self, line: str) -> None:
        if self.say is not None:
            self.say(line)


def _session(task, controller: torch.nn.Module, S0: torch.Tensor, settings, b: float, seed: int,
             closed: Engine, plans: Engine, say, deadline: float | None, validation) -> _Session:
    P0 = S0
    if settings.plan_draws > 0 and len(S0) > 1:  # a box (several training states)
        extra = task.sample_initial(settings.plan_draws, seed * 100003 + PLAN_DRAWS_SEED, S0.dtype)
        P0 = torch.cat([S0, extra.to(S0.device)])
    p = _Problem(task, task.compiled_spec(), plans, closed, S0, settings, b, seed, deadline, V=validation, P0=P0)
    ctrl = copy.deepcopy(controller)
    if not isinstance(ctrl, MLPController):
        raise TypeError("the warm start fits MLP controllers")
    theta0 = parameters_to_vector(ctrl.parameters()).detach().clone()
    rho0 = p.score(theta0)
    return _Session(p, ctrl, theta0, rho0, _Best(rho0, theta0), _Best(-math.inf, theta0), say)


def warm_start(task, controller: torch.nn.Module, S0: torch.Tensor, settings, b: float, seed: int,
               closed: Engine, plans: Engine, say: Callable[[str], None] | None = None,
               deadline: float | None = None, validation: torch.Tensor | None = None) -> WarmStartResult:
    """Run the four steps from `controller`'s weights (left unchanged); `settings` is
    `[train.warm_start]`, `b` the task's LB4TL sharpness, `closed` an engine of the controller,
    `plans` one of an open-loop controller (`plan_engine`); past `deadline` (time.time()) each
    step stops where it is (the time limit of the run)."""
    t_start = time.perf_counter()
    w = _session(task, controller, S0, settings, b, seed, closed, plans, say, deadline, validation)
    p, ctrl, theta0, rho0, best, keep, tell = w.p, w.ctrl, w.theta0, w.rho0, w.best, w.keep, w.tell
    stages: dict = {}
    gen = torch.Generator().manual_seed(seed)
    sequences, planned, actions, stages["plan"] = plan(p, gen, search=False)
    tell(f"warm start: plan (one action sequence per training state) reached robustness "
         f"{stages['plan']['robustness']:.4g} in {stages['plan']['steps']} steps")
    stages.update(_fit_plans(p, ctrl, theta0, sequences, planned, actions, stages["plan"]["robustness"], best,
                             keep, tell, "warm start: "))
    if best.rho <= 0.0 and not p.late():
        # the fit of the gradient plans did not satisfy: search where they do not satisfy either
        sequences, planned, actions, searched = search_plans(p, gen, sequences, planned, actions)
        if searched:
            stages["search"] = searched
            tell(f"warm start: a sampled search ({searched['steps']} x {searched['rows']} piecewise-linear "
                 f"sequences per training state: neither the plans nor their fit satisfied) reached robustness "
                 f"{searched['robustness']:.4g}, the plan from it {searched['then']:.4g}"
                 + ("" if searched["then"] > 0.0 else " (not used: it does not satisfy)"))
            if searched["then"] > 0.0 and not p.late():
                stages["sampled"] = _fit_plans(p, ctrl, theta0, sequences, planned, actions, searched["then"], best,
                                               keep, tell, "warm start, the sampled plans: ")
    plan_rho = stages["search"]["then"] if "sampled" in stages else stages["plan"]["robustness"]
    chosen, trusted = hand_over(best, w.own, plan_rho, rho0, settings.trust_plan)
    which = "the warm start's own best weights (the plans beat the weights before)" if trusted else "the best weights"
    tell(f"warm start: Algorithm 1 goes on from {which}, robustness {chosen.rho:.4g} (the weights before "
         f"the warm start: {rho0:.4g})")
    return WarmStartResult(chosen.theta.clone(), chosen.rho, rho0, stages, time.perf_counter() - t_start,
                           trusted)


def polish(task, controller: torch.nn.Module, S0: torch.Tensor, settings, b: float, seed: int,
           closed: Engine, plans: Engine, say: Callable[[str], None] | None = None,
           deadline: float | None = None, validation: torch.Tensor | None = None) -> WarmStartResult:
    """Two of the warm start's steps again, from `controller`'s own behaviour (the trainer's best
    iterate, at a stall after the attempt's warm start; arguments as `warm_start`'s):

    1. `plan` from its closed-loop actions from each plan state, sharp (the task's b) at
       `refine_lr`, as they are near;
    2. where the plans beat them, `imitate` from its weights, the closed loop scored every
       POLISH_CHECK steps, the best scored kept (its weights included), stopped once it satisfies.

    Why: after its warm start, an attempt climbs to a sharp optimum of the closed loop and parks
    there, while a free action sequence near the controller's own is easy to improve, and a fit
    near the controller's weights stays near its behaviour (zoo patrol_500 seed 100's best
    iterate, -0.053: its actions planned to 0.22 in 230 steps, 1.6 s; the scored fit satisfied,
    0.0075, after 200 steps).  Without the warm start's calm, climbs and teacher: on
    multi_dubins10 (seed 102's best, -0.022) they took 97 of the polish's 107 s and gained nothing."""
    t_start = time.perf_counter()
    w = _session(task, controller, S0, settings, b, seed, closed, plans, say, deadline, validation)
    p = w.p
    states, actions = closed.simulate(w.theta0, p.P0)
    p.b0, p.margin = p.b, p.cfg.margin_fraction * predicate_spread(p.cs, task.states, states)
    own_rho = p.robustness(states)
    t = time.perf_counter()
    rho, _, (planned, acts), steps = _plan_at(p, actions.reshape(len(p.P0), -1), p.b, p.margin, lr=p.cfg.refine_lr)
    stages: dict = {"plan": {"steps": steps, "robustness": rho, "from": own_rho,
                             "seconds": round(time.perf_counter() - t, 3)}}
    w.tell(f"polish: plan from the best iterate's own actions ({own_rho:.4g}) reached robustness {rho:.4g} "
           f"in {steps} steps")
    if rho > own_rho and not p.late():
        _load(w.ctrl, w.theta0)
        stages["imitate"] = imitate(p, w.ctrl, planned[:, :p.K], acts, start=w.rho0, every=POLISH_CHECK)
        w.keep(parameters_to_vector(w.ctrl.parameters()).detach(), stages["imitate"]["robustness"])
        w.tell(f"polish: imitate (the best iterate's weights fitted to the plans, scored every {POLISH_CHECK} "
               f"steps) gives robustness {stages['imitate']['robustness']:.4g} in closed loop")
    w.tell(f"polish: Algorithm 1 goes on from the best weights, robustness {w.best.rho:.4g} (the best "
           f"iterate: {w.rho0:.4g})")
    return WarmStartResult(w.best.theta.clone(), w.best.rho, w.rho0, stages, time.perf_counter() - t_start)


def plan_engine(task: Task, dtype, device, name: str) -> Engine:
    """An engine of an open-loop controller over the task's horizon (the plans' parameters)."""
    from ..artifacts import make_engine
    ctrl = OpenLoopController(len(task.model.actions), task.steps).to(dtype=dtype, device=device)
    return make_engine(task, ctrl, dtype, device, name)
