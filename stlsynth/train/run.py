"""`stlsynth train`: build the engine from a task, run the trainer, write checkpoints and reports.

Output folder (never overwritten without `force`):
  controller.pt       checkpoint (weights + texts + training state), written atomically,
                      periodically and at the end (also on Ctrl-C)
  history.jsonl       one JSON line per iteration
  report.json/.md     the summary; learning_curve.png, trajectories.png

With `force`, an earlier run's files (verification reports and `attempts/` included) stay until
the new run writes its first checkpoint: until then its history goes to a hidden temporary file,
so a run that fails early leaves the folder as it was.  A checkpoint always holds the last
*completed* iteration (an interrupt mid-iteration rolls back to it), so `--resume` is exact.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import torch

from .. import jsonout
from .. import __version__
from ..atomic import atomic_text, write_error
from ..config import TrainConfig
from ..errors import StlsynthError
from ..task import Task, load_task
from .adam import Moments
from .algorithm import State, Trainer
from .checkpoint import load_checkpoint, save_checkpoint
from .engine import Engine, TorchEngine, Unsupported
from .objectives import Objectives

OUTPUTS = ("controller.pt", "history.jsonl", "report.json", "report.md", "learning_curve.png",
           "trajectories.png")
VERIFY_OUTPUTS = ("verify.json", "verify.md", "robustness_hist.png")
PARTIAL_HISTORY = ".history.jsonl.partial"  # a new run's history until its first checkpoint
CHECKPOINT_EVERY_S = 30.0


class Interrupted(Exception):
    """Ctrl-C during training: the checkpoint and reports were written."""

    def __init__(self, summary: dict):
        super().__init__("interrupted")
        self.summary = summary


# ------------------------------------------------------------------ building blocks

def build_controller_for(task: Task, seed: int, dtype=torch.float64):
    from ..dynamics import build_controller, load_weights_json
    cfg = task.config.controller
    n, m = len(task.model.states), len(task.model.actions)
    if cfg.weights:
        path = (task.path.parent / cfg.weights).resolve()
        ctrl = load_weights_json(path, n, m, task.steps, dtype=dtype)
        if cfg.kind != "mlp" or ctrl.time_input != cfg.time_input or \
                [l.out_features for l in ctrl.layers[:-1]] != list(cfg.hidden):
            raise StlsynthError(f"the initial weights {cfg.weights} do not match [controller] "
                                f"(hidden = {[l.out_features for l in ctrl.layers[:-1]]}, "
                                f"time_input = {ctrl.time_input})", file=str(task.path))
        return ctrl
    return build_controller(cfg, n, m, task.steps, seed, dtype)


def controller_info(task: Task, ctrl) -> dict:
    cfg = task.config.controller
    info = {"kind": cfg.kind, "states": task.states, "actions": list(task.model.actions),
            "horizon": task.steps}
    if cfg.kind == "mlp":
        info.update(architecture=ctrl.architecture, hidden=list(cfg.hidden), time_input=ctrl.time_input,
                    activation="tanh")
    return info


def task_from_checkpoint(data: dict) -> Task:
    """The task exactly as trained, rebuilt from the texts stored in the checkpoint."""
    texts = {data["task"]["path"]: data["task"]["text"], data["model"]["path"]: data["model"]["text"],
             data["spec"]["path"]: data["spec"]["text"]}
    overrides = json.loads(data.get("overrides", "{}") or "{}")
    return load_task(data["task"]["path"], dict(data["params"]), overrides or None, texts=texts)


def controller_from_checkpoint(data: dict, task: Task, dtype=torch.float64, which: str = "theta"):
    from torch.nn.utils import vector_to_parameters
    ctrl = build_controller_for_checkpoint(data, task, dtype)
    theta = data[which].to(dtype)
    n_params = sum(p.numel() for p in ctrl.parameters())
    if theta.numel() != n_params:
        raise StlsynthError(f"damaged checkpoint: {theta.numel()} weights for a controller with {n_params}")
    with torch.no_grad():
        vector_to_parameters(theta, list(ctrl.parameters()))
    return ctrl


def build_controller_for_checkpoint(data: dict, task: Task, dtype):
    from ..dynamics.controller import MLPController, OpenLoopController
    info = data["controller"]
    n, m = len(task.model.states), len(task.model.actions)
    if (list(info["states"]), list(info["actions"]), info["horizon"]) != \
            (list(task.states), list(task.model.actions), task.steps):
        raise StlsynthError("damaged checkpoint: its controller section does not match its task "
                            "(states, actions or horizon)")
    if info["kind"] == "open_loop":
        return OpenLoopController(m, task.steps).to(dtype)
    return MLPController(n, m, list(info["hidden"]), info["time_input"], task.steps).to(dtype)


def make_engine(task: Task, ctrl, dtype, device: str, name: str = "auto"):
    """The compiled engine where it applies (CPU, float64, numba installed), else torch."""
    if name not in ("auto", "numba", "torch"):
        raise StlsynthError(f"--engine must be auto, numba or torch, got `{name}`")
    if name != "torch":
        from ..fast.engine import NumbaEngine
        try:
            return NumbaEngine(task.dynamics(), ctrl, task.steps, dtype=dtype, device=device)
        except Unsupported as exc:
            if name == "numba":
                raise StlsynthError(f"--engine numba: {exc}") from None
            engine = TorchEngine(task.dynamics(), ctrl, task.steps, dtype=dtype, device=device)
            engine.fallback = str(exc)  # never silent: engine_description says why
            return engine
    return TorchEngine(task.dynamics(), ctrl, task.steps, dtype=dtype, device=device)


def engine_description(engine: Engine) -> str:
    return engine.describe()


def _noise_sampler(task: Task, dtype, device):
    std_p, std_i = task.process_std(dtype), task.initial_std(dtype)
    if std_p is None and std_i is None:
        return None
    n, K = len(task.states), task.steps

    def draw(rng: np.random.Generator):
        ds0 = torch.zeros(n, dtype=dtype) if std_i is None else std_i * torch.as_tensor(rng.standard_normal(n), dtype=dtype)
        w = None if std_p is None else std_p * torch.as_tensor(rng.standard_normal((K, n)), dtype=dtype)
        return ds0.to(device), (torch.zeros(K, n, dtype=dtype, device=device) if w is None else w.to(device))
    return draw


def _initial_sampler(task: Task, dtype, device):
    low, high = task._box(dtype)

    def draw(rng: np.random.Generator):
        u = torch.as_tensor(rng.random(len(task.states)), dtype=dtype)
        return (low + (high - low) * u).to(device)
    return draw


# ------------------------------------------------------------------------ the run

def prepare_out(out: Path, resume: bool, force: bool) -> None:
    if resume:
        if not (out / "controller.pt").exists():
            raise StlsynthError(f"nothing to resume: {out / 'controller.pt'} does not exist")
        return
    existing = previous_outputs(out)
    if existing and not force:
        raise StlsynthError(f"{out} already holds a training run ({existing[0].name}); pass --force to "
                            f"overwrite it, --resume to continue it, or choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out, exc) from None


def previous_outputs(out: Path) -> list[Path]:
    """What an earlier run (and its verification) left in `out`; `--force` replaces all of it."""
    return [out / f for f in (*OUTPUTS, *VERIFY_OUTPUTS, "attempts") if (out / f).exists()]


def remove_previous(out: Path) -> None:
    """Remove an earlier run's files (the checkpoint first, so no moment pairs an old checkpoint
    with a new history); called once the new run has produced its own."""
    try:
        for f in (*OUTPUTS, *VERIFY_OUTPUTS):  # OUTPUTS[0] is controller.pt
            (out / f).unlink(missing_ok=True)
        if (out / "attempts").is_dir():
            shutil.rmtree(out / "attempts")
    except OSError as exc:
        raise write_error(out, exc) from None


def train(task_path: Path, out: Path, *, params: dict | None = None, overrides: dict | None = None,
          device: str = "cpu", engine_name: str = "auto", resume: bool = False, force: bool = False, max_iterations: int | None = None,
          on_start=None, on_record=None, checkpoint_every_s: float = CHECKPOINT_EVERY_S,
          texts: dict[str, str] | None = None) -> dict:
    """Train; returns the summary (also written to report.json).  Raises Interrupted on Ctrl-C.

    `texts` (path -> contents of the task, model and spec files) trains without reading them
    from disk: a worker on another machine."""
    dtype = torch.float64  # margins of 1e-3 on coordinates of ~100: float32 is not enough (measured)
    prepare_out(out, resume, force)
    ckpt_path = out / "controller.pt"
    data = load_checkpoint(ckpt_path) if resume else None
    if data is not None:  # the run exactly as it was: the stored texts, params and overrides
        overrides = json.loads(data.get("overrides", "{}") or "{}")
        params = dict(data["params"])
        if max_iterations is not None:
            overrides.setdefault("train", {})["max_iterations"] = max_iterations
        data["overrides"] = json.dumps(overrides)
        task = task_from_checkpoint(data)
    else:
        overrides = dict(overrides or {})
        if max_iterations is not None:
            overrides.setdefault("train", {})["max_iterations"] = max_iterations
        task = load_task(Path(task_path).resolve(), params, overrides or None, texts=texts)
        params = dict(params or {})
    seed = task.config.train.seed
    S0 = task.train_states(seed, dtype).to(device)  # sizes checked before anything is compiled
    task.check_training(len(S0))
    # on resume the weights come from the checkpoint: never read `[controller] weights` from disk
    ctrl = build_controller_for(task, seed, dtype) if data is None else build_controller_for_checkpoint(data, task, dtype)
    engine = make_engine(task, ctrl, dtype, device, engine_name)
    t_obj = time.perf_counter()
    objectives = Objectives(task, task.config.train.b, dtype=dtype, device=device,
                            compiled=engine.compiled)
    spec_s = time.perf_counter() - t_obj
    settings = task.config.train
    trainer = Trainer(task, engine, objectives, settings, S0,
                      initial_sampler=_initial_sampler(task, dtype, device),
                      noise_sampler=_noise_sampler(task, dtype, device))
    if data is None:
        theta = engine.get_theta()
        state = State(theta=theta, moments=Moments.zeros_like(theta), rng=np.random.default_rng(seed))
    else:
        state = State.from_dict(data.get("training"), device, dtype)
        _truncate_history(out / "history.jsonl", state.iteration)

    def payload(final: bool) -> dict:
        theta = state.theta if state.done or state.best_theta is None else state.best_theta
        return {
            "controller": controller_info(task, ctrl),
            "theta": theta.detach().cpu(),
            "task": {"path": str(task.path), "text": task.text},
            "model": {"path": str(task.model_path), "text": task.model_text},
            "spec": {"path": str(task.spec_path), "text": task.spec_text},
            "params": {k: float(v) for k, v in params.items()},
            "overrides": json.dumps(overrides or {}),
            "training": {**state.to_dict(), "settings": json.dumps(settings.summary()), "final": final},
        }

    if on_start is not None:
        desc = engine_description(engine)
        if objectives.fast is not None:
            desc += f", compiled spec evaluator ready in {spec_s:.1f} s"
        elif objectives.fast_unavailable is not None:
            desc += f", spec evaluated by torch (compiled evaluator unavailable: {objectives.fast_unavailable})"
        on_start(task, settings, state, desc)
    hist_path = out / "history.jsonl"
    history = _History(out, resume)

    def checkpoint(final: bool) -> None:
        save_checkpoint(ckpt_path, payload(final), before_replace=history.publish)

    last_save = time.monotonic()
    interrupted = False
    diverged = None
    committed = state.snapshot()  # the state after the last iteration in history.jsonl
    previous = _sigterm_as_interrupt()
    try:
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
                if time.monotonic() - last_save > checkpoint_every_s:
                    checkpoint(False)
                    last_save = time.monotonic()
            if diverged is None and not state.done and state.iteration >= settings.max_iterations:
                # the last update was never evaluated: evaluate it so the report is about theta_final
                rho = trainer.evaluate(state.theta)
                state.robustness = float(rho.min())
                if state.robustness > state.best_robustness:
                    state.best_robustness, state.best_theta = state.robustness, state.theta.clone()
                if settings.stop.rule == "samples":
                    state.done = state.robustness > settings.target
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
            history.close()
        if interrupted or diverged is not None:
            state = committed  # mid-iteration: back to the last completed iteration
        checkpoint(True)
        if interrupted:
            _truncate_history(hist_path, state.iteration)
    finally:
        history.discard()  # a run that never checkpointed leaves the folder as it was
    if diverged is not None:
        raise StlsynthError(f"training diverged: the update of iteration {diverged} made the weights or "
                            f"their Adam moments non-finite; {ckpt_path} holds iteration {state.iteration}, "
                            f"the last finite one (try a smaller train.lr)")
    summary = write_reports(out, task, trainer, state, settings, device, interrupted)
    if interrupted:
        raise Interrupted(summary)
    return summary


class _History:
    """history.jsonl as the run appends to it.  A new run writes a hidden temporary file that
    replaces an earlier run's history (and its other files) at the first checkpoint."""

    def __init__(self, out: Path, resume: bool):
        self.out, self.path = out, out / "history.jsonl"
        self.pending = None if resume else out / PARTIAL_HISTORY
        try:
            self.fh = open(self.path if resume else self.pending, "a" if resume else "w")
        except OSError as exc:
            raise write_error(self.pending or self.path, exc) from None

    def write(self, line: str) -> None:
        try:
            self.fh.write(line)
            self.fh.flush()
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def publish(self) -> None:
        """Just before the first checkpoint lands: the earlier run's files go, this history stays
        (the open file follows the rename)."""
        if self.pending is not None:
            remove_previous(self.out)
            try:
                os.replace(self.pending, self.path)
            except OSError as exc:
                raise write_error(self.path, exc) from None
            self.pending = None

    def close(self) -> None:
        self.fh.close()

    def discard(self) -> None:
        if self.pending is not None:
            self.pending.unlink(missing_ok=True)


