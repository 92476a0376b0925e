"""The numerical engine the trainer drives: closed-loop rollouts and sampled-trajectory gradients.

Every gradient the trainer needs (critical predicate, waypoints, LB4TL over M subsets, full BPTT)
is the same operation: a vector-Jacobian product of the *sampled* trajectory.  Given the recorded
forward pass (states, actions), a set of live controller steps and a cotangent `G[t] = dJ/ds_t`
on the states the objective reads, return `dJ/dtheta`.  The objective's own gradient w.r.t. the
trajectory is taken once on the true trajectory (the sampled trajectory has the same forward
values), so the engine never needs to know which objective it serves.

`Engine` is that contract; `TorchEngine` computes it by autograd through `rollout(frozen=...)`
(the reference semantics), `fast.engine.NumbaEngine` on compiled kernels.  An engine that cannot
serve a controller, device or dtype raises `Unsupported` when built, and the caller falls back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, Protocol, runtime_checkable

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from ..dynamics.rollout import rollout
from ..errors import Unsupported

__all__ = ["Engine", "TorchEngine", "Unsupported", "Vjp"]


class Vjp(NamedTuple):
    """One sampled-trajectory gradient request (the arguments of `Engine.vjp`)."""

    theta: torch.Tensor
    s0: torch.Tensor                 # [n]
    actions: torch.Tensor            # [K, m], recorded by the forward pass
    live: torch.Tensor               # bool [Q, K]: live controller calls of each sampled set
    cotangent: torch.Tensor          # [Q, K+1, n]
    noise: torch.Tensor | None = None  # [K, n]


@runtime_checkable
class Engine(Protocol):
    """What the trainer, `simulate` and `verify` need from a numerical engine."""

    name: str        # the class name, as report.json's "engine" records it
    compiled: bool   # compiled kernels (the compiled spec evaluator pairs with them)
    steps: int
    device: torch.device

    @property
    def n_params(self) -> int: ...

    def get_theta(self) -> torch.Tensor: ...

    def simulate(self, theta: torch.Tensor, s0: torch.Tensor,
                 noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """No-grad rollout from s0 [B, n]: states [B, K+1, n], actions [B, K, m]."""
        ...

    def simulate_many(self, thetas: Sequence[torch.Tensor], s0: torch.Tensor,
                      noise: torch.Tensor | None = None) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """`simulate` of several parameter vectors from one start (the engine may run them in parallel)."""
        ...

    def vjp(self, theta: torch.Tensor, s0: torch.Tensor, actions: torch.Tensor, live: torch.Tensor,
            cotangent: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """sum_q <cotangent[q], d states_q / d theta> of Q sampled trajectories of one recorded run."""
        ...

    def vjp_many(self, requests: Sequence[Vjp]) -> list[torch.Tensor]:
        """`vjp` of independent requests, in order (the engine may run them in parallel)."""
        ...

    def describe(self) -> str:
        """One line for the user: which engine, and why when it is a fallback."""
        ...


class TorchEngine:
    name = "TorchEngine"
    compiled = False

    def __init__(self, dynamics, controller: torch.nn.Module, steps: int,
                 dtype=torch.float64, device: str | torch.device = "cpu"):
        self.dynamics, self.controller, self.steps = dynamics, controller, steps
        self.dtype, self.device = dtype, torch.device(device)
        self.controller.to(device=self.device, dtype=dtype)
        self._params = list(self.controller.parameters())
        self.fallback: str | None = None  # why the compiled engine was not used, when it was asked for

    def describe(self) -> str:
        why = f" (compiled engine unavailable: {self.fallback})" if self.fallback else ""
        return f"torch engine on {self.device}{why}"

    # -- parameters
    def get_theta(self) -> torch.Tensor:
        return parameters_to_vector(self._params).detach().clone()

    def set_theta(self, theta: torch.Tensor) -> None:
        with torch.no_grad():
            vector_to_parameters(theta.to(self.device, self.dtype), self._params)

    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self._params)

    # -- forward
    def simulate(self, theta: torch.Tensor, s0: torch.Tensor,
                 noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """No-grad rollout from s0 [B, n] with parameters theta: states [B, K+1, n], actions [B, K, m]."""
        self.set_theta(theta)
        with torch.no_grad():
            return rollout(self.dynamics, self.controller, s0, self.steps, noise=noise)

    def simulate_many(self, thetas, s0, noise=None):
        return [self.simulate(th, s0, noise) for th in thetas]

    # -- backward
    def vjp_many(self, requests):
        return [self.vjp(*r) for r in requests]

    def vjp(self, theta: torch.Tensor, s0: torch.Tensor, actions: torch.Tensor, live: torch.Tensor,
            cotangent: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """sum_q <cotangent[q], d states_q / d theta> of Q sampled trajectories from one recorded run.

        s0 [n] or [1, n]; actions [K, m] (recorded); live bool [Q, K]; cotangent [Q, K+1, n];
        noise [K, n] or None.  Returns the gradient [P].
        """
        Q = live.shape[0]
        nz = cotangent.abs().sum(dim=(0, 2)) > 0
        if not bool(nz.any()):
            return torch.zeros(self.n_params, dtype=self.dtype, device=self.device)
        last = int(torch.nonzero(nz)[-1])  # no state after this one is read
        if last == 0:
            return torch.zeros(self.n_params, dtype=self.dtype, device=self.device)
        self.set_theta(theta)
        s0 = s0.reshape(1, -1).expand(Q, -1)
        rec = actions.reshape(1, *actions.shape[-2:]).expand(Q, -1, -1)
        nq = None if noise is None else noise.reshape(1, *noise.shape[-2:]).expand(Q, -1, -1)
        states, _ = rollout(self.dynamics, self.controller, s0, last, frozen=~live[:, :last],
                            recorded=rec[:, :last], noise=None if nq is None else nq[:, :last])
        loss = (states * cotangent[:, :last + 1]).sum()
        if not loss.requires_grad:
            return torch.zeros(self.n_params, dtype=self.dtype, device=self.device)
        grads = torch.autograd.grad(loss, self._params, allow_unused=True)
        return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1)
                          for p, g in zip(self._params, grads)])
