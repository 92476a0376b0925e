"""Random initial states and noise: every draw the package makes outside the trainer's own
sampling of time steps, in one place.

Two conventions, each with its reason:

* **The runs of a seed** (`verify`, `simulate`, `[initial] train_samples = N`): run i of seed s
  starts from the i-th state of one uniform stream in the initial box (a torch generator seeded
  with s, drawn in float64), perturbed by the i-th row of the initial noise, and is disturbed by
  the i-th process-noise sequence.  The noise of run i comes from a numpy generator seeded with
  (s, 7, i // NOISE_BLOCK), so any range of runs can be drawn alone: results do not depend on
  --batch-size, memory does not grow with M, and `simulate --samples N --seed s` shows exactly
  the first N runs `verify --seed s` checks.
* **Training's draws** (a random s0* per iteration, its noise, the success-rate check): from the
  numpy generator in the training state, which the checkpoint stores, so `--resume` continues
  the very same sequence.  One call per draw, in the order the trainer asks.
"""

from __future__ import annotations

import numpy as np
import torch

NOISE_BLOCK = 256  # runs whose noise shares one seeded generator


def initial_box(task, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """The initial set's corners (low, high) [n], in the model's state order (unnamed states: 0)."""
    ini = task.config.initial
    low = torch.tensor([float(ini.low.get(s, 0.0)) for s in task.states], dtype=dtype)
    high = torch.tensor([float(ini.high.get(s, 0.0)) for s in task.states], dtype=dtype)
    return low, high


# ------------------------------------------------------------------- the runs of a seed

def uniform_states(task, seed: int = 0, dtype=torch.float64):
    """`draw(n)` -> the next n states [n, dims] of seed's uniform stream in the initial box.

    Drawing M in chunks gives exactly the M states of one draw, without holding all M at once."""
    low, high = initial_box(task, torch.float64)
    gen = torch.Generator().manual_seed(seed)

    def draw(n: int) -> torch.Tensor:
        u = torch.rand((n, len(task.states)), generator=gen, dtype=torch.float64)
        return (low + (high - low) * u).to(dtype)
    draw.generator = gen  # type: ignore[attr-defined]  # its state at a run: where a block resumes
    return draw


def run_noise(task, seed: int, start: int, stop: int, dtype=torch.float64):
    """(initial noise [B, n], process noise [B, K, n]) of runs start..stop-1 (None where absent).

    A block's draws are generated row by row (the same stream as one [NOISE_BLOCK, K, n] draw), so
    only the rows of runs start..stop-1 are ever held."""
    std_i, std_p = task.initial_std(torch.float64), task.process_std(torch.float64)
    n, K = len(task.states), task.steps
    ini, proc = [], []
    for blk in range(start // NOISE_BLOCK, (stop - 1) // NOISE_BLOCK + 1):
        rng = np.random.default_rng([seed, 7, blk])
        zi = rng.standard_normal((NOISE_BLOCK, n))
        lo = max(start - blk * NOISE_BLOCK, 0)
        hi = min(stop - blk * NOISE_BLOCK, NOISE_BLOCK)
        ini.append(zi[lo:hi])
        if std_p is not None:
            rows = []
            for r in range(hi):
                z = rng.standard_normal((K, n))  # rows before lo are drawn to advance the stream
                if r >= lo:
                    rows.append(z)
            proc.append(np.stack(rows))
    d0 = None if std_i is None else std_i * torch.as_tensor(np.concatenate(ini), dtype=torch.float64)
    w = None if std_p is None else std_p * torch.as_tensor(np.concatenate(proc), dtype=torch.float64)
    return (None if d0 is None else d0.to(dtype)), (None if w is None else w.to(dtype))


def has_noise(task) -> bool:
    return task.process_std() is not None or task.initial_std() is not None


class Runs:
    """The runs of a seed, drawn in order: `take(n)` -> (s0 [n, dims], process noise [n, K, dims]
    or None) of the next n runs; with `noise=False` the states are the plain uniform draws."""

    def __init__(self, task, seed: int, noise: bool, dtype=torch.float64):
        self.task, self.seed, self.noise, self.dtype = task, seed, noise, dtype
        self.states = uniform_states(task, seed, dtype)
        self.start = 0

    def take(self, n: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        s0 = self.states(n)
        w = None
        if self.noise:
            s0, w = perturbed(self.task, self.seed, s0, self.start, self.dtype)
        self.start += n
        return s0, w

    def skip(self, n: int) -> None:
        """Pass over the next n runs, as `take(n)` would (the noise is drawn per run: nothing to skip)."""
        self.states(n)
        self.start += n

    def position(self) -> tuple[int, torch.Tensor]:
        """(the next run, the uniform stream's state there): `resume` continues from it elsewhere."""
        return self.start, self.states.generator.get_state()

    def resume(self, position: tuple[int, torch.Tensor]) -> Runs:
        """Continue from a `position` of this seed's runs (another process's, say); returns self."""
        self.start = position[0]
        self.states.generator.set_state(position[1])
        return self


def perturbed(task, seed: int, s0: torch.Tensor, start: int = 0, dtype=torch.float64):
    """Given start states s0 [B, n] of runs start..start+B-1: (s0 + their initial noise, their
    process noise or None)."""
    d0, w = run_noise(task, seed, start, start + len(s0), dtype)
    return (s0 if d0 is None else s0 + d0), w


# ------------------------------------------------------------------- training's draws

def training_initial(task, dtype, device):
    """`draw(rng)` -> one uniform initial state [n] from the training generator."""
    low, high = initial_box(task, dtype)

    def draw(rng: np.random.Generator) -> torch.Tensor:
        u = torch.as_tensor(rng.random(len(task.states)), dtype=dtype)
        return (low + (high - low) * u).to(device)
    return draw


def training_noise(task, dtype, device):
    """`draw(rng)` -> (initial perturbation [n], process noise [K, n]) from the training generator,
    or None for a noise-free task.  The initial noise is drawn first, then the process noise."""
    std_p, std_i = task.process_std(dtype), task.initial_std(dtype)
    if std_p is None and std_i is None:
        return None
    n, K = len(task.states), task.steps

    def draw(rng: np.random.Generator):
        ds0 = (torch.zeros(n, dtype=dtype) if std_i is None
               else std_i * torch.as_tensor(rng.standard_normal(n), dtype=dtype))
        w = None if std_p is None else std_p * torch.as_tensor(rng.standard_normal((K, n)), dtype=dtype)
        return ds0.to(device), (torch.zeros(K, n, dtype=dtype, device=device) if w is None else w.to(device))
    return draw
