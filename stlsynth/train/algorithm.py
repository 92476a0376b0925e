"""Algorithm 1 (controller dropout) and Algorithm 2 (standard gradient ascent) of the paper.

One `Trainer.step()` is one outer iteration j: evaluate theta_j from every training initial state,
stop if the worst exact robustness beats the target, otherwise update theta.  Algorithm 1 follows
the reference code (shared/reference/seed_code.md 3.4) with exact gradients of the sampled
trajectories:

1. s0* = the worst training initial state (or a random one); rho_cur = its robustness.
2. Two candidates from theta_j, each with a copy of the Adam moments: theta_c follows the critical
   predicate, theta_w the waypoint reward; N1 Adam steps each (gradient / N1, count t = j).
3. If rho(theta_w) > rho_cur: take theta_w, or theta_c if it is at least as good and does not lose
   waypoint reward; else if rho(theta_c) >= rho_cur: take theta_c; else back off along
   theta_c - theta_j, halving the step while it is larger than epsilon (accept on strict
   improvement, blending the moments); else the smooth phase: N2 Adam steps on LB4TL, each over M
   disjoint random subsets of 1..K (time sampling) or the whole trajectory, accepted as is.

Tie mode (tie_tolerance > 0, beyond the paper): every training state (with tie_conjuncts: every
(training state, top-level conjunct) pair) within the tolerance of the worst gets a critical gradient in step 2, and the critical candidate
follows the min-norm point of their hull (minnorm.py), which raises all of them; candidates are
judged by the min over all training states.  gradient_backoff adds, before the smooth phase, a
back-off along that gradient at theta_j itself.

Algorithm 2 is the smooth phase alone, every iteration: full BPTT of LB4TL (one step), or with time
sampling N2 steps over M subsets.  All randomness comes from one numpy Generator whose state is
part of the checkpoint, so a resumed run continues the same sequence.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .adam import Moments, adam_ascent
from .minnorm import min_norm_weights
from .objectives import Objectives
from .sampling import critical_times, live_steps, random_times, smooth_subsets


# Defaults beyond the paper, chosen by measurement (bench/reliability.py, docs/results.md).
DEFAULT_LR = 3e-3           # measured: fewer iterations than 1e-3 on every Dubins horizon and quad_landing;
                            # multi_dubins10 and quad12_hoops stall at it and pin the paper's 1e-3 (faithful)
DEFAULT_SMOOTH_GUARD = False  # the guard sped up Dubins but trapped the multi-agent task (results.md)
DEFAULT_SMOOTH_MOMENTS = "shared"
DEFAULT_STALL = 0
DEFAULT_ACCEPT_ALL = False  # measured: 9x the evaluation cost on quad_landing for no gain
DEFAULT_TIE_TOLERANCE = 0.0
DEFAULT_GRADIENT_BACKOFF = False
STALL_DELTA = 1e-6          # an improvement smaller than this does not reset the stall counter
SMOOTH_BACKOFF_HALVINGS = 10  # guarded smooth phase: try steps 1/2 .. 1/1024 before refusing it


@dataclass(frozen=True)
class Settings:
    """Resolved algorithm settings (the task's [train] section plus CLI overrides)."""

    algorithm: str
    M: int
    N: int
    N1: int
    N2: int
    epsilon: float
    b: float
    lr: float
    max_iterations: int
    target: float
    initial_state: str
    critical: bool
    waypoints: bool
    time_sampling: bool
    seed: int
    stop: str = "samples"
    success_rate: float = 0.95
    check_every: int = 50
    check_samples: int = 100
    faithful: bool = False
    smooth_guard: bool = False
    smooth_tolerance: float = 0.0
    smooth_moments: str = "shared"
    stall_iterations: int = 0
    accept_all: bool = False
    perturbation: float = 0.0
    stall_action: str = "escape"
    tie_tolerance: float = 0.0
    tie_limit: int = 10
    gradient_backoff: bool = False
    tie_conjuncts: bool = False

    @staticmethod
    def from_task(task, objectives: Objectives) -> "Settings":
        t = task.config.train
        K = task.steps
        ts = t.time_sampling if t.time_sampling is not None else t.algorithm == "dropout"
        f = t.faithful

        def pick(value, default, faithful_value):
            return value if value is not None else (faithful_value if f else default)
        return Settings(t.algorithm, t.M if t.M is not None else max(1, K // 5), t.N, t.N1, t.N2,
                        t.epsilon, t.b, pick(t.lr, DEFAULT_LR, 1e-3), t.max_iterations, t.target,
                        t.initial_state, t.critical, objectives.has_waypoints, ts, t.seed, t.stop,
                        t.success_rate, t.check_every, t.check_samples, f,
                        pick(t.smooth_guard, DEFAULT_SMOOTH_GUARD, False), t.smooth_tolerance,
                        pick(t.smooth_moments, DEFAULT_SMOOTH_MOMENTS, "shared"),
                        pick(t.stall_iterations, DEFAULT_STALL, 0),
                        pick(t.accept_all, DEFAULT_ACCEPT_ALL, False), t.perturbation, t.stall_action,
                        pick(t.tie_tolerance, DEFAULT_TIE_TOLERANCE, 0.0), t.tie_limit,
                        pick(t.gradient_backoff, DEFAULT_GRADIENT_BACKOFF, False), t.tie_conjuncts)


@dataclass
class State:
    """Everything a resumed run needs: parameters, moments, counters, the RNG."""

    theta: torch.Tensor
    moments: Moments
    iteration: int = 0                       # iterations evaluated so far
    best_theta: torch.Tensor | None = None
    best_robustness: float = -math.inf
    robustness: float = -math.inf            # min exact robustness of the latest evaluated theta
    initial_robustness: float | None = None
    updates: dict = field(default_factory=lambda: {"waypoint": 0, "critical": 0, "smooth": 0})
    rejected_steps: int = 0                  # Adam steps skipped for a non-finite gradient
    rejected_smooth: int = 0                 # smooth phases refused by the guard
    restarts: int = 0                        # stall restarts from the best iterate
    since_best: int = 0                      # iterations since the best robustness improved
    smooth_moments: Moments | None = None    # the smooth phase's own moments (smooth_moments = own)
    done: bool = False                       # the target was reached
    elapsed_s: float = 0.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))


