"""`stlsynth train`: build the trainer for a task, run Algorithm 1's loop, checkpoint, report.

The pieces live apart: the run folder and its history file (`rundir.py`), the controller and
engine factories and checkpoint rebuilding (`..artifacts`), the draws (`..draws`), the trainer
(`algorithm.py`), the reports (`reports.py`).  This module puts them together: `open_run` builds
a run from a `TrainRequest` (fresh, or exactly as it was from its checkpoint), `train` drives it.

A checkpoint always holds the last *completed* iteration (an interrupt mid-iteration rolls back
to it), so `--resume` is exact.
"""

from __future__ import annotations

import copy
import functools
import json
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import jsonout, reproducible
from ..artifacts import (
    build_controller_for,
    build_controller_for_checkpoint,
    controller_from_checkpoint,
    controller_info,
    fresh_weights,
    make_engine,
    task_from_checkpoint,
)
from ..draws import training_initial, training_noise
from ..errors import StlsynthError
from ..task import Task, load_task
from .adam import Moments
from .algorithm import State, Trainer
from .checkpoint import load_checkpoint, save_checkpoint
from .engine import Engine
from .objectives import Objectives
from .reports import write_reports
from .request import CHECKPOINT_EVERY_S, TrainRequest
from .rundir import OUTPUTS, PARTIAL_HISTORY, VERIFY_OUTPUTS, History, prepare_out, truncate_history
from .warmstart import affordable

# the names callers (bench/, older scripts) import from here
__all__ = ["CHECKPOINT_EVERY_S", "OUTPUTS", "PARTIAL_HISTORY", "VERIFY_OUTPUTS", "Interrupted", "Run",
           "TrainRequest", "build_controller_for", "controller_from_checkpoint", "controller_info",
           "engine_description", "make_engine", "open_run", "task_from_checkpoint", "train"]

DTYPE = torch.float64  # margins of 1e-3 on coordinates of ~100: float32 is not enough (measured)


class Interrupted(Exception):
    """Ctrl-C during training: the checkpoint and reports were written."""

    def __init__(self, summary: dict):
        super().__init__("interrupted")
        self.summary = summary


def engine_description(engine: Engine) -> str:
    return engine.describe()


# ------------------------------------------------------------------ building the run

@dataclass
class Run:
    """Everything one training run needs, built before the first iteration."""

    request: TrainRequest
    task: Task
    params: dict        # as stored in the checkpoint
    overrides: dict     # as stored in the checkpoint (max_iterations included)
    controller: torch.nn.Module
    engine: Engine
    objectives: Objectives
    trainer: Trainer
    state: State
    description: str    # the engine line of the progress header

    @property
    def settings(self):
        return self.task.config.train

    def payload(self, state: State, final: bool) -> dict:
        """The checkpoint of `state`: the reported weights, the texts, the training state."""
        theta = state.theta if state.done or state.best_theta is None else state.best_theta
        task = self.task
        return {
            "controller": controller_info(task, self.controller),
            "theta": theta.detach().cpu(),
            "task": {"path": str(task.path), "text": task.text},
            "model": {"path": str(task.model_path), "text": task.model_text},
            "spec": {"path": str(task.spec_path), "text": task.spec_text},
            "params": {k: float(v) for k, v in self.params.items()},
            "overrides": json.dumps(self.overrides or {}),
            "training": {**state.to_dict(), "settings": json.dumps(self.settings.summary()), "final": final},
            "reproducible": self.request.reproducible,
        }


def _resolve(request: TrainRequest, data: dict | None) -> tuple[Task, dict, dict]:
    """(task, params, overrides): from the request, or on resume exactly as the checkpoint stored
    them (only the iteration cap may change)."""
    if data is not None:
        overrides = json.loads(data.get("overrides", "{}") or "{}")
        params = dict(data["params"])
        if request.max_iterations is not None:
            overrides.setdefault("train", {})["max_iterations"] = request.max_iterations
        data["overrides"] = json.dumps(overrides)
        return task_from_checkpoint(data), params, overrides
    overrides = copy.deepcopy(dict(request.overrides or {}))  # never the caller's dicts
    if request.max_iterations is not None:
        overrides.setdefault("train", {})["max_iterations"] = request.max_iterations
    task = load_task(Path(request.task).resolve(), dict(request.params) or None, overrides or None,
                     texts=request.texts)
    return task, dict(request.params or {}), overrides


