"""The best robustness any controller can reach from a training state: a ceiling, so that a spec
no controller can satisfy is one clear error before training, not a run that never stops.

A state that no action influences -- through no chain of the model's equations -- follows the
same trajectory whatever the controller does, and so does every state at step 0.  Give each
predicate value that reads an influenced state at a step k >= 1 the value +inf (the best any
controller could do) and keep the others.  The formula is in positive normal form and exact
min/max are monotone in every predicate value, so

    rho(phi, trajectory of any controller)  <=  rho(phi, that masked trajectory)  =  ceiling,

and the masked trajectory's critical predicate is the one that caps it (e.g. `always z >= 0`
from z = 0: `z >= 0` at step 0, ceiling 0).  The bound is structural and loose on purpose (an
influenced state counts as free at every k >= 1, even where the actions reach it only later):
it never claims a cap that a controller could beat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import StlsynthError
from ..semantics import critical
from ..semantics.algebra import Critical as CriticalAlgebra
from ..semantics.robustness import CompiledSpec
from ..spec.expr import variables


class _FreeIsBest(CriticalAlgebra):
    """The critical algebra with a NaN predicate value (one that reads a free state) read as +inf."""

    def leaf(self, values, pred_id, start=0):
        return super().leaf(torch.where(values.isnan(), math.inf, values), pred_id, start)


def influenced_states(dynamics) -> set[str]:
    """The states that some action changes at some step: the closure of "reads an action or an
    influenced input/state" over the model's `[inputs]` and equations."""
    influenced = set(dynamics.actions)
    exprs = list(dynamics.input_exprs) + list(zip(dynamics.states, dynamics.equation_exprs, strict=True))
    grew = True
    while grew:
        grew = False
        for name, e in exprs:
            if name not in influenced and influenced.intersection(variables(e)):
                influenced.add(name)
                grew = True
    return influenced & set(dynamics.states)


@dataclass(frozen=True)
class Ceiling:
    """Per training state: the ceiling, and the predicate id and step that cap it (-1 if none)."""

    value: torch.Tensor  # [B]
    pred: torch.Tensor   # [B]
    time: torch.Tensor   # [B]


def ceiling(cs: CompiledSpec, names: list[str], free: set[str], trajectories: torch.Tensor) -> Ceiling:
    """The ceiling of each trajectory [B, K+1, n] (any controller's: only the states not in
    `free` are read after step 0)."""
    masked = trajectories.clone()
    cols = [i for i, n in enumerate(names) if n in free]
    masked[:, 1:, cols] = math.nan
    r = critical(cs, masked, names, alg=_FreeIsBest())
    return Ceiling(r.value, torch.where(torch.isinf(r.value), -1, r.pred), r.time)


def check_satisfiable(task, cs: CompiledSpec, free: set[str], trajectories: torch.Tensor,
                      noisy: bool) -> str | None:
    """Raise a located error when no controller can satisfy the spec from some training state
    (trajectories [N, K+1, n]: any rollout from them, as only the states not in `free` are
    read after step 0).  With noise the nominal start is not the whole story: return the same
    text, as a warning, instead."""
    names = task.states
    cap = ceiling(cs, names, free, trajectories)
    bad = [i for i in range(len(cap.value)) if not float(cap.value[i]) > 0]
    if not bad:
        return None
    i = bad[0]
    pred, k = int(cap.pred[i]), int(cap.time[i])
    start = ", ".join(f"{n} = {float(trajectories[i, 0, j]):.6g}" for j, n in enumerate(names))
    others = f" (and {len(bad) - 1} more of the {len(cap.value)})" if len(bad) > 1 else ""
    head = f"no controller can satisfy the spec from training state {i}{others} ({start}): "
    if pred < 0:  # no predicate caps it: the formula itself is constant
        message = head + "the spec simplifies to `false` whatever the trajectory (robustness -inf)"
    else:
        fixed = "the initial state" if k == 0 else "states that no action changes"
        message = (head + f"`{cs.predicate_text(pred)}` at step {k} reads only {fixed} and caps the "
                   f"robustness at {float(cap.value[i]):.6g}, while satisfying needs robustness > 0; "
                   f"change the initial set or the predicate")
    if noisy:
        return message
    span = cs.predicates[pred].span if pred >= 0 else None
    raise StlsynthError(message, file=str(task.spec_path), span=span)