class Trainer:
    def __init__(self, task, engine, objectives: Objectives, settings: Settings,
                 train_states: torch.Tensor, initial_sampler=None, noise_sampler=None):
        self.task, self.engine, self.obj, self.cfg = task, engine, objectives, settings
        self.S0 = train_states
        self.K = task.steps
        self.initial_sampler = initial_sampler  # rng -> s0 [n] (random initial states)
        self.noise_sampler = noise_sampler      # rng -> (s0 perturbation [n], process noise [K, n]) or None
        self._worst: int | None = None          # index of s0* in S0 this iteration (None: s0 not from S0)
        self._tied: list[tuple[int, int]] = []  # (training state, conjunct) pairs tied with the worst, worst first
        self._escape = False                    # this iteration's smooth phase bypasses the guard

    # ----------------------------------------------------------------- helpers
    def _rho(self, theta, s0, noise=None) -> tuple[float, torch.Tensor]:
        """The robustness a candidate is judged by, and its trajectory from s0 [1, K+1, n].

        The paper: from s0* alone.  accept_all or tie mode: the min over all training initial
        states, so an update that helps s0* but breaks another state is not progress.
        """
        if (self.cfg.accept_all or self.cfg.tie_tolerance > 0) and noise is None and self._worst is not None:
            states, _ = self.engine.simulate(theta, self.S0)
            return float(self.obj.exact(states).min()), states[self._worst:self._worst + 1]
        states, _ = self.engine.simulate(theta, s0.reshape(1, -1), noise=None if noise is None else noise[None])
        return float(self.obj.exact(states)[0]), states

    def _backoff(self, theta, delta, halvings: int, rho_cur: float, s0, noise):
        """(theta + delta / scale, scale) for the first scale = 2, 4, ... (at most `halvings`
        tries) whose robustness strictly beats rho_cur; None if none does."""
        scale = 1.0
        for _ in range(halvings):
            scale *= 2
            cand = theta + delta / scale
            rho, _ = self._rho(cand, s0, noise)
            if rho > rho_cur:
                return cand, scale
        return None

    @staticmethod
    def _halvings(size: float, epsilon: float) -> int:
        """Tries of the paper's back-off: halve a step of inf-norm `size` while it exceeds epsilon."""
        n = 0
        while math.isfinite(size) and size / 2.0 ** n > epsilon:
            n += 1
        return n

    def _adam(self, theta, grad, mom, t, scale, state: State):
        if not bool(torch.isfinite(grad).all()):
            state.rejected_steps += 1
            return theta, mom
        return adam_ascent(theta, grad / scale, mom, t, self.cfg.lr)

    def _vjp_job(self, theta, s0, actions, lives: list[np.ndarray], cots: list[torch.Tensor], noise):
        """The engine's vjp arguments for Q = len(lives) sampled sets of one recorded run."""
        live = torch.as_tensor(np.stack(lives), device=s0.device)
        return theta, s0, actions[0], live, torch.stack(cots), noise

    def _vjp(self, theta, s0, actions, lives: list[np.ndarray], cots: list[torch.Tensor], noise):
        return self.engine.vjp(*self._vjp_job(theta, s0, actions, lives, cots, noise))

    def _smooth_grad(self, theta, s0, noise, rng) -> torch.Tensor:
        """LB4TL gradient of the sampled trajectories: M subsets (time sampling) or all steps."""
        states, actions = self.engine.simulate(theta, s0.reshape(1, -1), None if noise is None else noise[None])
        _, G = self.obj.lb4tl_gradient(states)
        if not self.cfg.time_sampling:
            return self._vjp(theta, s0, actions, [np.ones(self.K, dtype=bool)], [G], noise)
        lives, cots = [], []
        for T in smooth_subsets(self.K, self.cfg.M, rng):
            mask = torch.zeros(self.K + 1, 1, dtype=G.dtype, device=G.device)
            mask[torch.as_tensor(T, device=G.device)] = 1
            lives.append(live_steps(T, self.K))
            cots.append(G * mask)
        return self._vjp(theta, s0, actions, lives, cots, noise)

    def _smooth_phase(self, theta, mom, t, s0, noise, state: State, starts=None):
        """N2 Adam steps on LB4TL from s0 (or the min-norm step over several tied starts)."""
        for _ in range(self.cfg.N2):
            if starts is not None and len(starts) > 1:
                g = self._combine([self._smooth_grad(theta, s, noise, state.rng) for s in starts])
            else:
                g = self._smooth_grad(theta, s0, noise, state.rng)
            theta, mom = self._adam(theta, g, mom, t, self.cfg.N2, state)
        return theta, mom

    @staticmethod
    def _combine(grads: list[torch.Tensor]) -> torch.Tensor:
        """The min-norm point of the gradients' hull (raises every tied objective); the first
        (s0*'s) gradient where no direction raises them all."""
        if len(grads) == 1:
            return grads[0]
        G = torch.stack(grads)
        if not bool(torch.isfinite(G).all()):
            return grads[0]
        lam = min_norm_weights(G.cpu().numpy())
        if lam is None:
            return grads[0]
        return torch.as_tensor(lam, dtype=G.dtype, device=G.device) @ G

    # ------------------------------------------------------------------- one iteration
    def evaluate(self, theta) -> torch.Tensor:
        states, _ = self.engine.simulate(theta, self.S0)
        return self.obj.exact(states)

    def tie_pairs(self, states) -> list[tuple[int, int]]:
        """(training state, conjunct) pairs whose exact robustness (trajectories [S, K+1, n] from
        the training states) is within tie_tolerance of the minimum, lowest first, at most
        tie_limit; conjunct -1 is the whole spec (tie_conjuncts off, or one conjunct)."""
        split = self.cfg.tie_conjuncts and bool(self.obj.parts)
        P = self.obj.part_exact(states) if split else self.obj.exact(states)[:, None]  # [S, C]
        flat = P.reshape(-1)
        order = torch.argsort(flat, stable=True).tolist()
        lowest = float(flat[order[0]])
        C = P.shape[1]
        pairs = [(k // C, k % C if split else -1) for k in order
                 if float(flat[k]) <= lowest + self.cfg.tie_tolerance]
        return pairs[:self.cfg.tie_limit]

    def success_rate(self, theta, rng) -> float:
        """Fraction of check_samples fresh random (noisy) rollouts with exact robustness > target."""
        n = self.cfg.check_samples
        s0 = torch.stack([self.initial_sampler(rng) for _ in range(n)])
        noise = None
        if self.noise_sampler is not None:
            draws = [self.noise_sampler(rng) for _ in range(n)]
            s0 = s0 + torch.stack([d[0] for d in draws])
            noise = torch.stack([d[1] for d in draws])
        states, _ = self.engine.simulate(theta, s0, noise)
        return float((self.obj.exact(states) > self.cfg.target).double().mean())

    def step(self, state: State) -> dict:
        """Outer iteration j = state.iteration + 1; returns its history record."""
        t0 = time.perf_counter()
        cfg, rng = self.cfg, state.rng
        j = state.iteration + 1
        states_all, _ = self.engine.simulate(state.theta, self.S0)
        rho_all = self.obj.exact(states_all)
        worst = int(torch.argmin(rho_all))
        rho_cur = float(rho_all[worst])
        state.iteration, state.robustness = j, rho_cur
        if state.initial_robustness is None:
            state.initial_robustness = rho_cur
        if rho_cur > state.best_robustness + STALL_DELTA or state.best_theta is None:
            state.since_best = 0
        else:
            state.since_best += 1  # no significant progress (a stall restart counts these)
        if rho_cur > state.best_robustness or state.best_theta is None:
            state.best_robustness, state.best_theta = rho_cur, state.theta.clone()
        record = {"iteration": j, "robustness": rho_cur, "worst_sample": worst}
        if cfg.stop == "success_rate":
            done = False
            if (j - 1) % cfg.check_every == 0:
                rate = self.success_rate(state.theta, rng)
                record["success_rate"] = rate
                done = rate > cfg.success_rate
        else:
            done = rho_cur > cfg.target
        if done:
            state.done = True
            record["method"] = "done"
            state.elapsed_s += time.perf_counter() - t0
            record["elapsed_s"] = state.elapsed_s
            return record

        self._escape = False
        if cfg.stall_iterations and state.since_best >= cfg.stall_iterations and cfg.stall_action == "escape":
            # stuck behind the guard: let this iteration's smooth phase through unguarded (the
            # paper's behaviour, which measured better at leaving local optima); the best
            # iterate is kept for the final controller
            self._escape = True
            state.restarts += 1
            state.since_best = 0
            record["escape"] = True
        elif cfg.stall_iterations and state.since_best >= cfg.stall_iterations:
            # no progress for a while: back to the best iterate, with fresh moments
            state.theta, state.moments = state.best_theta.clone(), Moments.zeros_like(state.theta)
            state.smooth_moments = None
            state.restarts += 1
            state.since_best = 0
            record["restart"] = True
            states_all, _ = self.engine.simulate(state.theta, self.S0)
            worst = int(torch.argmin(self.obj.exact(states_all)))
        from_S0 = cfg.initial_state == "worst" or self.initial_sampler is None
        self._worst = worst if from_S0 else None
        self._tied = []
        if cfg.tie_tolerance > 0 and from_S0 and self.noise_sampler is None and \
                (len(self.S0) > 1 or (cfg.tie_conjuncts and self.obj.parts)):
            self._tied = self.tie_pairs(states_all)
            record["tied"] = len(self._tied)
        s0 = self.S0[worst] if from_S0 else self.initial_sampler(rng)
        noise = None
        if self.noise_sampler is not None:
            drawn = self.noise_sampler(rng)
            if drawn is not None:
                ds0, noise = drawn
                s0 = s0 + ds0
        # candidates are compared with rho_cur computed exactly as theirs (batch 1, same noise)
        rho_cur, st_cur = self._rho(state.theta, s0, noise)
        if cfg.algorithm == "standard":
            state.theta, state.moments = self._standard(state, j, s0, noise)
            state.updates["smooth"] += 1
            record["method"] = "smooth"
        else:
            s0g = s0
            if cfg.perturbation > 0:  # the reference's multi-agent trick: gradients from a jittered start
                s0g = s0 + cfg.perturbation * (2 * torch.as_tensor(rng.random(s0.shape[-1]), dtype=s0.dtype,
                                                                  device=s0.device) - 1)
            method = self._dropout(state, j, s0, noise, rho_cur, st_cur, record, s0g)
            if method in state.updates:
                state.updates[method] += 1
            record["method"] = method
        state.elapsed_s += time.perf_counter() - t0
        record["elapsed_s"] = state.elapsed_s
        return record

    def _standard(self, state, j, s0, noise):
        theta, mom = state.theta, state.moments
        if not self.cfg.time_sampling:
            g = self._smooth_grad(theta, s0, noise, state.rng)
            return self._adam(theta, g, mom, j, 1, state)
        return self._smooth_phase(theta, mom, j, s0, noise, state)

    def _dropout(self, state: State, j: int, s0, noise, rho_cur: float, st_cur, record: dict,
                 s0g=None) -> str:
        """One Algorithm 1 update; gradients from s0g (s0, or a jittered s0), judgements from s0."""
        s0g = s0 if s0g is None else s0g
        cfg, rng, K = self.cfg, state.rng, self.K
        theta, mom = state.theta, state.moments
        th_c, m_c = theta, mom
        th_w, m_w = theta, mom
        nz = None if noise is None else noise[None]
        both = cfg.critical and cfg.waypoints
        start = s0g.reshape(1, -1)
        # tied (state, conjunct) pairs, the worst first: the critical candidate climbs them at once
        pairs = self._tied if cfg.critical and len(self._tied) > 1 else None
        tied = rows = None
        if pairs is not None:
            idx = list(dict.fromkeys(i for i, _ in pairs))  # the tied training states, in order
            rows = {i: r for r, i in enumerate(idx)}
            tied = self.S0[idx] + (s0g - s0)
        g_first = None
        for _ in range(cfg.N1 if cfg.critical or cfg.waypoints else 0):
            # the two candidates are independent: their rollouts and VJPs go to the engine
            # together (two threads in the compiled engine); the random stream is used in the
            # same order as one candidate after the other
            if both and tied is None:
                (st_c, ac_c), (st_w, ac_w) = self.engine.simulate_many([th_c, th_w], start, nz)
            jobs, owners = [], []
            T1 = extra = None
            if cfg.critical:
                if tied is not None:
                    st_m, ac_m = self.engine.simulate(th_c, tied)
                elif not both:
                    st_c, ac_c = self.engine.simulate(th_c, start, nz)
                for n, (i, part) in enumerate([(None, -1)] if pairs is None else pairs):
                    r = 0 if pairs is None else rows[i]
                    st_i, ac_i, s_i = (st_c, ac_c, s0g) if pairs is None else (st_m[r:r + 1], ac_m[r:r + 1], tied[r])
                    crit = self.obj.critical(st_i, part)
                    Ti, ex = critical_times(crit.time, cfg.N, K, rng)
                    if n == 0:
                        T1, extra = Ti, ex
                    if len(Ti):
                        G = self.obj.critical_cotangent(st_i, crit)
                        jobs.append(self._vjp_job(th_c, s_i, ac_i, [live_steps(Ti, K)], [G], noise))
                        owners.append("critical")
            if cfg.waypoints:
                T2 = np.sort(np.concatenate([T1, extra])) if T1 is not None else random_times(cfg.N, K, rng)
                if not both or tied is not None:
                    st_w, ac_w = self.engine.simulate(th_w, start, nz)
                G = self.obj.waypoint_cotangent(st_w, T2)
                jobs.append(self._vjp_job(th_w, s0g, ac_w, [live_steps(T2, K)], [G], noise))
                owners.append("waypoint")
            grads = self.engine.vjp_many(jobs)
            g_crit = [g for owner, g in zip(owners, grads) if owner == "critical"]
            if g_crit:
                g = self._combine(g_crit)
                if g_first is None:
                    g_first = g  # the ascent direction at theta_j itself (gradient back-off)
                th_c, m_c = self._adam(th_c, g, m_c, j, cfg.N1, state)
            for owner, g in zip(owners, grads):
                if owner == "waypoint":
                    th_w, m_w = self._adam(th_w, g, m_w, j, cfg.N1, state)

        # choose
        rho_c = rho_w = -math.inf
        if cfg.critical:
            rho_c, st_c = self._rho(th_c, s0, noise)
            record["rho_critical"] = rho_c
        if cfg.waypoints:
            rho_w, st_w = self._rho(th_w, s0, noise)
            record["rho_waypoint"] = rho_w
            if rho_w > rho_cur:
                if cfg.critical:
                    J_cur = float(self.obj.waypoint_value(st_cur)[0])
                    J_c = float(self.obj.waypoint_value(st_c)[0])
                    if J_c >= J_cur and rho_c > rho_w:
                        state.theta, state.moments = th_c, m_c
                        return "critical"
                state.theta, state.moments = th_w, m_w
                return "waypoint"
        if cfg.critical and rho_c >= rho_cur:
            state.theta, state.moments = th_c, m_c
            return "critical"
        if cfg.critical:
            delta = th_c - theta
            size = float(delta.abs().max()) if delta.numel() else 0.0
            halvings = self._halvings(size, cfg.epsilon)
            found = self._backoff(theta, delta, halvings, rho_cur, s0, noise)
            if found is not None:
                record["backoff_scale"] = found[1]
                state.theta, state.moments = found[0], mom.blend(m_c, 1 / found[1])
                return "critical"
            gsize = float(g_first.abs().max()) if cfg.gradient_backoff and g_first is not None else 0.0
            if halvings and math.isfinite(gsize) and gsize > 0:
                # the candidate's direction carries the Adam momentum of earlier iterations and
                # need not climb at theta_j; the (min-norm) critical gradient at theta_j does
                found = self._backoff(theta, g_first * (size / gsize), halvings, rho_cur, s0, noise)
                if found is not None:
                    record["gradient_backoff_scale"] = found[1]
                    state.theta = found[0]
                    return "critical"
        own = cfg.smooth_moments == "own"
        start_mom = (state.smooth_moments or Moments.zeros_like(theta)) if own else mom
        th_s, m_s = self._smooth_phase(theta, start_mom, j, s0g, noise, state, starts=tied)
        if cfg.smooth_guard and not self._escape:
            rho_s, _ = self._rho(th_s, s0, noise)
            record["rho_smooth"] = rho_s
            if not rho_s >= rho_cur - cfg.smooth_tolerance:
                # back off along the smooth direction too: near a tie of critical predicates a
                # short LB4TL step raises all of them, where the critical direction cannot
                found = self._backoff(theta, th_s - theta, SMOOTH_BACKOFF_HALVINGS, rho_cur, s0, noise)
                if found is not None:
                    cand, scale = found
                    record["smooth_backoff_scale"] = scale
                    state.theta = cand
                    if own:
                        state.smooth_moments = start_mom.blend(m_s, 1 / scale)
                    else:
                        state.moments = mom.blend(m_s, 1 / scale)
                    return "smooth"
                state.rejected_smooth += 1
                return "rejected"
        state.theta = th_s
        if own:
            state.smooth_moments = m_s
        else:
            state.moments = m_s
        return "smooth"
