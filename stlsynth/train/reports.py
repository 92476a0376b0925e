"""The end of a run: report.json (the summary `train --json` prints from), report.md and the plots."""

from __future__ import annotations

from pathlib import Path

import torch

from .. import __version__, jsonout, reproducible as repro
from ..atomic import atomic_text
from ..config import TrainConfig
from ..task import Task
from .algorithm import State, Trainer
from .rundir import read_history

STOP_REASONS = ("satisfied", "max_iterations", "time_limit", "interrupted")


def write_reports(out: Path, task: Task, trainer: Trainer, state: State, settings: TrainConfig,
                  device: str, stopped: str, time_limit_s: float | None = None,
                  reproducible: bool = False, controller=None) -> dict:
    """Evaluate the reported weights on the training states; write and return the summary.
    `stopped` is why the run ended (one of STOP_REASONS); `reproducible`: the run was trained in
    reproducible mode; `controller`: the network, whose input map the settings record."""
    theta = state.theta if state.done or state.best_theta is None else state.best_theta
    states, _ = trainer.engine.simulate(theta, trainer.S0)
    rho = trainer.obj.exact(states).cpu()
    hist = read_history(out / "history.jsonl")
    # [train] validate: the fraction of the validation initial states the controller satisfies
    checked = trainer.validation(theta)
    validation_rate = None if checked is None else checked[0]
    summary = _summary(out, task, trainer, state, settings, device, stopped, rho, hist, validation_rate)
    summary["settings"]["input_normalization"] = _input_map(task, controller)
    summary["time_limit_s"] = time_limit_s
    summary["reproducible"] = reproducible
    summary["cpu_code"] = repro.targets()  # the CPU code paths that computed this run
    summary["validation_rate"] = validation_rate
    atomic_text(out / "report.json", jsonout.dumps(summary, indent=2) + "\n")
    atomic_text(out / "report.md", markdown(summary, task))
    _plots(out, task, settings, states, rho, summary["robustness"], hist)
    return summary


