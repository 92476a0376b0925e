"""Compiled exact robustness + critical predicate/time: the fixed interpreter (interp.py) over
the node table and predicate programs of a spec (spec_program.py).  No per-spec compilation."""

from __future__ import annotations

import numpy as np

from . import build
from .spec_program import Unsupported, node_table, predicate_programs, predicate_ranges

PARALLEL_BATCH = 64


class FastCritical:
    def __init__(self, cs, names: list[str]):
        if not build.available():
            raise Unsupported("numba is not installed")
        from . import interp
        self.k = interp
        self.cs, self.names = cs, list(names)
        self.table, preds, self.total = node_table(cs.formula)
        code, consts, starts, self.depth = predicate_programs(preds, self.names)
        self.n_pred = len(preds)
        self.min_len = cs.horizon + 1
        self.prog = (code, consts, starts, *predicate_ranges(self.table, self.n_pred, self.min_len))
        X = np.zeros((1, max(self.min_len, 1), len(self.names)))
        try:
            self(X)  # compile (or load from numba's cache) now
        except Exception as exc:
            raise Unsupported(f"the compiled evaluator could not be built ({type(exc).__name__})") from None

    def __call__(self, X: np.ndarray, skip_nan: bool = False):
        """(value [B], pred [B], time [B]) for traces X [B, T, n] (float64, T > horizon).
        skip_nan: min and max skip a NaN operand (train.objectives.SkipNaN's algebra)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.shape[1] < self.min_len:
            raise ValueError(f"traces need at least {self.min_len} steps")
        B = X.shape[0]
        v, p, t = np.empty(B), np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int64)
        kern = self.k.critical_batch_parallel if B >= PARALLEL_BATCH else self.k.critical_batch
        kern(X, self.table, self.prog, self.n_pred, self.depth, self.total, v, p, t, skip_nan)
        return v, p, t


def fast_critical(cs, names):
    """A FastCritical for this spec, or None where the compiled path does not apply."""
    return fast_critical_or_reason(cs, names)[0]


def fast_critical_or_reason(cs, names) -> tuple[FastCritical | None, str | None]:
    """(evaluator, None), or (None, why the compiled path does not apply): never silent."""
    try:
        return FastCritical(cs, names), None
    except Unsupported as exc:
        return None, str(exc)