def _sigterm_as_interrupt():
    """Treat SIGTERM like Ctrl-C (checkpoint, reports, clean exit); returns the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt
    return signal.signal(signal.SIGTERM, handler)


def _truncate_history(path: Path, iteration: int) -> None:
    """Drop history lines written after the checkpoint (a crash between the two)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["iteration"] <= iteration:
                keep.append(line)
        except (ValueError, KeyError, TypeError):
            continue
    atomic_text(path, "".join(l + "\n" for l in keep))


# ------------------------------------------------------------------------ reports

def read_history(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(l) for l in path.read_text().splitlines() if l.strip()]


def write_reports(out: Path, task: Task, trainer: Trainer, state: State, settings: TrainConfig,
                  device: str, interrupted: bool) -> dict:
    from ..plot import plot_learning_curve, plot_trajectories
    theta = state.theta if state.done or state.best_theta is None else state.best_theta
    states, _ = trainer.engine.simulate(theta, trainer.S0)
    rho = trainer.obj.exact(states).cpu()
    robustness = float(rho.min())
    summary = {
        "robustness": robustness,
        "satisfied": state.done if settings.stop.rule == "success_rate" else robustness > settings.target,
        "stop": settings.stop.rule,
        "success_rate": _last_success_rate(out / "history.jsonl"),
        "iterations": state.iteration,
        "runtime_s": round(state.elapsed_s, 3),
        "controller": str(out / "controller.pt"),
        "updates": dict(state.updates),
        "rejected_steps": state.rejected_steps,
        "rejected_smooth": state.rejected_smooth,
        "restarts": state.restarts,
        "best_robustness": state.best_robustness,
        "initial_robustness": state.initial_robustness,
        "interrupted": interrupted,
        "task": str(task.path),
        "train_samples": len(rho),
        "per_sample_robustness": [float(r) for r in rho],
        "settings": settings.summary(),
        "device": device,
        "engine": trainer.engine.name,
        "versions": {"stlsynth": __version__, "torch": str(torch.__version__)},
    }
    atomic_text(out / "report.json", jsonout.dumps(summary, indent=2) + "\n")
    atomic_text(out / "report.md", _markdown(summary, task))
    hist = read_history(out / "history.jsonl")
    if hist:
        plot_learning_curve(out / "learning_curve.png", [h["robustness"] for h in hist],
                            [h.get("method", "") for h in hist],
                            title=f"{task.path.parent.name}: {settings.algorithm} (colour: update chosen that iteration)",
                            iterations=[h["iteration"] for h in hist])
    if task.config.plot is not None:
        plot_trajectories(out / "trajectories.png", states.cpu().numpy(), task.states, task.spec.formula,
                          task.config.plot.x, task.config.plot.y,
                          f"{task.path.parent.name}: trained controller, min robustness {robustness:.4g}", rho)
    return summary


