"""The batched closed loop `s[k+1] = f(s[k], pi(s[k], k)) (+ noise)`, with controller dropout.

`frozen` marks steps whose action is the recorded one, as a constant: the forward values are
unchanged but no gradient reaches the controller parameters through those calls (the plant steps
stay in the graph).  This is the "sampled trajectory" of the paper's controller-dropout training.
"""

from __future__ import annotations

import torch


def rollout(dynamics, controller, s0: torch.Tensor, steps: int, *, process_std: torch.Tensor | None = None,
            generator: torch.Generator | None = None, frozen=None,
            recorded: torch.Tensor | None = None,
            noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll out `steps` steps from `s0` [B, n]: states [B, steps+1, n], actions [B, steps, m].

    `process_std` [n]: Gaussian noise std added to each state after every step (drawn here), or
    `noise` [B, steps, n]: a pre-drawn noise sequence (so a sampled trajectory can replay it).
    `frozen` (bool per step [steps], or per trajectory and step [B, steps]) with `recorded`
    [B, steps, m]: use the recorded actions (detached) there.
    """
    if frozen is not None and recorded is None:
        raise ValueError("frozen steps need the recorded actions")
    per_row = frozen is not None and torch.is_tensor(frozen) and frozen.ndim == 2
    if per_row:
        all_frozen, any_frozen = frozen.all(0).tolist(), frozen.any(0).tolist()
    s = s0
    states, actions = [s0], []
    for k in range(steps):
        if frozen is None:
            a = controller(s, k)
        elif per_row:
            if all_frozen[k]:
                a = recorded[:, k].detach()
            elif not any_frozen[k]:
                a = controller(s, k)
            else:
                a = torch.where(frozen[:, k, None], recorded[:, k].detach(), controller(s, k))
        elif bool(frozen[k]):
            a = recorded[:, k].detach()
        else:
            a = controller(s, k)
        s = dynamics.step(s, a)
        if noise is not None:
            s = s + noise[:, k]
        elif process_std is not None:
            s = s + process_std * torch.randn(s.shape, dtype=s.dtype, device=s.device, generator=generator)
        states.append(s)
        actions.append(a)
    return torch.stack(states, dim=1), torch.stack(actions, dim=1)