def open_run(request: TrainRequest) -> Run:
    """Build the run: checks first (sizes before anything is compiled), then controller, engine,
    objectives, trainer and the training state (fresh, or the checkpoint's)."""
    device = request.device
    data = load_checkpoint(request.out / "controller.pt") if request.resume else None
    if data is not None and bool(data.get("reproducible", False)) != request.reproducible:
        was = "--reproducible" if data.get("reproducible", False) else "--native"
        raise StlsynthError(f"--resume continues the run as it was: it was trained with {was}; "
                            f"resume it with {was}")
    task, params, overrides = _resolve(request, data)
    seed = task.config.train.seed
    S0 = task.train_states(seed, DTYPE).to(device)
    task.check_training(len(S0))
    # on resume the weights come from the checkpoint: never read `[controller] weights` from disk
    ctrl = (build_controller_for(task, seed, DTYPE) if data is None
            else build_controller_for_checkpoint(data, task, DTYPE))
    engine = make_engine(task, ctrl, DTYPE, device, request.engine)
    t_obj = time.perf_counter()
    objectives = Objectives(task, task.config.train.b, dtype=DTYPE, device=device, compiled=engine.compiled)
    spec_s = time.perf_counter() - t_obj
    trainer = Trainer(task, engine, objectives, task.config.train, S0,
                      initial_sampler=training_initial(task, DTYPE, device),
                      noise_sampler=training_noise(task, DTYPE, device),
                      initializer=fresh_weights(task, seed, DTYPE))
    if data is None:
        theta = engine.get_theta()
        state = State(theta=theta, moments=Moments.zeros_like(theta), rng=np.random.default_rng(seed))
    else:
        state = State.from_dict(data.get("training"), device, DTYPE)
        truncate_history(request.out / "history.jsonl", state.iteration)
    return Run(request, task, params, overrides, ctrl, engine, objectives, trainer, state,
               _describe(engine, objectives, spec_s))


def _describe(engine: Engine, objectives: Objectives, spec_s: float) -> str:
    desc = engine_description(engine)
    if objectives.fast is not None:
        desc += f", compiled spec evaluator ready in {spec_s:.1f} s"
    elif objectives.fast_unavailable is not None:
        desc += f", spec evaluated by torch (compiled evaluator unavailable: {objectives.fast_unavailable})"
    return desc


def _check_satisfiable(run: Run) -> str | None:
    """train/ceiling.py on the training states: an error if no controller can satisfy the spec
    from one of them (a warning with noise).  Rolls out only when some state is beyond the
    actions' reach (its trajectory is then read); otherwise step 0 is all the bound reads."""
    from .ceiling import check_satisfiable, influenced_states
    task, S0 = run.task, run.trainer.S0
    free = influenced_states(task.dynamics())
    if free >= set(task.states):
        trajectories = S0[:, None, :].expand(-1, task.steps + 1, -1)
    else:
        trajectories, _ = run.engine.simulate(run.state.theta, S0)
    noisy = (training_noise(task, DTYPE, "cpu") is not None
             or task.config.train.initial_state == "random")
    return check_satisfiable(task, run.objectives.cs, free, trajectories.detach().cpu(), noisy)


# ------------------------------------------------------------------ the warm start

def warm_start_mode(run: Run) -> str | None:
    """When this run's warm start is due (train/warmstart.py): "start" (a fresh run from random
    weights), "stall" (at the first stall of each attempt: the initial weights and every fresh draw of
    `[train.stall] reinit`; the trainer keeps it to once per attempt), or None (off, not an MLP,
    too long, or "start" on a resumed run)."""
    cfg = run.task.config
    when = cfg.train.warm_start.when
    if (when == "never" or cfg.controller.kind != "mlp"
            or not affordable(cfg.train.warm_start, run.task.steps)):
        return None
    if when == "start":
        return "start" if run.state.iteration == 0 and not cfg.controller.weights else None
    return "stall"  # the trainer asks State.warm_start_due (once per attempt, a resumed run too)


def _warm_starter(run: Run, on_event, deadline: float | None):
    """state -> the warm start from state.theta, applied to `state` (its seconds count as
    training time); the trainer calls it (`when = "stall"`) or `train` does (`"start"`)."""
    from torch.nn.utils import vector_to_parameters

    from .warmstart import plan_engine, polish, warm_seed, warm_start
    settings = run.settings
    plans: list[Engine] = []  # built on first use: a run that never stalls never compiles it

    def start(state: State, inside_step: bool = True, polishing: bool = False) -> float:
        ctrl = copy.deepcopy(run.controller)
        theta = state.attempt_peak_theta if polishing and state.attempt_peak_theta is not None else state.theta
        vector_to_parameters(theta.detach().to(next(ctrl.parameters()).device), ctrl.parameters())
        if not plans:
            plans.append(plan_engine(run.task, DTYPE, run.request.device, run.request.engine))
        result = (polish if polishing else warm_start)(
            run.task, ctrl, run.trainer.S0, settings.warm_start, settings.b, warm_seed(settings.seed, state.iteration),
            run.engine, plans[0], say=on_event, deadline=deadline, validation=run.trainer.V)
        state.theta = result.theta.to(state.theta.device, state.theta.dtype)
        state.moments = Moments.zeros_like(state.theta)
        if not polishing:  # report.json's warm_start: the attempt's warm start, not its polishes
            state.warm_start = {"iteration": state.iteration, **result.to_dict()}
        if not inside_step:  # the trainer's step times itself, the warm start in it included
            state.elapsed_s += result.seconds
        return result.robustness
    return start


# ------------------------------------------------------------------ the loop

