"""A task: model + spec + controller + settings, loaded from a task TOML and checked together.

Paths in the task file are relative to it.  The spec's signals must be model states (the
trajectory `s_0 .. s_K` is the trace); the rollout length K defaults to the spec's horizon.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from .agents import expand_task, model_from_data
from .config import ModelConfig, TaskConfig, _read_toml, key_line, load_task_config
from .errors import Span, StlsynthError
from .files import read_text
from .limits import MAX_STEPS, MAX_TRAIN_STATES, check_trajectories
from .spec import Spec, parse_spec


@dataclass(frozen=True)
class Task:
    path: Path
    config: TaskConfig
    text: str
    model: ModelConfig
    model_path: Path
    model_text: str
    spec: Spec
    spec_path: Path
    spec_text: str
    steps: int

    @property
    def states(self) -> list[str]:
        return list(self.model.states)

    def dynamics(self):
        from .dynamics import Dynamics
        return Dynamics(self.model, str(self.model_path), self.model_text)

    def compiled_spec(self):
        from .semantics import compile_spec
        return compile_spec(self.spec)

    # -- initial states (the random draws themselves: draws.py)
    def initial_box(self, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        from .draws import initial_box
        return initial_box(self, dtype)

    def train_states(self, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
        """The training initial states [N, n]: box corners and/or centre, N uniform, or a list."""
        ini = self.config.initial
        low, high = self.initial_box(dtype)
        mode = ini.train_samples
        self._check_train_count(low, high)
        if isinstance(mode, list):
            return torch.tensor([[float(p.get(s, 0.0)) for s in self.states] for p in mode], dtype=dtype)
        if isinstance(mode, int):
            return self.sample_initial(mode, seed, dtype)
        out = []
        if mode in ("corners", "corners+center"):
            free = [i for i in range(len(self.states)) if high[i] > low[i]]
            for signs in itertools.product((1, 0), repeat=len(free)):
                s = low.clone()
                for i, up in zip(free, signs, strict=True):
                    s[i] = high[i] if up else low[i]
                out.append(s)
        if mode in ("center", "corners+center"):
            centre = (low + high) / 2
            if not any(torch.equal(centre, s) for s in out):
                out.append(centre)
        return torch.stack(out)

    def _check_train_count(self, low: torch.Tensor, high: torch.Tensor) -> None:
        """Refuse (before enumerating) more training states than MAX_TRAIN_STATES: 2^d corners grow fast."""
        mode = self.config.initial.train_samples
        line = key_line(self.text, ("initial", "train_samples")) or key_line(self.text, ("initial",))
        where = dict(file=str(self.path), span=Span(line, 0) if line else None)
        if isinstance(mode, (int, list)):
            n = mode if isinstance(mode, int) else len(mode)
            MAX_TRAIN_STATES.check(n, "[initial] train_samples", **where)
        elif mode in ("corners", "corners+center"):
            free = int((high > low).sum())
            centre = mode == "corners+center" and free > 0
            MAX_TRAIN_STATES.check(2 ** free + centre, f'[initial] train_samples = "{mode}" on a {free}-D box: '
                                   f'the number of training states (2^{free} corners{" + the centre" if centre else ""})',
                                   hint='use `train_samples = N` (N uniform samples) or "center"', **where)

    def sample_initial(self, n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
        """The start states of the first `n` runs of `seed` (uniform in the initial box)."""
        return self.initial_draws(seed, dtype)(n)

    def initial_draws(self, seed: int = 0, dtype=torch.float64):
        """`draw(n)` -> the next `n` states of the stream `sample_initial` draws from."""
        from .draws import uniform_states
        return uniform_states(self, seed, dtype)

    def check_batch(self, batch: int, what: str, hint: str | None = None) -> None:
        """`batch` trajectories of this task (K + 1 states each) fit MAX_ELEMENTS, checked before allocating."""
        check_trajectories(batch, self.steps, len(self.states), what, hint=hint, file=str(self.path))

    def check_training(self, n_states: int) -> None:
        """The rollouts a training iteration holds at once fit MAX_ELEMENTS."""
        self.check_batch(n_states, "the training rollouts")
        train = self.config.train
        if train.stop.rule == "success_rate":
            self.check_batch(train.stop.samples, "the success-rate check's rollouts",
                             hint="lower train.stop.samples")
        if train.validate_n:
            self.check_batch(train.validate_n, "the validation rollouts", hint="lower train.validate")

    def process_std(self, dtype=torch.float64) -> torch.Tensor | None:
        noise = self.config.noise
        if noise is None or not noise.enabled or not noise.process:
            return None
        return torch.tensor([float(noise.process.get(s, 0.0)) for s in self.states], dtype=dtype)

    def initial_std(self, dtype=torch.float64) -> torch.Tensor | None:
        noise = self.config.noise
        if noise is None or not noise.enabled or not noise.initial:
            return None
        return torch.tensor([float(noise.initial.get(s, 0.0)) for s in self.states], dtype=dtype)


def _check_names(path: Path, text: str, section: tuple, names, allowed: list[str], what: str) -> None:
    for n in names:
        if n not in allowed:
            line = key_line(text, section)
            raise StlsynthError(f"{what}: `{n}` is not a state of the model (states: {', '.join(allowed)})",
                                file=str(path), span=Span(line, 0) if line else None)


def _named_path(path: Path, text: str, key: tuple, value: str) -> Path:
    """A file named in the task at `key`, resolved against the task's folder."""
    line = key_line(text, key)
    where = dict(file=str(path), span=Span(line, 0) if line else None)
    if "\0" in value or "\0" in str(path):
        raise StlsynthError(f"`{'.'.join(key)}`: a path cannot contain a NUL byte", **where)
    try:
        return (path.parent / value).resolve()
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        raise StlsynthError(f"`{'.'.join(key)}`: cannot resolve `{value}`: {exc}", **where) from None


