"""Resource limits: refuse work that would hang or exhaust memory, before allocating anything.

Each limit has a default sized well above every shipped case study and an environment variable
that raises (or lowers) it; exceeding one is a one-line `StlsynthError` that names the limit and
the variable.  The README's "Limits" section lists them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from .errors import Span, StlsynthError


@dataclass(frozen=True)
class Limit:
    env: str       # the environment variable that overrides the default
    default: int
    unit: str      # what is counted, for messages ("steps", "training states", ...)

    @property
    def value(self) -> int:
        raw = os.environ.get(self.env)
        if raw is None or not raw.strip():
            return self.default
        try:
            v = int(raw.strip().replace("_", ""))
        except ValueError:
            v = 0
        if v < 1:
            raise StlsynthError(f"{self.env} must be a positive integer, got `{raw}`")
        return v

    def check(self, count: int | float, what: str, *, file: str | None = None, span: Span | None = None,
              hint: str | None = None) -> None:
        """Raise if `count` exceeds the limit; `what` says what was counted ("the spec's horizon")."""
        limit = self.value
        if count > limit:
            small = not isinstance(count, float) or (count.is_integer() and count < 1e15)
            shown = str(int(count)) if small else f"{count:g}"
            raise StlsynthError(f"{what} is {shown}, more than the limit of {limit} {self.unit} "
                                f"(set {self.env} to raise it)", file=file, span=span, hint=hint)


# Rollout length K, every interval bound and the spec's horizon (the shipped maximum is 1500).
MAX_STEPS = Limit("STLSYNTH_MAX_STEPS", 100_000, "steps")
# Values held at once for a batch of trajectories or traces: batch x (K + 1) x signals
# (10^8 float64 values are 800 MB; the shipped verification batches hold at most 2.1 * 10^7).
MAX_ELEMENTS = Limit("STLSYNTH_MAX_ELEMENTS", 100_000_000, "values")
# Training initial states (box corners, `train_samples = N` or a list): each is simulated every
# iteration.  4096 = the corners of a 12-D box.
MAX_TRAIN_STATES = Limit("STLSYNTH_MAX_TRAIN_STATES", 4096, "training states")
# Agents of a model's `[agents]` table (each repeats the per-agent states, actions and equations).
MAX_AGENTS = Limit("STLSYNTH_MAX_AGENTS", 10_000, "agents")


def check_trajectories(batch: int, steps: int, width: int, what: str, hint: str | None = None,
                       file: str | None = None) -> None:
    """A batch of `batch` trajectories of `steps + 1` samples of `width` values fits MAX_ELEMENTS."""
    MAX_ELEMENTS.check(batch * (steps + 1) * width,
                       f"the size of {what} ({batch} x {steps + 1} steps x {width})", hint=hint, file=file)