def _summary(out: Path, task: Task, trainer: Trainer, state: State, settings: TrainConfig, device: str,
             stopped: str, rho: torch.Tensor, hist: list[dict], validation_rate: float | None = None) -> dict:
    robustness = float(rho.min())
    satisfied = state.done if settings.stop.rule == "success_rate" else robustness > settings.target
    return {
        "robustness": robustness,
        # with [train] validate, satisfied means the validation states too
        "satisfied": satisfied and (validation_rate is None or validation_rate >= 1.0),
        "stop": settings.stop.rule,
        "stop_reason": stopped,
        "success_rate": _last_success_rate(hist),
        "iterations": state.iteration,
        "runtime_s": round(state.elapsed_s, 3),
        "controller": str(out / "controller.pt"),
        "checkpoint": _checkpoint_iterate(state, robustness),
        "last_robustness": hist[-1]["robustness"] if hist else None,
        "updates": dict(state.updates),
        "rejected_steps": state.rejected_steps,
        "rejected_smooth": state.rejected_smooth,
        "restarts": state.restarts,
        "best_robustness": state.best_robustness,
        "initial_robustness": state.initial_robustness,  # at iteration 1 (after the warm start, if any)
        "warm_start": state.warm_start,
        "polishes": state.polishes,
        "interrupted": stopped == "interrupted",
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


def _checkpoint_iterate(state: State, robustness: float) -> dict:
    """Which weights the checkpoint holds: the best iterate unless the run satisfied the spec
    (then the satisfying, last one) -- so it may differ from the last iteration's robustness."""
    last = state.done or state.best_theta is None or torch.equal(state.best_theta, state.theta)
    return {"iterate": "last" if last else "best",
            "iteration": state.iteration if last or not state.best_iteration else state.best_iteration,
            "robustness": robustness}


def checkpoint_line(s: dict) -> str:
    """The summary's line about the checkpoint's weights (report.md and the end of `train`): the
    best iterate may be an earlier one than the progress output's last value."""
    c = s.get("checkpoint")
    if c is None:
        return ""
    line = f"checkpoint: {c['iterate']} iterate, iteration {c['iteration']}, robustness {c['robustness']:.6g}"
    last = s.get("last_robustness")
    if c["iterate"] == "best" and last is not None and c["iteration"] != s["iterations"]:
        line += f" (last iteration, {s['iterations']}: {last:.6g})"
    return line


def stop_line(s: dict) -> str | None:
    """A line saying the run stopped at its time limit (None for any other stop)."""
    if s.get("stop_reason") != "time_limit":
        return None
    return (f"stopped at the time limit ({s['time_limit_s']:g} s) after iteration {s['iterations']}, "
            f"not satisfied (continue with --resume)")


def _plots(out: Path, task: Task, settings: TrainConfig, states, rho, robustness: float, hist: list[dict]) -> None:
    from ..plot import plot_learning_curve, task_title, write_report_plots
    if hist:
        plot_learning_curve(out / "learning_curve.png", [h["robustness"] for h in hist],
                            [h.get("method", "") for h in hist],
                            title=task_title(task, f"{settings.algorithm} (colour: update chosen that iteration)"),
                            iterations=[h["iteration"] for h in hist])
    write_report_plots(out, task, states, rho, f"trained controller, min robustness {robustness:.4g}")


def _last_success_rate(hist: list[dict]) -> float | None:
    rates = [h["success_rate"] for h in hist if "success_rate" in h]
    return rates[-1] if rates else None


def _stage_parts(stages: dict) -> list[str]:
    """`name robustness (steps)` of each fitting stage the warm start ran, in their order."""
    names = ("plan", "calm", "imitate", "track", "climb", "curriculum", "teach", "teach_climb")
    return [f"{n} {stages[n]['robustness']:.4g} ({stages[n]['steps']} steps)" for n in names if n in stages]


def warm_start_line(w: dict) -> str:
    """report.md's line about the warm start (train/warmstart.py)."""
    st = w["stages"]
    parts = _stage_parts(st)
    if "search" in st:
        parts.append(f"sampled search {st['search']['robustness']:.4g}, refined {st['search']['then']:.4g}")
    if "sampled" in st:
        parts.append("from the sampled plans: " + ", ".join(_stage_parts(st["sampled"])))
    return (f"- warm start at iteration {w.get('iteration', 0)} ({w['seconds']:.1f} s, included in the runtime): "
            f"robustness of the weights before it {w['initial_robustness']:.4g}; " + ", ".join(parts) + f"; handed to Algorithm 1: {w['robustness']:.4g}")


def markdown(s: dict, task: Task) -> str:
    """report.md from the summary."""
    st = s["settings"]
    status = ("satisfied" if s["satisfied"] else "interrupted" if s["interrupted"]
              else "NOT satisfied, stopped at the time limit" if s.get("stop_reason") == "time_limit"
              else "NOT satisfied")
    lines = [
        f"# Training report: {task.path.parent.name}", "",
        f"- task: `{s['task']}`",
        f"- result: **{status}** — min exact robustness over {s['train_samples']} training initial "
        f"states = {s['robustness']:.6g} (target > {st['target']:g})",
        f"- iterations: {s['iterations']}, runtime: {s['runtime_s']:.1f} s, device: {s['device']}",
        f"- {checkpoint_line(s)}",
        f"- updates: waypoint {s['updates']['waypoint']}, critical {s['updates']['critical']}, "
        f"smooth {s['updates']['smooth']}; smooth phases refused by the guard: {s['rejected_smooth']}; "
        f"stall restarts: {s['restarts']} (polishes of the best iterate: {s.get('polishes', 0)}); "
        f"rejected non-finite steps: {s['rejected_steps']}",
        f"- initial robustness: {s['initial_robustness']:.6g}" if s["initial_robustness"] is not None else "",
        warm_start_line(s["warm_start"]) if s.get("warm_start") else "",
        "", "## Settings", "", "| key | value |", "|---|---|",
        *[f"| {k} | {v} |" for k, v in st.items()],
        "", "## Files", "",
        "- `controller.pt` (checkpoint), `history.jsonl`, `learning_curve.png`, `signals.png`, `trajectories.png`", "",
    ]
    return "\n".join(lines)