def load_task(path: str | Path, params: dict[str, float] | None = None,
              overrides: dict | None = None, texts: dict[str, str] | None = None) -> Task:
    """Load and cross-check a task file; `params` override spec params (after the task's own).

    `texts` maps (resolved) file paths to their contents, to rebuild a task from a checkpoint:
    then nothing is read from disk, and a file missing from it is an error (the same checks
    apply to the texts as to the files).
    """
    path = Path(path)
    cfg, text = load_task_config(path, _embedded(texts, path), overrides)
    model_path = _file(path, text, ("model",), cfg.model, texts)
    model_text, model_data = _read_toml(model_path, _embedded(texts, model_path))
    model, agents = model_from_data(model_data, model_path, model_text)
    cfg = expand_task(cfg, agents, path, text)
    spec_path = _file(path, text, ("spec",), cfg.spec, texts)
    if cfg.controller.weights is not None:
        _file(path, text, ("controller", "weights"), cfg.controller.weights, texts)
    if texts is not None:
        spec_text = _embedded(texts, spec_path)
    elif not spec_path.exists():
        line = key_line(text, ("spec",))
        raise StlsynthError(f"spec file not found: {spec_path}", file=str(path),
                            span=Span(line, 0) if line else None)
    else:
        spec_text = read_text(spec_path, "spec")
    merged = {**cfg.params, **(params or {})}
    spec = parse_spec(spec_text, str(spec_path), merged, signals=list(model.states))
    states = list(model.states)
    _check_names(path, text, ("initial", "low"), cfg.initial.low, states, "[initial] low")
    _check_names(path, text, ("initial", "high"), cfg.initial.high, states, "[initial] high")
    if cfg.noise is not None:
        _check_names(path, text, ("noise", "process"), cfg.noise.process, states, "[noise] process")
        _check_names(path, text, ("noise", "initial"), cfg.noise.initial, states, "[noise] initial")
    for key in ("input_center", "input_scale"):
        _check_names(path, text, ("controller", key), getattr(cfg.controller, key), states, f"[controller] {key}")
    if cfg.plot is not None:
        _check_names(path, text, ("plot",), [cfg.plot.x, cfg.plot.y], states, "[plot]")
    wp = cfg.train.waypoints
    _check_names(path, text, ("train", "waypoints"), wp.coordinates, states, "[train.waypoints] coordinates")
    # (the points' lengths against the coordinates: config.Waypoints)
    steps = cfg.steps if cfg.steps is not None else spec.horizon
    if steps < 1:  # a rollout needs at least one control step
        raise StlsynthError("the spec's horizon is 0 steps, so there is nothing to control; "
                            "give the rollout length with `steps = K` (K >= 1)", file=str(path))
    if cfg.steps is not None:
        line = key_line(text, ("steps",))
        MAX_STEPS.check(steps, "steps", file=str(path), span=Span(line, 0) if line else None)
    sub = model.integrator.substeps
    if steps * sub > MAX_STEPS.value:  # each step integrates `sub` plant steps
        line = key_line(model_text, ("integrator", "substeps"))
        MAX_STEPS.check(steps * sub, f"the rollout's integration steps (K = {steps} x {sub} substeps)",
                        file=str(model_path), span=Span(line, 0) if line else None)
    if steps < spec.horizon:
        line = key_line(text, ("steps",))
        raise StlsynthError(f"steps = {steps} is shorter than the spec's horizon {spec.horizon}",
                            file=str(path), span=Span(line, 0) if line else None)
    cfg = cfg.model_copy(update={"train": cfg.train.with_steps(steps)})
    return Task(path, cfg, text, model, model_path, model_text, spec, spec_path, spec_text, steps)


def _file(path: Path, text: str, key: tuple, rel: str, texts: dict[str, str] | None) -> Path:
    """The path of the file named at `key` in the task, resolved against the task's folder; with
    `texts`, the key it is stored under (the path as resolved when the checkpoint was written,
    symlinks included)."""
    line = key_line(text, key)
    where = dict(file=str(path), span=Span(line, 0) if line else None)
    if "\0" in rel or "\0" in str(path):
        raise StlsynthError(f"`{'.'.join(key)}`: a path cannot contain a NUL byte", **where)
    base = path.parent
    try:
        if texts is None:
            return (base / rel).resolve()
        plain = Path(os.path.normpath(base / rel))
        if str(plain) not in texts and str((base / rel).resolve()) in texts:
            return (base / rel).resolve()
        return plain
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        raise StlsynthError(f"`{'.'.join(key)}`: cannot resolve `{rel}`: {exc}", **where) from None


def _embedded(texts: dict[str, str] | None, path: Path) -> str | None:
    """The embedded text of `path` (None: read the file); never falls back to the disk."""
    if texts is None:
        return None
    text = texts.get(str(path))
    if not isinstance(text, str):
        raise StlsynthError(f"damaged checkpoint: it holds no text for {path}")
    return text
