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


@dataclass(frozen=True)
class Critical:
    value: float
    pred: int
    time: int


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
        self.has_waypoints = wp.enabled and len(wp.points) > 0

    # -- exact robustness
    def _fast(self, states: torch.Tensor):
        if self.fast is None or states.device.type != "cpu" or states.dtype != torch.float64:
            return None
        return self.fast(states.detach().numpy())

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
    def lb4tl_gradient(self, states: torch.Tensor) -> tuple[float, torch.Tensor]:
        """(LB4TL value, dLB4TL/ds [K+1, n]) of one trajectory [1, K+1, n]."""
        x = states.detach().clone().requires_grad_(True)
        value = robustness(self.cs, x, self.names, semantics="lb4tl", b=self.b).sum()
        if not value.requires_grad:
            return float(value), torch.zeros_like(x[0])
        (g,) = torch.autograd.grad(value, x)
        return float(value.detach()), g[0]
