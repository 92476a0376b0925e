"""What `stlsynth train` was asked to do, as one value passed from the CLI to the run.

Frozen and picklable: a portfolio sends it to its worker processes, each attempt a copy with its
own seed and folder (`attempt`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

CHECKPOINT_EVERY_S = 30.0


@dataclass(frozen=True)
class TrainRequest:
    task: Path                         # the task TOML (ignored on resume: the checkpoint has its texts)
    out: Path                          # the run folder
    params: dict = field(default_factory=dict)     # spec params, NAME -> value (--param)
    overrides: dict = field(default_factory=dict)  # nested task keys (--set, --seed, --faithful, ...)
    device: str = "cpu"
    engine: str = "auto"               # auto | numba | torch
    resume: bool = False
    force: bool = False
    max_iterations: int | None = None  # caps train.max_iterations (also on resume)
    restarts: int = 1                  # > 1: a portfolio of independently seeded attempts
    workers: int | None = None         # processes of a portfolio (None: min(restarts, CPU cores))
    checkpoint_every_s: float = CHECKPOINT_EVERY_S
    reproducible: bool = False         # portable CPU code paths (stlsynth/reproducible.py)
    backend: str = "local"             # where a portfolio's attempts run: local | ray (stlsynth.backends)
    address: str | None = None         # the Ray cluster (None: RAY_ADDRESS, else one started for the call)
    texts: dict | None = None          # path -> text of the task, model and spec: a worker with no shared disk
    time_limit_s: float | None = None  # --time-limit (None: the task's [train.stop] time_limit, if any)
    started: float | None = None       # time.time() when the run began (a portfolio's attempts share it)

    def expired(self) -> bool:
        """Whether the time limit has passed already (an attempt not yet begun is skipped)."""
        return (self.time_limit_s is not None and self.started is not None
                and time.time() - self.started > self.time_limit_s)

    def attempt(self, i: int, seed: int) -> TrainRequest:
        """Attempt i of a portfolio: a single run with `seed`, in out/attempts/i."""
        train = {**self.overrides.get("train", {}), "seed": seed}
        return replace(self, out=self.out / "attempts" / str(i), overrides={**self.overrides, "train": train},
                       force=True, restarts=1, workers=None, backend="local", address=None)