def _last_success_rate(path: Path) -> float | None:
    rates = [h["success_rate"] for h in read_history(path) if "success_rate" in h]
    return rates[-1] if rates else None


def _markdown(s: dict, task: Task) -> str:
    st = s["settings"]
    status = "satisfied" if s["satisfied"] else ("interrupted" if s["interrupted"] else "NOT satisfied")
    lines = [
        f"# Training report: {task.path.parent.name}", "",
        f"- task: `{s['task']}`",
        f"- result: **{status}** — min exact robustness over {s['train_samples']} training initial "
        f"states = {s['robustness']:.6g} (target > {st['target']:g})",
        f"- iterations: {s['iterations']}, runtime: {s['runtime_s']:.1f} s, device: {s['device']}",
        f"- updates: waypoint {s['updates']['waypoint']}, critical {s['updates']['critical']}, "
        f"smooth {s['updates']['smooth']}; smooth phases refused by the guard: {s['rejected_smooth']}; "
        f"stall restarts: {s['restarts']}; rejected non-finite steps: {s['rejected_steps']}",
        f"- initial robustness: {s['initial_robustness']:.6g}" if s["initial_robustness"] is not None else "",
        "", "## Settings", "", "| key | value |", "|---|---|",
        *[f"| {k} | {v} |" for k, v in st.items()],
        "", "## Files", "",
        "- `controller.pt` (checkpoint), `history.jsonl`, `learning_curve.png`, `trajectories.png`", "",
    ]
    return "\n".join(lines)