def train(request: TrainRequest, *, on_start=None, on_record=None, on_event=None) -> dict:
    """Train; returns the summary (also written to report.json).  Raises Interrupted on Ctrl-C.

    `on_start(task, settings, state, description)` once before the first iteration,
    `on_record(record, state)` after each (a `history.Record`), `on_event(line)` for what
    happens before the first (the warm start's lines).  Past the time limit (the
    request's, else the task's `[train.stop] time_limit`) the run stops after the iteration in
    progress, like at the iteration cap (`stop_reason` "time_limit")."""
    if request.reproducible:
        reproducible.enable()  # before anything compiles (the CLI has done it before torch loaded)
    started = request.started if request.started is not None else time.time()
    prepare_out(request.out, request.resume, request.force)
    run = open_run(request)
    if not request.resume:
        warning = _check_satisfiable(run)
        if warning is not None and on_event is not None:
            on_event("warning: " + warning)
    limit = request.time_limit_s if request.time_limit_s is not None else run.settings.stop.time_limit
    if on_start is not None:
        on_start(run.task, run.settings, run.state, run.description)
    starter = _warm_starter(run, on_event, None if limit is None else started + limit)
    mode = warm_start_mode(run)
    if mode == "start":
        starter(run.state, inside_step=False)
    elif mode == "stall":
        run.trainer.warm_starter = starter
        if run.settings.warm_start.polish:
            run.trainer.polisher = functools.partial(starter, polishing=True)
    ckpt_path = request.out / "controller.pt"
    history = History(request.out, request.resume)
    try:
        state, stopped, diverged = _loop(run, history, on_record, None if limit is None else started + limit)
        save_checkpoint(ckpt_path, run.payload(state, True), before_replace=history.publish)
        if stopped == "interrupted":
            truncate_history(history.path, state.iteration)
    finally:
        history.discard()  # a run that never checkpointed leaves the folder as it was
    if diverged is not None:
        raise StlsynthError(f"training diverged: the update of iteration {diverged} made the weights or "
                            f"their Adam moments non-finite; {ckpt_path} holds iteration {state.iteration}, "
                            f"the last finite one (try a smaller train.lr)")
    summary = write_reports(request.out, run.task, run.trainer, state, run.settings, request.device,
                            stopped, time_limit_s=limit, reproducible=request.reproducible,
                            controller=run.controller)
    if stopped == "interrupted":
        raise Interrupted(summary)
    return summary


def _loop(run: Run, history: History, on_record, deadline: float | None) -> tuple[State, str, int | None]:
    """Iterate until done, the cap or the `deadline` (time.time()), checkpointing every
    `checkpoint_every_s`; returns the state to checkpoint (after an interrupt or a divergence:
    the last completed iteration), why the run stopped (`stop_reason`: satisfied,
    max_iterations, time_limit, interrupted) and the iteration that diverged (None if none)."""
    state, trainer, settings = run.state, run.trainer, run.settings
    ckpt_path = run.request.out / "controller.pt"
    last_save = time.monotonic()
    interrupted, timed_out, diverged = False, False, None
    committed = state.snapshot()  # the state after the last iteration in history.jsonl
    previous = _sigterm_as_interrupt()
    try:
        while not state.done and state.iteration < settings.max_iterations:
            record = trainer.step(state)
            if not state.is_finite():
                diverged = record.iteration
                break
            history.write(jsonout.dumps(record.to_json()) + "\n")
            committed = state.snapshot()
            if on_record is not None:
                on_record(record, state)
            if time.monotonic() - last_save > run.request.checkpoint_every_s:
                save_checkpoint(ckpt_path, run.payload(state, False), before_replace=history.publish)
                last_save = time.monotonic()
            if (deadline is not None and not state.done and state.iteration < settings.max_iterations
                    and time.time() > deadline):
                timed_out = True  # the last update stays unevaluated: --resume continues exactly
                break
        if diverged is None and not timed_out and not state.done and state.iteration >= settings.max_iterations:
            _evaluate_last_update(run, state)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        history.close()
    if interrupted or diverged is not None:
        state = committed  # mid-iteration: back to the last completed iteration
    reason = ("interrupted" if interrupted else "satisfied" if state.done
              else "time_limit" if timed_out else "max_iterations")
    return state, reason, diverged


def _evaluate_last_update(run: Run, state: State) -> None:
    """At the cap the last update was never evaluated: evaluate it, so the report is about theta_final."""
    settings = run.settings
    rho = run.trainer.evaluate(state.theta)
    state.robustness = float(rho.min())
    if state.robustness > state.best_robustness:
        state.best_robustness, state.best_theta = state.robustness, state.theta.clone()
        state.best_iteration = state.iteration  # the update iteration N made, evaluated after it
    if settings.stop.rule == "samples" and state.robustness > settings.target:
        checked = run.trainer.validation(state.theta)  # as in Trainer.step: the validation states too
        state.done = checked is None or checked[0] >= 1.0


def _sigterm_as_interrupt():
    """Treat SIGTERM like Ctrl-C (checkpoint, reports, clean exit); returns the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt
    return signal.signal(signal.SIGTERM, handler)
