"""What a trained controller is made of, and how the commands rebuild it.

A checkpoint (`train/checkpoint.py` reads and writes the file) stores the texts of the task,
model and spec it was trained on, the params and `--set` overrides, the controller's shape and
its weights.  `load_trained` turns one back into the task exactly as trained, the controller and
its weight vector theta, for `simulate`, `verify` and `export` (and `train --resume`), never
reading the task's files from disk.  The controller and engine factories are shared with
training, so every command builds them alike.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from .errors import StlsynthError, Unsupported
from .task import Task, load_task

ENGINES = ("auto", "numba", "torch")


@dataclass(frozen=True)
class Trained:
    """A checkpoint rebuilt: its raw data, the task as trained, the controller and theta."""

    data: dict
    task: Task
    controller: torch.nn.Module
    theta: torch.Tensor


def load_trained(path: Path, dtype=torch.float64) -> Trained:
    """The trained controller in the checkpoint at `path`, with its weights loaded."""
    from .train.checkpoint import load_checkpoint
    data = load_checkpoint(path)
    task = task_from_checkpoint(data)
    ctrl = controller_from_checkpoint(data, task, dtype)
    return Trained(data, task, ctrl, data["theta"].to(dtype))


# ------------------------------------------------------------------ controllers

def build_controller_for(task: Task, seed: int, dtype=torch.float64):
    """A fresh controller for `task`: its `[controller] weights` file, else initial weights from `seed`."""
    from .dynamics import build_controller, load_weights_json
    from .normalize import resolve
    cfg = task.config.controller
    n, m = len(task.model.states), len(task.model.actions)
    normalization = resolve(task)
    if cfg.weights:
        path = (task.path.parent / cfg.weights).resolve()
        ctrl = load_weights_json(path, n, m, task.steps, dtype=dtype)
        hidden = [layer.out_features for layer in ctrl.layers[:-1]]
        if cfg.kind != "mlp" or ctrl.time_input != cfg.time_input or hidden != list(cfg.hidden) \
                or ctrl.activation != cfg.activation:
            raise StlsynthError(f"the initial weights {cfg.weights} do not match [controller] "
                                f"(hidden = {hidden}, time_input = {ctrl.time_input}, "
                                f"activation = {ctrl.activation})", file=str(task.path))
        if ctrl.normalization != normalization:  # the weights compute their function only with their map
            raise StlsynthError(f"the initial weights {cfg.weights} do not match [controller]: their input "
                                f"map is {_show_map(ctrl.normalization)}, the task's {_show_map(normalization)} "
                                f"(set `normalize`, `input_center` and `input_scale` to the weights' map)",
                                file=str(task.path))
        return ctrl
    return build_controller(cfg, n, m, task.steps, seed, dtype, normalization)


def _show_map(normalization) -> str:
    if normalization is None:
        return "none (raw states)"
    center, scale = normalization
    return f"center {[float(f'{c:.6g}') for c in center]}, scale {[float(f'{d:.6g}') for d in scale]}"


REINIT_SEED = 7_919  # the k-th fresh initial weights of a run are drawn with seed + 7919 (k + 1)


def fresh_theta(task: Task, seed: int, dtype=torch.float64) -> torch.Tensor:
    """Flat random initial weights drawn like a fresh controller's with `seed` (even where the
    task gives weights)."""
    from torch.nn.utils import parameters_to_vector

    from .dynamics import build_controller
    n, m = len(task.model.states), len(task.model.actions)
    ctrl = build_controller(task.config.controller, n, m, task.steps, seed, dtype)
    return parameters_to_vector(ctrl.parameters()).detach().clone()


def fresh_weights(task: Task, seed: int, dtype=torch.float64):
    """k -> flat random initial weights for the k-th re-initialisation of a run seeded `seed`
    (`[train.stall] reinit`)."""
    def draw(k: int) -> torch.Tensor:
        return fresh_theta(task, seed + REINIT_SEED * (k + 1), dtype)
    return draw


def controller_info(task: Task, ctrl) -> dict:
    """The checkpoint's `controller` section: enough to rebuild the network's shape."""
    cfg = task.config.controller
    info = {"kind": cfg.kind, "states": task.states, "actions": list(task.model.actions),
            "horizon": task.steps}
    if cfg.kind == "mlp":
        info.update(architecture=ctrl.architecture, hidden=list(cfg.hidden), time_input=ctrl.time_input,
                    activation=ctrl.activation)
        if ctrl.normalization is not None:  # as resolved when training started: never recomputed
            info.update(input_center=ctrl.normalization[0], input_scale=ctrl.normalization[1])
    return info


def build_controller_for_checkpoint(data: dict, task: Task, dtype):
    """The controller shape a checkpoint records (weights not loaded), checked against its task."""
    from .dynamics.controller import MLPController, OpenLoopController
    info = data["controller"]
    n, m = len(task.model.states), len(task.model.actions)
    if (list(info["states"]), list(info["actions"]), info["horizon"]) != \
            (list(task.states), list(task.model.actions), task.steps):
        raise StlsynthError("damaged checkpoint: its controller section does not match its task "
                            "(states, actions or horizon)")
    if info["kind"] == "open_loop":
        return OpenLoopController(m, task.steps).to(dtype)
    # checkpoints from before activations were configurable are tanh; without an input map: raw states
    normalization = (info["input_center"], info["input_scale"]) if info.get("input_center") is not None else None
    return MLPController(n, m, list(info["hidden"]), info["time_input"], task.steps,
                         info.get("activation", "tanh"), normalization).to(dtype)


def controller_from_checkpoint(data: dict, task: Task, dtype=torch.float64, which: str = "theta"):
    """The checkpoint's controller with its weights `which` ("theta": the one it reports) loaded."""
    from torch.nn.utils import vector_to_parameters
    ctrl = build_controller_for_checkpoint(data, task, dtype)
    theta = data[which].to(dtype)
    n_params = sum(p.numel() for p in ctrl.parameters())
    if theta.numel() != n_params:
        raise StlsynthError(f"damaged checkpoint: {theta.numel()} weights for a controller with {n_params}")
    with torch.no_grad():
        vector_to_parameters(theta, list(ctrl.parameters()))
    return ctrl


