"""Algorithm 1 (controller dropout) and Algorithm 2 (standard gradient ascent) of the paper.

One `Trainer.step()` is one outer iteration j: evaluate theta_j from every training initial
state, stop if the worst exact robustness beats the target, otherwise update theta.  Algorithm 1
follows the reference implementation (which differs from the paper's pseudo-code in the choice
rule and the back-off threshold, noted below), with exact gradients of the sampled trajectories:

1. s0* = the worst training initial state (or a random one); rho_cur = its robustness
   (`Trainer._iteration`).
2. Two candidates from theta_j, each with a copy of the Adam moments: theta_c follows the
   critical predicate, theta_w the waypoint reward; N1 Adam steps each (gradient / N1, with the
   bias-correction count t = j) (`_candidates`).
3. Choose (`_choose`): if rho(theta_w) > rho_cur, take theta_w, or theta_c if it is better and
   does not lose waypoint reward (the reference's strict > and tie-break; the paper writes >=
   and no tie-break); else if rho(theta_c) >= rho_cur, take theta_c.
4. Else back off (`_back_off`) along theta_c - theta_j, halving the step while its inf-norm is
   larger than epsilon (the reference compares the step size, the paper the factor), accepting
   on strict improvement and blending the moments.
5. Else re-smooth (`_resmooth`): N2 Adam steps on LB4TL, each over M disjoint random subsets of
   1..K (time sampling) or the whole trajectory, accepted as is.

Beyond-the-paper behaviours are strategies (extensions.py) that plug into one step each; with
all of them off (`faithful = true`) the steps above are the whole algorithm.

Algorithm 2 is the smooth phase alone, every iteration: full BPTT of LB4TL (one step), or with
time sampling N2 steps over M subsets.  All randomness comes from one numpy Generator whose
state is part of the checkpoint, so a resumed run continues the same sequence.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from .. import jsonout
from ..config import TrainConfig
from ..errors import StlsynthError
from .adam import Moments, adam_ascent
from .checkpoint import rng_from_state
from .engine import Engine, Vjp
from .extensions import (
    GradientBackoff,
    Guard,
    Perturbation,
    PieceBundle,
    SoftObjective,
    StallPolicy,
    TieMode,
    combine,
    vanished,
)
from .history import Record
from .objectives import Objectives
from .sampling import critical_times, live_steps, random_times, smooth_subsets

VALIDATION_SEED = 1_000_003  # validation states are drawn with seed + this (not the training draws)
PROGRESS_DELTA = 1e-6  # an improvement smaller than this does not count as progress (stall detection)
METHODS = ("waypoint", "critical", "smooth")
# `[train.warm_start] guard`: once a warm start ran, and until the next stall action, the smooth
# phases are reviewed by a guard that allows no loss.  Why: the warm start's weights come out of
# an expensive search, near a sharp optimum of the closed loop, and the paper's smooth phase,
# accepted as is, threw them away (zoo two_doors, selection seeds 1, 3, 4 and 6: handed -0.12 to
# -0.27, one smooth phase later -3.4 to -5.8, never that close again).  Why only until the next
# stall: guarded to the end, multi_dubins10 seed 0 (its shipped task) refused smooth phase after
# smooth phase and ended 5000 iterations at -0.073, as the smooth guard trapped it before.
# Stall escapes and the soft phase after a vanished critical gradient (`_soft_smooth`: the way
# out when no step of the critical predicate can improve) stay unguarded; an enabled
# `[train.guard]` reviews with its own tolerance instead.
AFTER_WARM_START = Guard(0.0)


# ------------------------------------------------------------------------------ the run's state

def rises(rho: float, ref: float, min_progress: float) -> bool:
    """Whether `rho` is a significant rise above `ref` (-inf: anything is): by more than
    PROGRESS_DELTA and than the fraction `min_progress` of |ref| (progress, an attempt's new
    best, a polish's due)."""
    return ref == -math.inf or rho > ref + max(PROGRESS_DELTA, min_progress * abs(ref))


@dataclass
class State:
    """Everything a resumed run needs: parameters, moments, counters, the RNG."""

    theta: torch.Tensor
    moments: Moments
    iteration: int = 0                       # iterations evaluated so far
    best_theta: torch.Tensor | None = None
    best_robustness: float = -math.inf
    best_iteration: int = 0                  # the iteration that evaluated best_theta (0: unknown)
    robustness: float = -math.inf            # min exact robustness of the latest evaluated theta
    initial_robustness: float | None = None
    updates: dict = field(default_factory=lambda: dict.fromkeys(METHODS, 0))
    rejected_steps: int = 0                  # Adam steps skipped for a non-finite gradient
    rejected_smooth: int = 0                 # smooth phases refused by the guard
    restarts: int = 0                        # stall actions taken
    since_best: int = 0                      # iterations since the last progress (the stall window)
    stall_anchor: float = -math.inf          # the robustness at the last progress
    stall_streak: int = 0                    # stall actions since the attempt's best improved
    attempt_start: int = 1                   # the first iteration of this attempt (stall.reinit)
    attempt_best: float = -math.inf          # this attempt's best robustness ...
    attempt_best_iteration: int = 0          # ... and the iteration that reached it
    reinits: int = 0                         # fresh initial weights drawn (stall.reinit)
    warm_start: dict | None = None           # what the warm start did (train/warmstart.py), if it ran
    warm_start_restarts: int = -1            # stall actions taken when it ran (its guard holds until the next)
    warm_start_attempt: int = -1             # `reinits` when the trainer ran it at a stall: once per attempt
    attempt_peak: float = -math.inf          # this attempt's highest robustness (any rise) ...
    attempt_peak_theta: torch.Tensor | None = None  # ... and its weights: what a polish starts from
    polished_best: float = -math.inf         # attempt_peak when this attempt's latest polish ran (warm_start.polish)
    polishes: int = 0                        # polishes run
    done: bool = False                       # the target was reached
    elapsed_s: float = 0.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def observe(self, j: int, rho: float, min_progress: float = 0.0) -> None:
        """Iteration j evaluated theta_j at min robustness `rho`: the counters and the best iterate.

        Progress (which resets the stall window `since_best`): rho above the best by more than
        PROGRESS_DELTA; with `min_progress` = f > 0, above the robustness of the window's last
        progress (`stall_anchor`) by more than f * |anchor|, so that a creep of a fraction of a
        percent per window is a stall too."""
        self.iteration, self.robustness = j, rho
        if self.initial_robustness is None:
            self.initial_robustness = rho
        if self.stall_anchor == -math.inf:  # a fresh attempt (stall.reinit): its first iterate
            progress = True
        elif min_progress > 0:
            progress = rises(rho, self.stall_anchor, min_progress)
        else:
            progress = rho > self.best_robustness + PROGRESS_DELTA
        if progress or self.best_theta is None:
            self.since_best = 0
            self.stall_anchor = rho
        else:
            self.since_best += 1
        # a new best of the attempt (which resets the streak and the age of `stuck`) is as
        # significant as progress: else a creep of 1e-6 now and then kept a parked attempt alive
        # (zoo patrol_500 seed 2: 74 such bests from -3.509 to -3.502 over 3600 iterations)
        if rises(rho, self.attempt_best, min_progress):
            self.attempt_best, self.attempt_best_iteration, self.stall_streak = rho, j, 0
        if rho > self.attempt_peak:
            self.attempt_peak, self.attempt_peak_theta = rho, self.theta.clone()
        if rho > self.best_robustness or self.best_theta is None:
            self.best_robustness, self.best_theta, self.best_iteration = rho, self.theta.clone(), j

    def snapshot(self) -> State:
        """An independent copy (tensors, counters and the RNG)."""
        return replace(self, theta=self.theta.clone(), moments=Moments(self.moments.m.clone(), self.moments.v.clone()),
                       best_theta=None if self.best_theta is None else self.best_theta.clone(),
                       attempt_peak_theta=None if self.attempt_peak_theta is None else self.attempt_peak_theta.clone(),
                       updates=dict(self.updates), rng=copy.deepcopy(self.rng))

    def stuck(self) -> bool:
        """Whether this attempt has gone without a new best at least as long as it took to reach
        its best: a run that climbs slowly and keeps climbing is not given up on."""
        return self.iteration - self.attempt_best_iteration >= self.attempt_best_iteration - self.attempt_start

    def warm_start_due(self) -> bool:
        """Whether this attempt (the initial weights or the latest fresh draw) has no warm start yet."""
        return self.warm_start_attempt != self.reinits

    def polish_due(self, min_progress: float = 0.0) -> bool:
        """Whether a stall polishes this attempt's best iterate: the attempt had its warm start,
        and its peak has risen since its latest polish as significantly as progress (a polish
        that did not beat it is not repeated until the peak moves).  The attempt's, not the run's:
        a fresh attempt is an independent try, and the run's best was polished in its own."""
        if self.warm_start_due() or self.attempt_peak_theta is None:
            return False
        return rises(self.attempt_peak, self.polished_best, min_progress)

    def is_finite(self) -> bool:
        """Whether every tensor is finite (a checkpoint may hold no NaN or infinity)."""
        ts = [self.theta, self.moments.m, self.moments.v, self.best_theta, self.attempt_peak_theta]
        return all(bool(torch.isfinite(t).all()) for t in ts if t is not None)

    def to_dict(self) -> dict:
        """The checkpoint's `training` section (plain data and CPU tensors; see checkpoint.py)."""
        def cpu(t):
            return t.detach().cpu()
        return {
            "theta_current": cpu(self.theta), "adam_m": cpu(self.moments.m), "adam_v": cpu(self.moments.v),
            "best_theta": cpu(self.best_theta if self.best_theta is not None else self.theta),
            "iteration": self.iteration, "robustness": float(self.robustness),
            "best_robustness": float(self.best_robustness), "best_iteration": self.best_iteration,
            "initial_robustness": float(self.initial_robustness if self.initial_robustness is not None else math.nan),
            "updates": dict(self.updates), "rejected_steps": self.rejected_steps, "done": self.done,
            "rejected_smooth": self.rejected_smooth, "restarts": self.restarts, "since_best": self.since_best,
            "stall_streak": self.stall_streak, "reinits": self.reinits, "stall_anchor": float(self.stall_anchor),
            "attempt_start": self.attempt_start, "attempt_best": float(self.attempt_best),
            "attempt_best_iteration": self.attempt_best_iteration,
            "warm_start": jsonout.dumps(self.warm_start) if self.warm_start is not None else "",
            "warm_start_restarts": self.warm_start_restarts, "warm_start_attempt": self.warm_start_attempt,
            "polished_best": float(self.polished_best), "polishes": self.polishes,
            "attempt_peak": float(self.attempt_peak),
            "attempt_peak_theta": None if self.attempt_peak_theta is None else cpu(self.attempt_peak_theta),
            "elapsed_s": self.elapsed_s, "rng": json.dumps(self.rng.bit_generator.state),
        }

    @classmethod
    def from_dict(cls, t, device, dtype) -> State:
        """The state `to_dict` wrote (validated by checkpoint.load_checkpoint; counters added
        later default to 0 for older checkpoints)."""
        if not isinstance(t, dict):
            raise StlsynthError("the checkpoint has no training state to resume")
        init = t["initial_robustness"]
        return cls(theta=t["theta_current"].to(device, dtype),
                   moments=Moments(t["adam_m"].to(device, dtype), t["adam_v"].to(device, dtype)),
                   iteration=int(t["iteration"]), best_theta=t["best_theta"].to(device, dtype),
                   best_robustness=float(t["best_robustness"]), robustness=float(t["robustness"]),
                   initial_robustness=None if math.isnan(init) else float(init),
                   updates=dict(t["updates"]), rejected_steps=int(t["rejected_steps"]), done=bool(t["done"]),
                   elapsed_s=float(t["elapsed_s"]), rng=rng_from_state(t["rng"]),
                   rejected_smooth=int(t.get("rejected_smooth", 0)), restarts=int(t.get("restarts", 0)),
                   since_best=int(t.get("since_best", 0)), best_iteration=int(t.get("best_iteration", 0)),
                   stall_streak=int(t.get("stall_streak", 0)), reinits=int(t.get("reinits", 0)),
                   attempt_start=int(t.get("attempt_start", 1)),
                   attempt_best=float(t.get("attempt_best", t["best_robustness"])),
                   attempt_best_iteration=int(t.get("attempt_best_iteration", t.get("best_iteration", 0))),
                   stall_anchor=float(t.get("stall_anchor", t["best_robustness"])),
                   warm_start_restarts=int(t.get("warm_start_restarts", -1)),
                   warm_start_attempt=int(t.get("warm_start_attempt", 0 if t.get("warm_start") else -1)),
                   polished_best=float(t.get("polished_best", -math.inf)), polishes=int(t.get("polishes", 0)),
                   attempt_peak=float(t.get("attempt_peak", -math.inf)),
                   attempt_peak_theta=(None if t.get("attempt_peak_theta") is None
                                       else t["attempt_peak_theta"].to(device, dtype)),
                   warm_start=jsonout.restore(json.loads(t["warm_start"])) if t.get("warm_start") else None)


# --------------------------------------------------------------------------- one iteration's data

class AdamSteps:
    """The Adam ascent steps of one iteration (bias-correction count t = j); a step whose
    gradient is not finite is skipped and counted."""

    def __init__(self, lr: float, t: int):
        self.lr, self.t, self.rejected = lr, t, 0

    def __call__(self, theta, grad, mom: Moments, scale) -> tuple[torch.Tensor, Moments]:
        if not bool(torch.isfinite(grad).all()):
            self.rejected += 1
            return theta, mom
        return adam_ascent(theta, grad / scale, mom, self.t, self.lr)


Judge = Callable[[torch.Tensor], tuple[float, torch.Tensor]]


@dataclass(frozen=True)
class Iteration:
    """What outer iteration j works from."""

    j: int
    theta: torch.Tensor          # theta_j
    moments: Moments
    s0: torch.Tensor             # s0*: candidates are judged from it
    start: torch.Tensor          # where gradients are taken (s0*, or jittered by the perturbation)
    noise: torch.Tensor | None   # this iteration's process noise [K, n]
    judge: Judge                 # theta -> (rho, trajectory from s0* [1, K+1, n])
    rho: float                   # rho_cur = judge(theta_j)
    states: torch.Tensor         # theta_j's trajectory from s0*
    rng: np.random.Generator
    adam: AdamSteps
    tied: torch.Tensor | None = None  # tie mode: gradient starts of the tied states, s0* first
    escape: bool = False         # stall escape: the guard lets this smooth phase through
    b: float | None = None       # the smooth phase's LB4TL sharpness (None: the task's b)
    guarded: bool = False        # a warm start ran, no stall since: the smooth phase is reviewed by the guard

    @property
    def batch_noise(self) -> torch.Tensor | None:
        return None if self.noise is None else self.noise[None]


@dataclass(frozen=True)
class Update:
    """An iteration's result: the chosen parameters and moments, and what led to them."""

    method: str                  # waypoint | critical | smooth | rejected
    theta: torch.Tensor
    moments: Moments
    rho_critical: float | None = None
    rho_waypoint: float | None = None
    backoff_scale: float | None = None
    gradient_backoff_scale: float | None = None
    bundle: int | None = None
    rho_smooth: float | None = None
    smooth_backoff_scale: float | None = None
    zero_gradient: bool | None = None  # the critical gradient at theta_j vanished
    reachable: bool | None = None      # ... and theta_c climbed the best reachable critical predicate
    soft_b: float | None = None        # the soft smooth phase's sharpness


@dataclass(frozen=True)
class Candidates:
    """theta_c and theta_w after N1 inner steps, with their moments."""

    critical: tuple[torch.Tensor, Moments]
    waypoint: tuple[torch.Tensor, Moments]
    gradient: torch.Tensor | None  # the (combined) critical gradient at theta_j
    vanished: bool = False         # it vanished (soft objective on), the reachable one too: no critical candidate
    reach: torch.Tensor | None = None  # where it vanished: the reachable states [K+1, n] theta_c climbed on


def paper_halvings(size: float, epsilon: float) -> int:
    """Tries of the back-off: halve a step of inf-norm `size` while it exceeds epsilon."""
    n = 0
    while math.isfinite(size) and size / 2.0 ** n > epsilon:
        n += 1
    return n


# -------------------------------------------------------------------------------- the trainer

class Trainer:
    def __init__(self, task, engine: Engine, objectives: Objectives, settings: TrainConfig,
                 train_states: torch.Tensor, initial_sampler=None, noise_sampler=None, validation_states=None,
                 initializer: Callable[[int], torch.Tensor] | None = None):
        self.task, self.engine, self.obj, self.cfg = task, engine, objectives, settings
        self.S0 = train_states
        self.K = task.steps
        self.M = settings.M if settings.M is not None else max(1, self.K // 5)
        self.waypoints = objectives.has_waypoints
        self.initial_sampler = initial_sampler  # rng -> s0 [n] (random initial states)
        self.noise_sampler = noise_sampler      # rng -> (s0 perturbation [n], process noise [K, n]) or None
        self.initializer = initializer          # k -> the k-th fresh initial theta (stall.reinit)
        # state -> robustness: the warm start from state.theta, once, at the first stall (set by run.py)
        self.warm_starter: Callable[[State], float] | None = None
        # state -> robustness: the polish of state.attempt_peak_theta, at a later stall (set by run.py)
        self.polisher: Callable[[State], float] | None = None
        self.ties = TieMode.of(settings.ties)
        self.guard = Guard.of(settings.guard)
        self.stall = StallPolicy.of(settings.stall, initializer is not None)
        self.perturbation = Perturbation.of(settings.perturbation)
        self.gradient_backoff = GradientBackoff() if settings.gradient_backoff else None
        self.bundle = PieceBundle() if settings.bundle else None
        self.soft = SoftObjective.of(settings.soft)
        # "auto" is resolved with the task (TaskConfig); settings without one have no box to draw from
        n_validate = settings.validate_n if isinstance(settings.validate_n, int) else 0
        if validation_states is None and n_validate and hasattr(task, "sample_initial"):
            validation_states = task.sample_initial(n_validate, settings.seed + VALIDATION_SEED,
                                                    train_states.dtype).to(train_states.device)
        self.V = validation_states if n_validate else None

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, theta) -> torch.Tensor:
        states, _ = self.engine.simulate(theta, self.S0)
        return self.obj.exact(states)

    def validation(self, theta) -> tuple[float, int] | None:
        """(fraction of the validation states with robustness > target, the worst one), or None."""
        if self.V is None:
            return None
        states, _ = self.engine.simulate(theta, self.V)
        rho = self.obj.exact(states)
        return float((rho > self.cfg.target).double().mean()), int(torch.argmin(rho))

    def success_rate(self, theta, rng) -> float:
        """Fraction of stop.samples fresh random (noisy) rollouts with exact robustness > target."""
        n = self.cfg.stop.samples
        s0 = torch.stack([self.initial_sampler(rng) for _ in range(n)])
        noise = None
        if self.noise_sampler is not None:
            draws = [self.noise_sampler(rng) for _ in range(n)]
            s0 = s0 + torch.stack([d[0] for d in draws])
            noise = torch.stack([d[1] for d in draws])
        states, _ = self.engine.simulate(theta, s0, noise)
        return float((self.obj.exact(states) > self.cfg.target).double().mean())

    def _judge_from(self, s0, noise) -> Judge:
        """The paper's judgement: exact robustness from s0* alone (batch 1, the iteration's noise)."""
        def judge(theta):
            states, _ = self.engine.simulate(theta, s0.reshape(1, -1), None if noise is None else noise[None])
            return float(self.obj.exact(states)[0]), states
        return judge

    def _judge_with_training(self, s0) -> Judge:
        """A failing validation state's judgement (the training states satisfy): the min over it
        and the training states, so an update that helps it but breaks the satisfied training
        states is not progress (judged from it alone, zoo nested_sequence's and short_reach_box's
        validation phases lost the training states again and again).  The trajectory is s0's."""
        batch = torch.cat([s0.reshape(1, -1), self.S0])

        def judge(theta):
            states, _ = self.engine.simulate(theta, batch)
            return float(self.obj.exact(states).min()), states[:1]
        return judge

    def _judge_all(self, worst: int) -> Judge:
        """Tie mode's judgement: the min over all training states, so an update that helps s0*
        but breaks another state is not progress."""
        def judge(theta):
            states, _ = self.engine.simulate(theta, self.S0)
            return float(self.obj.exact(states).min()), states[worst:worst + 1]
        return judge

    # ------------------------------------------------------------------ one outer iteration
    def step(self, state: State) -> Record:
        """Outer iteration j = state.iteration + 1; returns its history record."""
        t0 = time.perf_counter()
        cfg = self.cfg
        j = state.iteration + 1
        states_all, _ = self.engine.simulate(state.theta, self.S0)
        rho_all = self.obj.exact(states_all)
        worst = int(torch.argmin(rho_all))
        rho = float(rho_all[worst])
        state.observe(j, rho, cfg.stall.min_progress if self.stall is not None else 0.0)
        rate = None
        if cfg.stop.rule == "success_rate":
            if (j - 1) % cfg.stop.every == 0:
                rate = self.success_rate(state.theta, state.rng)
            done = rate is not None and rate > cfg.stop.rate
        else:
            done = rho > cfg.target
        start, validation_rate = None, None
        if done:
            done, start, validation_rate = self._validate(state.theta)
        head = dict(iteration=j, robustness=rho, worst_sample=worst, success_rate=rate,
                    validation_rate=validation_rate)
        if done:
            state.done = True
            return self._record(state, t0, Record(**head, method="done"))

        stalled = self.stall.act(state) if self.stall is not None else None
        warm = polished = None
        if stalled is not None and self.warm_starter is not None and state.warm_start_due():
            stalled, warm = "warm_start", self.warm_starter(state)  # each attempt's first stall's action
            state.warm_start_attempt = state.reinits
        elif stalled in ("escape", "best_escape", "restart") and self.polisher is not None and state.polish_due(
                cfg.stall.min_progress):
            state.polished_best, state.polishes = state.attempt_peak, state.polishes + 1
            stalled, polished = "polish", self.polisher(state)  # in place of the escape or restart
        if stalled == "reinit":
            assert self.initializer is not None  # StallPolicy reinitialises only with one
            state.theta = self.initializer(state.reinits).to(state.theta.device, state.theta.dtype)
            state.moments = Moments.zeros_like(state.theta)
            state.reinits += 1
            # a fresh attempt: its progress is measured from its own start, not against the run's
            # best (else every draw met a stall 200 iterations in, before it could climb: zoo
            # two_doors seed 103, eleven draws in 5000 iterations, none past -2), and its first
            # stall warm-starts it as the first stall did the initial weights
            state.stall_anchor = state.attempt_best = state.attempt_peak = state.polished_best = -math.inf
            state.attempt_peak_theta = None
            state.attempt_start = j + 1
        escape = stalled in ("escape", "best_escape")
        if stalled in ("restart", "reinit", "warm_start", "polish", "best_escape"):
            states_all, _ = self.engine.simulate(state.theta, self.S0)
            rho_new = self.obj.exact(states_all)
            worst = int(torch.argmin(rho_new))
            if stalled in ("warm_start", "polish"):
                state.warm_start_restarts = state.restarts  # its guard holds until the next stall
                satisfied, start = self._warm_start_satisfies(state, j, float(rho_new[worst]))
                if satisfied:
                    return self._record(state, t0, Record(**head, warm_start=warm, polish=polished, method="done"))
        it, tied = self._iteration(state, j, states_all, worst, escape=escape, s0=start)
        if state.warm_start is not None and self.cfg.warm_start.guard and state.restarts == state.warm_start_restarts:
            it = replace(it, guarded=True)  # until the next stall action
        update = self._standard(it) if cfg.algorithm == "standard" else self._algorithm1(it)
        state.theta, state.moments = update.theta, update.moments
        state.rejected_steps += it.adam.rejected
        if update.method == "rejected":
            state.rejected_smooth += 1
        else:
            state.updates[update.method] += 1
        notes = {k: getattr(update, k) for k in ("rho_critical", "rho_waypoint", "backoff_scale",
                                                 "gradient_backoff_scale", "bundle", "rho_smooth", "smooth_backoff_scale",
                                                 "zero_gradient", "reachable", "soft_b")}
        return self._record(state, t0, Record(**head, escape=True if escape else None,
                                              from_best=True if stalled == "best_escape" else None,
                                              restart=True if stalled == "restart" else None,
                                              reinit=state.reinits if stalled == "reinit" else None,
                                              warm_start=warm, polish=polished, tied=tied,
                                              method=update.method, **notes))

    def _warm_start_satisfies(self, state: State, j: int, rho: float) -> tuple[bool, torch.Tensor | None]:
        """The warm start's weights (min robustness `rho`) are the best so far: keep them as the
        best iterate; if they satisfy the spec (training and validation states), the run is done
        here, before an update of this iteration could lose them (it did: zoo narrow_passage seed
        106 went from the warm start's 0.11 to -0.59 and never satisfied again).  If they satisfy
        the training states only, the iteration goes on from the worst validation state (returned),
        as any iteration whose training states satisfy: from the worst training state, satisfied,
        zoo nested_sequence seed 1 went from 0.18 to -2.53 and never satisfied again."""
        start = None
        if self.cfg.stop.rule == "samples" and rho > self.cfg.target:
            done, start, _ = self._validate(state.theta)
            if done:
                state.robustness, state.done = rho, True  # the checkpoint holds the last iterate: these
                return True, None
        if rho > state.best_robustness:
            state.best_robustness, state.best_theta, state.best_iteration = rho, state.theta.clone(), j
        return False, start

    def _validate(self, theta) -> tuple[bool, torch.Tensor | None, float | None]:
        """The training states satisfy: (done, the worst validation state to go on from when some
        fail, the validation rate or None without validation states)."""
        checked = self.validation(theta)
        if checked is None or checked[0] >= 1.0:
            return True, None, None if checked is None else checked[0]
        assert self.V is not None  # validation() answers only when there are validation states
        return False, self.V[checked[1]], checked[0]

    def _record(self, state: State, t0: float, record: Record) -> Record:
        state.elapsed_s += time.perf_counter() - t0
        return replace(record, elapsed_s=state.elapsed_s, updates=dict(state.updates))

    def _iteration(self, state: State, j: int, states_all, worst: int, escape: bool,
                   s0=None) -> tuple[Iteration, int | None]:
        """Step 1: s0* (the worst training state, or a random one, or the given `s0`: the worst
        validation state) and rho_cur; with the tie mode also the tied states (and their number,
        for the record)."""
        from_S0 = self.cfg.initial_state == "worst" or self.initial_sampler is None
        rng = state.rng
        tied_idx = None
        if self.ties is not None and from_S0 and s0 is None and self.noise_sampler is None and len(self.S0) > 1:
            tied_idx = self.ties.tied(self.obj.exact(states_all))
        given = s0 is not None
        if s0 is None:
            s0 = self.S0[worst] if from_S0 else self.initial_sampler(rng)
        noise = None
        if self.noise_sampler is not None:
            drawn = self.noise_sampler(rng)
            if drawn is not None:
                ds0, noise = drawn
                s0 = s0 + ds0
        if given and noise is None:
            judge = self._judge_with_training(s0)
        elif self.ties is not None and from_S0 and noise is None and not given and len(self.S0) > 1:
            judge = self._judge_all(worst)
        else:
            judge = self._judge_from(s0, noise)
        rho, states = judge(state.theta)  # rho_cur exactly as the candidates' (batch 1, same noise)
        start = s0
        if self.perturbation is not None and self.cfg.algorithm == "dropout":
            start = self.perturbation.jitter(s0, rng)
        tied = None
        if tied_idx is not None and self.cfg.critical and len(tied_idx) > 1:
            tied = self.S0[tied_idx] + (start - s0)
        it = Iteration(j, state.theta, state.moments, s0, start, noise, judge, rho, states, rng,
                       AdamSteps(self.cfg.lr, j), tied, escape)
        return it, None if tied_idx is None else len(tied_idx)

    # ------------------------------------------------------------------ Algorithm 1
    def _algorithm1(self, it: Iteration) -> Update:
        if it.escape and self.soft is not None:  # a stall: this iteration is the soft smooth phase
            return self._soft_smooth(it)
        cand = self._candidates(it)
        critical = self.cfg.critical and not cand.vanished
        rho_c = rho_w = -math.inf
        st_c = st_w = None
        if critical:
            rho_c, st_c = it.judge(cand.critical[0])
        if self.waypoints:
            rho_w, st_w = it.judge(cand.waypoint[0])
        update: Update | None
        if critical and cand.reach is not None and rho_c == it.rho and self._reached(it, cand, st_c):
            update = Update("critical", *cand.critical)  # progress on the reachable pieces
        else:
            update = self._choose(it, cand, rho_c, st_c, rho_w, critical)
        if update is None and critical and cand.reach is None:
            update = self._back_off(it, cand)
        if update is None:
            update = self._soft_smooth(it) if cand.vanished else self._resmooth(it)
        if update.method == "rejected" and critical and self.bundle is not None:
            update = self._unstick(it, cand, update)
        return replace(update, rho_critical=rho_c if critical else None,
                       rho_waypoint=rho_w if self.waypoints else None,
                       zero_gradient=True if cand.reach is not None else None,
                       reachable=True if cand.reach is not None and not cand.vanished else None)

    def _candidates(self, it: Iteration) -> Candidates:
        """Step 2: theta_c and theta_w, N1 Adam steps each on their sampled gradients.

        With the soft objective on, a critical gradient that vanishes at theta_j (its predicate
        reads a state the actions cannot change) switches theta_c to the best critical predicate
        among the reachable states (`Objectives.reachable_critical`); where none has a gradient
        either, there is no critical candidate (`vanished`) and the soft smooth phase follows."""
        (th_c, m_c), (th_w, m_w) = (it.theta, it.moments), (it.theta, it.moments)
        first = None
        critical, reach, stuck = self.cfg.critical, None, False
        for i in range(self.cfg.N1 if self.cfg.critical or self.waypoints else 0):
            if not (critical or self.waypoints):
                break
            g_crit, g_wp = self._candidate_gradients(it, th_c, th_w, critical, reach)
            if i == 0 and critical and self.soft is not None and vanished(combine(g_crit) if g_crit else None):
                reach = self._reachable(it)
                g_crit = self._reachable_gradients(it, th_c, reach)
                if not g_crit or vanished(combine(g_crit)):
                    critical, stuck, g_crit = False, True, []
            if g_crit:
                g = combine(g_crit)
                first = g if first is None else first
                th_c, m_c = it.adam(th_c, g, m_c, self.cfg.N1)
            if g_wp is not None:
                th_w, m_w = it.adam(th_w, g_wp, m_w, self.cfg.N1)
        return Candidates((th_c, m_c), (th_w, m_w), first, stuck, reach)

    def _reachable(self, it: Iteration) -> torch.Tensor:
        """bool [K+1, n]: the states of the trajectory from it.start that the parameters
        influence, found by rolling out a small fixed perturbation of theta_j (an entry that
        does not move at all is one no parameter can change)."""
        gen = torch.Generator().manual_seed(0)
        theta = it.theta
        noise = torch.randn(theta.shape, generator=gen, dtype=theta.dtype).to(theta.device)
        delta = 1e-6 * (1 + theta.abs()) * noise
        start = it.start.reshape(1, -1)
        (s1, _), (s2, _) = self.engine.simulate_many([theta, theta + delta], start, it.batch_noise)
        return (s1[0] != s2[0]) & torch.isfinite(s2[0])

    def _reachable_gradients(self, it: Iteration, th_c, reach) -> list[torch.Tensor]:
        """The critical candidate's gradients at th_c with `reach` (see `_candidates`)."""
        rollout = (self.engine.simulate(th_c, it.tied) if it.tied is not None
                   else self.engine.simulate(th_c, it.start.reshape(1, -1), it.batch_noise))
        requests, _, _ = self._critical_requests(it, th_c, rollout, reach)
        return self.engine.vjp_many(requests) if requests else []

    def _critical_requests(self, it: Iteration, th_c, rollout, reach=None):
        """The critical gradient requests (one per tied state), with the critical sample set and
        the extra later draws of s0*'s; with `reach`, a critical predicate that reads no
        reachable state is replaced by the best reachable one."""
        cfg, K, rng = self.cfg, self.K, it.rng
        states, actions = rollout
        starts = [it.start] if it.tied is None else list(it.tied)
        requests: list[Vjp] = []
        T1 = extra = None
        for r, s in enumerate(starts):
            st = states[r:r + 1]
            crit = self.obj.critical(st)
            G = self.obj.critical_cotangent(st, crit)
            if reach is not None and not bool(((G != 0) & reach).any()):
                crit = self.obj.reachable_critical(st, reach)
                G = self.obj.critical_cotangent(st, crit)
            times, later = critical_times(crit.time if reach is None or crit.pred >= 0 else 0, cfg.N, K, rng)
            if r == 0:
                T1, extra = times, later
            if len(times):
                requests.append(self._request(th_c, s, actions[r], times, G, it))
        return requests, T1, extra

    def _candidate_gradients(self, it: Iteration, th_c, th_w, critical: bool = True,
                             reach=None) -> tuple[list[torch.Tensor], torch.Tensor | None]:
        """One inner step's sampled gradients: the critical predicate's at theta_c (one per tied
        state in tie mode) and the waypoint reward's at theta_w, on the critical sample set plus
        the extra later draws (a random set without the critical candidate)."""
        cfg, K, rng = self.cfg, self.K, it.rng
        critical = critical and cfg.critical
        rollout_c, rollout_w = self._candidate_rollouts(it, th_c, th_w, critical)
        requests: list[Vjp] = []
        T1 = extra = None
        if critical:
            requests, T1, extra = self._critical_requests(it, th_c, rollout_c, reach)
        n_crit = len(requests)
        if self.waypoints:
            T2 = np.sort(np.concatenate([T1, extra])) if T1 is not None else random_times(cfg.N, K, rng)
            states, actions = rollout_w
            requests.append(self._request(th_w, it.start, actions[0], T2,
                                          self.obj.waypoint_cotangent(states, T2), it))
        grads = self.engine.vjp_many(requests)
        return grads[:n_crit], (grads[n_crit] if self.waypoints else None)

    def _candidate_rollouts(self, it: Iteration, th_c, th_w, critical: bool = True):
        """The inner step's forward passes (the two candidates together where the engine can
        pair them; tie mode rolls theta_c out from every tied state)."""
        both = critical and self.waypoints
        start = it.start.reshape(1, -1)
        if both and it.tied is None:
            return self.engine.simulate_many([th_c, th_w], start, it.batch_noise)
        rollout_c = rollout_w = None
        if critical:
            rollout_c = (self.engine.simulate(th_c, it.tied) if it.tied is not None
                         else self.engine.simulate(th_c, start, it.batch_noise))
        if self.waypoints:
            rollout_w = self.engine.simulate(th_w, start, it.batch_noise)
        return rollout_c, rollout_w

    def _request(self, theta, s0, actions, times: np.ndarray, cotangent, it: Iteration) -> Vjp:
        live = torch.as_tensor(live_steps(times, self.K)[None], device=s0.device)
        return Vjp(theta, s0, actions, live, cotangent[None], it.noise)

    def _choose(self, it: Iteration, cand: Candidates, rho_c: float, st_c, rho_w: float,
                use_critical: bool = True) -> Update | None:
        """Step 3: the waypoint candidate if it improves (the critical one instead if it is better
        and keeps the waypoint reward), else the critical candidate if it does not lose (with
        strict progress: if it improves)."""
        critical = Update("critical", *cand.critical)
        use_critical = use_critical and self.cfg.critical
        if self.waypoints and rho_w > it.rho:
            if use_critical:
                J_cur = float(self.obj.waypoint_value(it.states)[0])
                J_c = float(self.obj.waypoint_value(st_c)[0])
                if J_c >= J_cur and rho_c > rho_w:
                    return critical
            return Update("waypoint", *cand.waypoint)
        if use_critical and (rho_c > it.rho or (rho_c == it.rho and not self.cfg.strict_progress)):
            return critical
        return None

    def _reached(self, it: Iteration, cand: Candidates, st_c) -> bool:
        """Whether theta_c, at an unchanged robustness, raised the best reachable critical value
        (the exact robustness cannot move before it passes the unreachable one)."""
        before = self.obj.reachable_critical(it.states, cand.reach).value
        after = self.obj.reachable_critical(st_c, cand.reach).value
        return after > before or (after == after and before != before)

    def _back_off(self, it: Iteration, cand: Candidates) -> Update | None:
        """Step 4: theta_j + (theta_c - theta_j) / 2^k for k = 1, 2, ... while the step exceeds
        epsilon; the first that strictly improves is taken, its moments blended by 1 / 2^k."""
        th_c, m_c = cand.critical
        delta = th_c - it.theta
        size, halvings = self._step_size(delta)
        found = self._backoff_along(it, delta, halvings)
        if found is not None:
            theta, scale = found
            return Update("critical", theta, it.moments.blend(m_c, 1 / scale), backoff_scale=scale)
        if self.gradient_backoff is not None:
            return self.gradient_backoff.try_(it, cand.gradient, size, halvings, self._backoff_along)
        return None

    def _step_size(self, delta: torch.Tensor) -> tuple[float, int]:
        """(inf-norm of the candidate's step, the paper's number of back-off tries for it)."""
        size = float(delta.abs().max()) if delta.numel() else 0.0
        return size, paper_halvings(size, self.cfg.epsilon)

    def _unstick(self, it: Iteration, cand: Candidates, refused: Update) -> Update:
        """Step 5b: the guard refused the smooth phase, so this iteration would leave theta_j as
        it is and the next one would try the same again (zoo patrol_500 stood still up to 200
        iterations, to its next stall, after its warm starts): the bundle step (PieceBundle)."""
        assert self.bundle is not None
        size, halvings = self._step_size(cand.critical[0] - it.theta)
        found = self.bundle.try_(it, size, halvings, self._piece_gradient(it), self._backoff_along)
        return refused if found is None else replace(found, rho_smooth=refused.rho_smooth)

    def _piece_gradient(self, it: Iteration):
        """theta -> ((predicate, time) of the critical piece from it.start, its gradient with every
        controller call before it live: a direction for a short step, not the sampled estimate)."""
        start = it.start.reshape(1, -1)

        def gradient_at(theta):
            states, actions = self.engine.simulate(theta, start, it.batch_noise)
            crit = self.obj.critical(states)
            G = self.obj.critical_cotangent(states, crit)
            times = np.arange(1, max(crit.time, 0) + 1)
            return (crit.pred, crit.time), self.engine.vjp_many([self._request(theta, it.start, actions[0], times, G, it)])[0]
        return gradient_at

    @staticmethod
    def _backoff_along(it: Iteration, delta, halvings: int) -> tuple[torch.Tensor, float] | None:
        """(theta_j + delta / scale, scale) for the first scale = 2, 4, ... (at most `halvings`
        tries) whose robustness strictly beats rho_cur; None if none does."""
        scale = 1.0
        for _ in range(halvings):
            scale *= 2
            cand = it.theta + delta / scale
            rho, _ = it.judge(cand)
            if rho > it.rho:
                return cand, scale
        return None

    def _resmooth(self, it: Iteration) -> Update:
        """Step 5: the smooth phase from theta_j, accepted as is (or reviewed by the guard, or
        after a warm start by AFTER_WARM_START); with
        annealing on, its sharpness follows the distance to satisfaction (SoftObjective.annealed)."""
        b = None
        if self.soft is not None and self.soft.anneal:
            b = self.soft.annealed(it.rho, self.cfg.b)
            it = replace(it, b=b)
        theta, mom = self._smooth_phase(it, it.theta, it.moments, it.start, it.tied)
        update = Update("smooth", theta, mom, soft_b=b)
        guard = self.guard if self.guard is not None else AFTER_WARM_START if it.guarded else None
        if guard is not None and not it.escape:
            return guard.review(it, update, self._backoff_along)
        return update

    def _soft_smooth(self, it: Iteration) -> Update:
        """The smooth phase on the soft objective (SoftObjective), accepted as is: the way out
        of a vanished critical gradient or a stall; the best iterate is kept regardless."""
        if self.soft is None:
            return self._resmooth(it)
        b = self.soft.b(self.obj.spread(it.states), self.cfg.b)
        theta, mom = self._smooth_phase(replace(it, b=b), it.theta, it.moments, it.start, it.tied)
        return Update("smooth", theta, mom, soft_b=b)

    # ------------------------------------------------------------------ smooth steps (both algorithms)
    def _smooth_phase(self, it: Iteration, theta, mom, start, tied=None):
        """N2 Adam steps on LB4TL from `start` (tie mode: the min-norm step over the tied starts)."""
        for _ in range(self.cfg.N2):
            if tied is not None and len(tied) > 1:
                g = combine([self._smooth_gradient(theta, s, it) for s in tied])
            else:
                g = self._smooth_gradient(theta, start, it)
            theta, mom = it.adam(theta, g, mom, self.cfg.N2)
        return theta, mom

    def _smooth_gradient(self, theta, s0, it: Iteration) -> torch.Tensor:
        """LB4TL gradient of the sampled trajectories: M disjoint subsets (time sampling) or all steps."""
        states, actions = self.engine.simulate(theta, s0.reshape(1, -1), it.batch_noise)
        _, G = self.obj.lb4tl_gradient(states) if it.b is None else self.obj.lb4tl_gradient(states, it.b)
        if not self.cfg.time_sampling:
            live = torch.as_tensor(np.ones((1, self.K), dtype=bool), device=s0.device)
            return self.engine.vjp(theta, s0, actions[0], live, G[None], it.noise)
        lives, cots = [], []
        for T in smooth_subsets(self.K, self.M, it.rng):
            mask = torch.zeros(self.K + 1, 1, dtype=G.dtype, device=G.device)
            mask[torch.as_tensor(T, device=G.device)] = 1
            lives.append(live_steps(T, self.K))
            cots.append(G * mask)
        live = torch.as_tensor(np.stack(lives), device=s0.device)
        return self.engine.vjp(theta, s0, actions[0], live, torch.stack(cots), it.noise)

    # ------------------------------------------------------------------ Algorithm 2
    def _standard(self, it: Iteration) -> Update:
        """One Adam step on the full-trajectory LB4TL gradient, or with time sampling N2 steps
        (a stall escape: on the soft objective)."""
        soft_b = None
        if it.escape and self.soft is not None:
            soft_b = self.soft.b(self.obj.spread(it.states), self.cfg.b)
            it = replace(it, b=soft_b)
        elif self.soft is not None and self.soft.anneal:
            soft_b = self.soft.annealed(it.rho, self.cfg.b)
            it = replace(it, b=soft_b)
        if not self.cfg.time_sampling:
            g = self._smooth_gradient(it.theta, it.s0, it)
            theta, mom = it.adam(it.theta, g, it.moments, 1)
        else:
            theta, mom = self._smooth_phase(it, it.theta, it.moments, it.s0)
        return Update("smooth", theta, mom, soft_b=soft_b)
