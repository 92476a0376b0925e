"""Beyond-the-paper behaviours of Algorithm 1, each a strategy that plugs into one step.

| strategy         | setting             | plugs into                                           |
|------------------|---------------------|------------------------------------------------------|
| `TieMode`        | [train.ties]        | the critical gradient and how candidates are judged  |
| `GradientBackoff`| gradient_backoff    | after the paper's back-off fails                     |
| `Guard`          | [train.guard]       | the acceptance of the smooth phase                   |
| `PieceBundle`    | bundle              | a smooth phase the guard refused                     |
| `StallPolicy`    | [train.stall]       | the start of an iteration                            |
| `Perturbation`   | perturbation        | the start where gradients are taken                  |
| `SoftObjective`  | [train.soft]        | a vanished critical gradient, a stall escape         |
| strict progress  | strict_progress     | the choice (an unchanged robustness is not progress) |

`faithful = true` sets all of them off (config.TrainConfig), so the trainer builds none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..config import Guard as GuardConfig, Soft as SoftConfig, Stall as StallConfig, Ties as TiesConfig
from .adam import Moments
from .minnorm import min_norm_weights

if TYPE_CHECKING:
    from .algorithm import Iteration, State, Update


def combine(grads: list[torch.Tensor]) -> torch.Tensor:
    """The min-norm point of the gradients' hull (a direction that raises every tied objective);
    the first (s0*'s) gradient where no direction raises them all."""
    if len(grads) == 1:
        return grads[0]
    G = torch.stack(grads)
    if not bool(torch.isfinite(G).all()):
        return grads[0]
    lam = min_norm_weights(G.cpu().numpy())
    if lam is None:
        return grads[0]
    return torch.as_tensor(lam, dtype=G.dtype, device=G.device) @ G


@dataclass(frozen=True)
class TieMode:
    """Several training states nearly tied for the worst: the gradient of one lowers another
    (the worst state changes from one iteration to the next), so the critical candidate climbs
    the `lowest` lowest states and all within `tolerance` of the worst at once (the min-norm
    combination of their critical gradients, `combine`), the smooth phase likewise, and
    candidates are judged by the min over all training states."""

    tolerance: float
    limit: int
    lowest: int = 1

    @staticmethod
    def of(cfg: TiesConfig) -> TieMode | None:
        return TieMode(cfg.tolerance, cfg.limit, cfg.lowest) if cfg.tolerance > 0 or cfg.lowest > 1 else None

    def tied(self, rho: torch.Tensor) -> list[int]:
        """Training states (exact robustness `rho` [S]): the `lowest` lowest and those within the
        tolerance of the minimum, lowest first (the worst, s0*, first), at most `limit`."""
        order = torch.argsort(rho, stable=True).tolist()
        worst = float(rho[order[0]])
        return [k for i, k in enumerate(order)
                if i < self.lowest or float(rho[k]) <= worst + self.tolerance][:self.limit]


@dataclass(frozen=True)
class GradientBackoff:
    """When the back-off along theta_c - theta_j fails, back off along the critical gradient at
    theta_j (an ascent direction there, where the candidate's step carries the Adam momentum of
    earlier iterations), scaled to the same size and tried as often."""

    def try_(self, it: Iteration, gradient: torch.Tensor | None, size: float, halvings: int,
             backoff) -> Update | None:
        from .algorithm import Update
        gsize = float(gradient.abs().max()) if gradient is not None else 0.0
        if not (halvings and math.isfinite(gsize) and gsize > 0):
            return None
        found = backoff(it, gradient * (size / gsize), halvings)
        if found is None:
            return None
        theta, scale = found
        return Update("critical", theta, it.moments, gradient_backoff_scale=scale)


@dataclass(frozen=True)
class PieceBundle:
    """A step for the exact robustness at a kink, where the guard refused the smooth phase and
    the candidate's back-off failed: the iteration would leave theta_j as it is.

    The exact robustness is a max-min of predicate pieces; near a kink the critical piece's
    gradient g_1 raises it but lowers a piece that takes over within a tiny step, so no step
    along g_1 or the candidate gains.  The bundle collects the pieces that take over: step
    along d = the min-norm point of conv{g_1..g_r} (`combine`: g_i . d >= |d|^2 > 0, so a short
    step raises every collected piece), backed off as the candidate's step (`size`, `halvings`);
    where every try loses, the critical piece at the shortest try joins the bundle, at most
    `rounds` times (Kiwiel's bundle and Burke, Lewis and Overton's gradient sampling for
    nonsmooth maximisation work the same way).  Measured on zoo patrol_500 seed 101 at its
    fixed point (-0.0436): g_1 alone gains only for steps up to 1e-6 (+0.0017); three pieces
    gain +0.0064 with a step of 1e-3."""

    rounds: int = 4

    def try_(self, it: Iteration, size: float, halvings: int, gradient_at, backoff) -> Update | None:
        from .algorithm import Update
        if not (halvings and math.isfinite(size) and size > 0):
            return None
        grads: list[torch.Tensor] = []
        seen: set = set()
        probe = it.theta
        for _ in range(self.rounds):
            piece, g = gradient_at(probe)
            if piece in seen or not bool(torch.isfinite(g).all()) or not float(g.abs().max()) > 0:
                return None
            seen.add(piece)
            grads.append(g)
            d = combine(grads)
            dmax = float(d.abs().max())
            if not (math.isfinite(dmax) and dmax > 0):
                return None
            delta = d * (2 * size / dmax)  # `backoff` halves first: its first try is a step of `size`
            found = backoff(it, delta, halvings)
            if found is not None:
                theta, scale = found
                return Update("critical", theta, it.moments, gradient_backoff_scale=scale / 2, bundle=len(grads))
            probe = it.theta + delta / 2 ** halvings  # the shortest try: whose piece took over there
        return None


SMOOTH_BACKOFF_HALVINGS = 10  # guarded smooth phase: try steps 1/2 .. 1/1024 before refusing it


@dataclass(frozen=True)
class Guard:
    """Refuse a smooth phase that loses more than `tolerance` of rho(theta_j) (the paper accepts
    it unconditionally); first back off along it, since near a tie of critical predicates a
    short LB4TL step raises all of them where the critical direction cannot."""

    tolerance: float

    @staticmethod
    def of(cfg: GuardConfig) -> Guard | None:
        return Guard(cfg.tolerance) if cfg.enabled else None

    def review(self, it: Iteration, smooth: Update, backoff) -> Update:
        rho_s, _ = it.judge(smooth.theta)
        smooth = replace(smooth, rho_smooth=rho_s)
        if rho_s >= it.rho - self.tolerance:
            return smooth
        found = backoff(it, smooth.theta - it.theta, SMOOTH_BACKOFF_HALVINGS)
        if found is not None:
            theta, scale = found
            return replace(smooth, theta=theta, moments=it.moments.blend(smooth.moments, 1 / scale),
                           smooth_backoff_scale=scale)
        return replace(smooth, method="rejected", theta=it.theta, moments=it.moments)


@dataclass(frozen=True)
class StallPolicy:
    """After `iterations` iterations without significant progress: `escape` replaces this
    iteration by the soft smooth phase (SoftObjective, or the plain one where it is off),
    unchecked by the guard; `restart` goes back to the best iterate with fresh Adam moments.
    With `reinit` = r > 0, the stall action after r in a row without a new best of the attempt
    starts a fresh attempt from fresh random weights instead, once the attempt has gone without
    a new best at least as long as it took to reach its best (`State.stuck`: a run's time to
    success is heavy-tailed over its initial weights, and sequential restarts cut the tail, but
    a slow climber that still climbs keeps its attempt).  The best iterate is kept for the final
    controller."""

    iterations: int
    action: str
    reinit: int = 0
    from_best: bool = False

    @staticmethod
    def of(cfg: StallConfig, can_reinit: bool = False) -> StallPolicy | None:
        return (StallPolicy(cfg.iterations, cfg.action, cfg.reinit if can_reinit else 0, cfg.from_best)
                if cfg.iterations > 0 else None)

    def act(self, state: State) -> str | None:
        """The action taken on `state` ("escape", "best_escape": the escape from the best
        iterate, "restart" or "reinit"), or None (no stall)."""
        if state.since_best < self.iterations:
            return None
        state.restarts += 1
        state.since_best = 0
        if self.reinit and state.stall_streak >= self.reinit and state.stuck():
            state.stall_streak = 0
            return "reinit"  # the trainer draws the weights
        state.stall_streak += 1
        behind = state.best_theta is not None and state.robustness < state.best_robustness
        if self.action == "restart" or (self.from_best and behind):
            state.theta, state.moments = state.best_theta.clone(), Moments.zeros_like(state.theta)
        if self.action == "escape" and self.from_best and behind:
            return "best_escape"
        return self.action


@dataclass(frozen=True)
class Perturbation:
    """Gradients from s0 + U[-p, p]^n, drawn once per iteration (the reference implementation's
    multi-agent case); candidates are still judged from s0."""

    p: float

    @staticmethod
    def of(p: float) -> Perturbation | None:
        return Perturbation(p) if p > 0 else None

    def jitter(self, s0: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        u = torch.as_tensor(rng.random(s0.shape[-1]), dtype=s0.dtype, device=s0.device)
        return s0 + self.p * (2 * u - 1)


VANISHED = 1e-10  # a gradient this small moves Adam (eps = 1e-8) by ~nothing: the step is unreachable


def vanished(gradient: torch.Tensor | None) -> bool:
    """Whether a critical gradient is zero or too small to move the parameters (its predicate
    sits at a step the actions cannot reach: step 0, a state they do not influence within the
    remaining steps, a saturated actuator)."""
    if gradient is None:
        return True
    size = float(gradient.abs().max()) if gradient.numel() else 0.0
    return math.isfinite(size) and size <= VANISHED


@dataclass(frozen=True)
class SoftObjective:
    """Where the critical direction cannot improve, ascend LB4TL with a sharpness relative to
    the predicates' spread: with the task's b, a smooth max over values tens of units apart
    weighs only its maximum (exp(-b d)), which may be the very step the actions cannot reach."""

    sharpness: float
    anneal: bool = False

    @staticmethod
    def of(cfg: SoftConfig) -> SoftObjective | None:
        return SoftObjective(cfg.sharpness, cfg.anneal) if cfg.enabled else None

    def b(self, spread: float, b: float) -> float:
        """b_soft = min(b, sharpness / spread) (b itself for a spread of zero)."""
        if not (math.isfinite(spread) and spread > 0):
            return b
        return min(b, self.sharpness / spread)

    def annealed(self, rho: float, b: float) -> float:
        """The regular smooth phase's sharpness: b_j = min(b, sharpness / |rho_j|), soft while
        the robustness is far from 0 (in the user's units), the task's b as it nears 0 (LB4TL's
        gap, ~log(n) / b_j, shrinks with the distance to satisfaction)."""
        return self.b(abs(rho), b) if math.isfinite(rho) else b
