"""The end of a run: report.json (the summary `train --json` prints from), report.md and the plots."""

from __future__ import annotations

from pathlib import Path

import torch

from .. import __version__, jsonout
from ..atomic import atomic_text
from ..config import TrainConfig
from ..task import Task
from .algorithm import State, Trainer
from .rundir import read_history


def write_reports(out: Path, task: Task, trainer: Trainer, state: State, settings: TrainConfig,
                  device: str, interrupted: bool, controller=None) -> dict:
    """Evaluate the reported weights on the training states; write and return the summary
    (`controller`: the network, whose input map the settings record)."""
    theta = state.theta if state.done or state.best_theta is None else state.best_theta
    states, _ = trainer.engine.simulate(theta, trainer.S0)
    rho = trainer.obj.exact(states).cpu()
    summary = _summary(out, task, trainer, state, settings, device, interrupted, rho)
    summary["settings"]["input_normalization"] = _input_map(task, controller)
    # [train] validate: the fraction of the validation initial states the controller satisfies
    checked = trainer.validation(theta)
    summary["validation_rate"] = None if checked is None else checked[0]
    atomic_text(out / "report.json", jsonout.dumps(summary, indent=2) + "\n")
    atomic_text(out / "report.md", markdown(summary, task))
    _plots(out, task, settings, states, rho, summary["robustness"])
    return summary


def _summary(out: Path, task: Task, trainer: Trainer, state: State, settings: TrainConfig, device: str,
             interrupted: bool, rho: torch.Tensor) -> dict:
    robustness = float(rho.min())
    return {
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


def _input_map(task: Task, controller) -> dict | None:
    """The controller's input map per state (None: raw states), as the checkpoint holds it."""
    from ..normalize import describe
    norm = getattr(controller, "normalization", None)  # an open-loop controller has none
    return None if norm is None else describe(task.states, *norm)


def _plots(out: Path, task: Task, settings: TrainConfig, states, rho, robustness: float) -> None:
    from ..plot import plot_learning_curve, task_title, write_report_plots
    hist = read_history(out / "history.jsonl")
    if hist:
        plot_learning_curve(out / "learning_curve.png", [h["robustness"] for h in hist],
                            [h.get("method", "") for h in hist],
                            title=task_title(task, f"{settings.algorithm} (colour: update chosen that iteration)"),
                            iterations=[h["iteration"] for h in hist])
    write_report_plots(out, task, states, rho, f"trained controller, min robustness {robustness:.4g}")


def _last_success_rate(path: Path) -> float | None:
    rates = [h["success_rate"] for h in read_history(path) if "success_rate" in h]
    return rates[-1] if rates else None


def markdown(s: dict, task: Task) -> str:
    """report.md from the summary."""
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
        "- `controller.pt` (checkpoint), `history.jsonl`, `learning_curve.png`, `signals.png`, `trajectories.png`", "",
    ]
    return "\n".join(lines)
