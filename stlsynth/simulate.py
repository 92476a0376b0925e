"""`stlsynth simulate`: roll a controller's closed loop out and explain each run's robustness.

The runs are those of `draws.py`: with `samples`, the first N runs of `seed` -- the very runs
(start states and noise) `verify --seed` checks first; without, the training states, each with
the noise of the run of the same index.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from .errors import StlsynthError
from .task import Task


@dataclass(frozen=True)
class Simulation:
    s0: torch.Tensor        # [B, n] the start states, initial noise included
    states: torch.Tensor    # [B, K+1, n]
    actions: torch.Tensor   # [B, K, m]
    critical: object        # semantics.Critical: value (the exact robustness), pred, time
    spec: object            # the compiled spec (predicate texts)

    @property
    def robustness(self) -> torch.Tensor:
        return self.critical.value.cpu()


def controller(target: Path, params: dict, weights: Path | None, seed: int, dtype) -> tuple[Task, torch.nn.Module]:
    """(task, controller) of `target`: a checkpoint's own, or for a task .toml the `weights` JSON,
    else what `train` starts from (the task's `[controller] weights`, or fresh weights from
    `seed`, with the task's input map either way)."""
    if target.suffix == ".pt":
        from .artifacts import load_trained
        if params:
            raise StlsynthError("--param cannot change a trained controller's task; simulate the task .toml "
                                "with --weights instead")
        trained = load_trained(target, dtype)
        if weights is not None:
            raise StlsynthError("--weights is for a task .toml; a checkpoint has its own weights")
        return trained.task, trained.controller
    from .artifacts import build_controller_for
    from .dynamics import load_weights_json
    from .task import load_task
    task = load_task(target, params)
    n, m = len(task.model.states), len(task.model.actions)
    if weights is not None:
        return task, load_weights_json(weights, n, m, task.steps, dtype=dtype)
    return task, build_controller_for(task, seed, dtype)


def start_states(task: Task, samples: int | None, seed: int, dtype) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(s0 [B, n], process noise [B, K, n] or None): the first `samples` runs of `seed`, or the
    training states with the noise of the runs of their index."""
    from .draws import Runs, has_noise, perturbed
    if samples:
        task.check_batch(samples, "the trajectories of --samples", hint="simulate fewer --samples")
        return Runs(task, seed, has_noise(task), dtype).take(samples)
    s0 = task.train_states(seed, dtype)
    task.check_batch(len(s0), "the trajectories of the training states", hint="simulate --samples N instead")
    return perturbed(task, seed, s0, 0, dtype) if has_noise(task) else (s0, None)


def simulate(task: Task, ctrl: torch.nn.Module, s0: torch.Tensor, noise: torch.Tensor | None,
             device) -> Simulation:
    """The closed loop from s0 on `device`, and the critical predicate of each run."""
    from .dynamics import rollout
    from .semantics import critical
    s0 = s0.to(device)
    with torch.no_grad():
        states, actions = rollout(task.dynamics(), ctrl.to(device), s0, task.steps,
                                  noise=None if noise is None else noise.to(device))
        cs = task.compiled_spec()
        crit = critical(cs, states, task.states)
    return Simulation(s0, states, actions, crit, cs)


def write_csvs(folder: Path, task: Task, states, actions, force: bool) -> None:
    """One CSV per trajectory; every target is checked before any is written, each written atomically."""
    from .atomic import atomic_text, write_error
    paths = [folder / f"trajectory_{b:04d}.csv" for b in range(states.shape[0])]
    if not force:
        for path in paths:
            if path.exists():
                raise StlsynthError(f"{path} exists; pass --force to overwrite it")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(folder, exc) from None
    header = ["k", *task.states, *task.model.actions]
    for b, path in enumerate(paths):
        rows = [",".join(header)]
        for k in range(states.shape[1]):
            acts = [repr(float(a)) for a in actions[b, k]] if k < actions.shape[1] else [""] * actions.shape[2]
            rows.append(",".join([str(k), *(repr(float(v)) for v in states[b, k]), *acts]))
        atomic_text(path, "\n".join(rows) + "\n")
