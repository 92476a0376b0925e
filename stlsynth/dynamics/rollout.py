"""The batched closed loop `s[k+1] = f(s[k], pi(s[k], k)) (+ noise)`, with controller dropout.

`frozen` marks steps whose action is the recorded one, as a constant: the forward values are
unchanged but no gradient reaches the controller parameters through those calls (the plant steps
stay in the graph).  This is the "sampled trajectory" of the paper's controller-dropout training.
"""

from __future__ import annotations

import torch


def rollout(dynamics, controller, s0: torch.Tensor, steps: int, *, process_std: torch.Tensor | None = None,
            generator: torch.Generator | None = None, frozen=None,
            recorded: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll out `steps` steps from `s0` [B, n]: states [B, steps+1, n], actions [B, steps, m].

    `process_std` [n]: Gaussian noise std added to each state after every step.
    `frozen` (bool per step) with `recorded` [B, steps, m]: use recorded actions (detached) there.
    """
    if frozen is not None and recorded is None:
        raise ValueError("frozen steps need the recorded actions")
    s = s0
    states, actions = [s0], []
    for k in range(steps):
        if frozen is not None and bool(frozen[k]):
            a = recorded[:, k].detach()
        else:
            a = controller(s, k)
        s = dynamics.step(s, a)
        if process_std is not None:
            s = s + process_std * torch.randn(s.shape, dtype=s.dtype, device=s.device, generator=generator)
        states.append(s)
        actions.append(a)
    return torch.stack(states, dim=1), torch.stack(actions, dim=1)
