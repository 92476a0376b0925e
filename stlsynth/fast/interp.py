"""A fixed numba interpreter for exact robustness with critical predicate and time.

The formula is flattened (spec_codegen.py) into a post-order node table; each node owns a slice
of three buffers (value, predicate id, time) holding its signal on the time range its parent
reads.  Kinds: 0 predicate, 1 constant, 2 and, 3 or, 4 always, 5 eventually.  The code does not
depend on the formula, so it is compiled once and cached for every spec.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _keep(meet, va, ta, pa, vc, tc, pc):
    """Keep a over c: meet -> smaller value, join -> larger; ties: earlier time, lower id."""
    if va == vc:
        return ta < tc or (ta == tc and pa <= pc)
    return va < vc if meet else va > vc


@njit(cache=True)
def evaluate_one(PM, kind, arg, win, start, length, off, cstart, ccount, children, V, P, S):
    """Evaluate the node table on one trace's predicate matrix PM [n_pred, T]; root = last node."""
    for i in range(kind.shape[0]):
        k0, L, o = start[i], length[i], off[i]
        kd = kind[i]
        if kd == 0:
            pid = arg[i]
            for k in range(L):
                V[o + k] = PM[pid, k0 + k]
                P[o + k] = pid
                S[o + k] = k0 + k
        elif kd == 1:
            val = np.inf if arg[i] > 0 else -np.inf
            for k in range(L):
                V[o + k] = val
                P[o + k] = -1
                S[o + k] = k0 + k
        elif kd == 2 or kd == 3:
            meet = kd == 2
            c0 = children[cstart[i]]
            oc = off[c0]
            for k in range(L):
                V[o + k] = V[oc + k]
                P[o + k] = P[oc + k]
                S[o + k] = S[oc + k]
            for q in range(1, ccount[i]):
                oc = off[children[cstart[i] + q]]
                for k in range(L):
                    if not _keep(meet, V[o + k], S[o + k], P[o + k], V[oc + k], S[oc + k], P[oc + k]):
                        V[o + k] = V[oc + k]
                        P[o + k] = P[oc + k]
                        S[o + k] = S[oc + k]
        else:
            meet = kd == 4
            oc = off[children[cstart[i]]]
            w = win[i]
            for k in range(L):
                bv, bp, bt = V[oc + k], P[oc + k], S[oc + k]
                for j in range(k + 1, k + w):
                    if not _keep(meet, bv, bt, bp, V[oc + j], S[oc + j], P[oc + j]):
                        bv, bp, bt = V[oc + j], P[oc + j], S[oc + j]
                V[o + k] = bv
                P[o + k] = bp
                S[o + k] = bt