def task_from_checkpoint(data: dict) -> Task:
    """The task exactly as trained, rebuilt from the texts stored in the checkpoint."""
    texts = {data["task"]["path"]: data["task"]["text"], data["model"]["path"]: data["model"]["text"],
             data["spec"]["path"]: data["spec"]["text"]}
    overrides = json.loads(data.get("overrides", "{}") or "{}")
    return load_task(data["task"]["path"], dict(data["params"]), overrides or None, texts=texts)


# ------------------------------------------------------------------ engines

def make_engine(task: Task, ctrl, dtype, device: str, name: str = "auto"):
    """The compiled engine where it applies (CPU, float64, numba installed), else torch.

    `auto` falls back to torch and says why (`describe()`); `numba` makes the reason an error."""
    from .train.engine import TorchEngine
    if name not in ENGINES:
        raise StlsynthError(f"--engine must be auto, numba or torch, got `{name}`")
    if name != "torch":
        from .fast.engine import NumbaEngine
        try:
            return NumbaEngine(task.dynamics(), ctrl, task.steps, dtype=dtype, device=device)
        except Unsupported as exc:
            if name == "numba":
                raise StlsynthError(f"--engine numba: {exc}") from None
            engine = TorchEngine(task.dynamics(), ctrl, task.steps, dtype=dtype, device=device)
            engine.fallback = str(exc)  # never silent: describe() says why
            return engine
    return TorchEngine(task.dynamics(), ctrl, task.steps, dtype=dtype, device=device)
