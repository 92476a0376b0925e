"""The training objectives and their gradients w.r.t. the (true) trajectory.

Each returns a cotangent `G [K+1, n]` -- dJ/ds_t on the states the objective reads -- that the
engine contracts with the sampled trajectory's sensitivities:

* critical:  J = h*(s_k*), the critical predicate at the critical time (its value *is* the
  exact robustness), G nonzero only at k*;
* waypoint:  J = (1/K) sum_{t in T} r(s_t), r(s) = sum_i exp(-||p(s) - w_i||^2 / scale^2);
* LB4TL:     J = the smooth lower bound of robustness, G = dLB4TL/ds over the whole trajectory,
  restricted to each subset by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..semantics import compile_spec, critical, robustness
from ..semantics.algebra import Critical as CriticalAlgebra


@dataclass(frozen=True)
class Critical:
    value: float
    pred: int
    time: int


class SkipNaN(CriticalAlgebra):
    """The critical algebra over the predicate values that are not NaN: min and max skip a NaN
    operand (NaN only where both are), so a NaN value is absent rather than the extremum."""

    def _pick(self, better, a, c):
        an, cn = a.value.isnan(), c.value.isnan()
        return self._select(cn | (~an & (better | self._tie(a, c))), a, c)

    def meet(self, a, c):
        return self._pick(a.value < c.value, a, c)

    def join(self, a, c):
        return self._pick(a.value > c.value, a, c)


class Objectives:
    def __init__(self, task, b: float, dtype=torch.float64, device="cpu", compiled: bool = False):
        self.cs = compile_spec(task.spec)
        self.fast = None  # compiled exact/critical evaluator (numba), where it applies
        self.fast_unavailable: str | None = None  # why not, when it was asked for
        if compiled:
            from ..fast.spec_engine import fast_critical_or_reason
            self.fast, self.fast_unavailable = fast_critical_or_reason(self.cs, task.states)
        self.names = task.states
        self.K = task.steps
        self.b = b
        wp = task.config.train.waypoints
        self.wp_index = [self.names.index(c) for c in wp.coordinates]
        self.wp_points = torch.tensor(wp.points, dtype=dtype, device=device).reshape(len(wp.points), len(wp.coordinates))
        self.wp_scale = wp.scale
        self.has_waypoints = bool(wp.enabled) and len(wp.points) > 0

    # -- exact robustness
    def _fast(self, states: torch.Tensor, skip_nan: bool = False):
        if self.fast is None or states.device.type != "cpu" or states.dtype != torch.float64:
            return None
        return self.fast(states.detach().numpy(), skip_nan=skip_nan)

    def exact(self, states: torch.Tensor) -> torch.Tensor:
        """Exact robustness [B] of trajectories [B, K+1, n]; NaN becomes -inf (never chosen)."""
        fast = self._fast(states)
        rho = torch.from_numpy(fast[0]) if fast is not None else robustness(self.cs, states, self.names)
        return torch.nan_to_num(rho, nan=-math.inf, posinf=math.inf, neginf=-math.inf)

    def critical(self, states: torch.Tensor) -> Critical:
        """Critical predicate and time of one trajectory [1, K+1, n]."""
        fast = self._fast(states)
        if fast is not None:
            return Critical(float(fast[0][0]), int(fast[1][0]), int(fast[2][0]))
        r = critical(self.cs, states, self.names)
        return Critical(float(r.value[0]), int(r.pred[0]), int(r.time[0]))

    def reachable_critical(self, states: torch.Tensor, reachable: torch.Tensor) -> Critical:
        """The critical predicate of one trajectory [1, K+1, n] among the predicate values that
        read only reachable states (`reachable` bool [K+1, n]): the best piece with a gradient
        where the exact critical predicate sits at a step the actions cannot change.  Its value
        is NaN (and pred -1) where no predicate value is reachable."""
        masked = torch.where(reachable, states[0], torch.nan)[None]
        fast = self._fast(masked, skip_nan=True)
        if fast is not None:
            value, pred, time = float(fast[0][0]), int(fast[1][0]), int(fast[2][0])
        else:
            r = critical(self.cs, masked, self.names, alg=SkipNaN())
            value, pred, time = float(r.value[0]), int(r.pred[0]), int(r.time[0])
        return Critical(value, pred if value == value else -1, time)

    def critical_cotangent(self, states: torch.Tensor, crit: Critical) -> torch.Tensor:
        """G [K+1, n]: the gradient of the critical predicate at s_k* (zero elsewhere)."""
        G = torch.zeros(states.shape[-2:], dtype=states.dtype, device=states.device)
        if crit.pred < 0:
            return G
        cs = self.cs
        s = states.reshape(-1, states.shape[-1])[crit.time].detach().clone().requires_grad_(True)
        env = {n: s[i:i + 1] for i, n in enumerate(self.names)}
        value = cs.predicate_value(crit.pred, env).sum()
        if value.requires_grad:
            (g,) = torch.autograd.grad(value, s)
            G[crit.time] = g
        return G

    # -- waypoints
    def reward(self, states: torch.Tensor) -> torch.Tensor:
        """r(s) for states [..., n]: the sum of Gaussian bumps around the waypoints."""
        p = states[..., self.wp_index]
        d2 = ((p[..., None, :] - self.wp_points) ** 2).sum(-1)
        return torch.exp(-d2 / self.wp_scale ** 2).sum(-1)

    def waypoint_value(self, states: torch.Tensor) -> torch.Tensor:
        """J^wp [B] = mean of r(s_k) over k = 1..K (used to compare candidates)."""
        if not self.has_waypoints:
            return torch.zeros(states.shape[0], dtype=states.dtype, device=states.device)
        return self.reward(states[:, 1:]).mean(dim=1)

    def waypoint_cotangent(self, states: torch.Tensor, times: np.ndarray) -> torch.Tensor:
        """G [K+1, n] of (1/K) sum_{t in times} r(s_t)."""
        traj = states.reshape(-1, states.shape[-1])
        G = torch.zeros_like(traj)
        if not len(times) or not self.has_waypoints:
            return G
        idx = torch.as_tensor(times, device=traj.device)
        s = traj[idx].detach().clone().requires_grad_(True)
        (g,) = torch.autograd.grad(self.reward(s).sum() / self.K, s)
        G[idx] = g
        return G

    # -- LB4TL
    def lb4tl_gradient(self, states: torch.Tensor, b: float | None = None) -> tuple[float, torch.Tensor]:
        """(LB4TL value, dLB4TL/ds [K+1, n]) of one trajectory [1, K+1, n], sharpness b (default: the task's)."""
        x = states.detach().clone().requires_grad_(True)
        value = robustness(self.cs, x, self.names, semantics="lb4tl", b=self.b if b is None else b).sum()
        if not value.requires_grad:
            return float(value), torch.zeros_like(x[0])
        (g,) = torch.autograd.grad(value, x)
        return float(value.detach()), g[0]

    # -- scale
    def spread(self, states: torch.Tensor) -> float:
        """`predicate_spread` of one trajectory [1, K+1, n]."""
        return predicate_spread(self.cs, self.names, states)


def predicate_spread(cs, names, states: torch.Tensor) -> float:
    """The standard deviation of every predicate's value over every step of `states` [B, K+1, n]:
    the scale, in the user's units, on which the smooth max/min must see more than its extremum
    (0 for a spec without predicates)."""
    traj = states.reshape(-1, states.shape[-1]).detach()
    env = {n: traj[:, i] for i, n in enumerate(names)}
    values = [cs.predicate_value(p, env).reshape(-1) for p in range(len(cs.predicates))]
    if not values:
        return 0.0
    v = torch.cat(values)
    v = v[torch.isfinite(v)]
    return float(v.std()) if v.numel() > 1 else 0.0
