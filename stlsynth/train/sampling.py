"""Sample sets of time steps for the sampled (controller-dropout) gradients.

A sampled set is sorted times `t1 < ... < tn` in 1..K whose states the objective reads; the
controller calls that stay live (depend on theta) are `{0, t1, ..., t(n-1)}` -- `tn` is the last
state differentiated, so its own controller call cannot influence the objective.
"""

from __future__ import annotations

import numpy as np


def _draw(rng: np.random.Generator, lo: int, hi: int, n: int) -> np.ndarray:
    """`n` distinct uniform integers in lo..hi (inclusive); fewer if the range is smaller."""
    if hi < lo or n <= 0:
        return np.zeros(0, dtype=np.int64)
    n = min(n, hi - lo + 1)
    return np.sort(rng.choice(np.arange(lo, hi + 1), size=n, replace=False))


def critical_times(kstar: int, N: int, K: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(T1, extra): the critical set ending at k* and extra later draws (the reference code's rule).

    N_after = floor((1 - k*/K) N) draws in k*+1..K go to `extra`; T1 is N - N_after - 1 draws in
    1..k*-1 plus k* itself.  The waypoint objective uses T1 u extra (N points in total).
    For k* = 0 the critical gradient is zero: T1 is empty and `extra` is N draws in 1..K.
    """
    if kstar <= 0:
        return np.zeros(0, dtype=np.int64), _draw(rng, 1, K, N)
    n_after = int(np.floor((1 - kstar / K) * N))
    n_before = max(N - n_after - 1, 0)
    t1 = np.sort(np.append(_draw(rng, 1, kstar - 1, n_before), kstar))
    return t1, _draw(rng, kstar + 1, K, n_after)


def random_times(N: int, K: int, rng: np.random.Generator) -> np.ndarray:
    return _draw(rng, 1, K, N)


def smooth_subsets(K: int, M: int, rng: np.random.Generator) -> list[np.ndarray]:
    """M disjoint random subsets covering 1..K: M-1 of size floor(K/M), the last takes the rest."""
    M = max(1, min(M, K))
    pool = rng.permutation(np.arange(1, K + 1))
    size = K // M
    out = [np.sort(pool[q * size:(q + 1) * size]) for q in range(M - 1)]
    out.append(np.sort(pool[(M - 1) * size:]))
    return out


def live_steps(times: np.ndarray, K: int) -> np.ndarray:
    """bool [K]: the controller calls that depend on theta for the sampled set `times`."""
    live = np.zeros(K, dtype=bool)
    if len(times):
        live[0] = True
        live[np.asarray(times[:-1], dtype=np.int64)] = True
    return live
