"""A fixed numba interpreter for exact robustness with critical predicate and time.

The formula is flattened (spec_program.py) into a post-order node table; each node owns a slice
of three buffers (value, predicate id, time) holding its signal on the time range its parent
reads.  Kinds: 0 predicate, 1 constant, 2 and, 3 or, 4 always, 5 eventually, 6 until,
7 release, 8 once, 9 historically, 10 since, 11 trigger (past operators skip steps before 0).  Predicates are postfix programs over signal vectors.  The code does not depend on
the formula, so it is compiled once and cached for every spec.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _keep(meet, va, ta, pa, vc, tc, pc, skip):
    """Keep a over c: meet -> smaller value, join -> larger; ties: earlier time, lower id.
    skip: a NaN value is absent (the other operand is kept; NaN only where both are)."""
    if skip:
        if vc != vc:
            return True
        if va != va:
            return False
    if va == vc:
        return ta < tc or (ta == tc and pa <= pc)
    return va < vc if meet else va > vc


@njit(cache=True)
def evaluate_one(PM, kind, arg, win, start, length, off, cstart, ccount, children, V, P, S, skip=False):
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
                    if not _keep(meet, V[o + k], S[o + k], P[o + k], V[oc + k], S[oc + k], P[oc + k], skip):
                        V[o + k] = V[oc + k]
                        P[o + k] = P[oc + k]
                        S[o + k] = S[oc + k]
        elif kd == 4 or kd == 5:
            meet = kd == 4
            oc = off[children[cstart[i]]]
            w = win[i]
            for k in range(L):
                bv, bp, bt = V[oc + k], P[oc + k], S[oc + k]
                for j in range(k + 1, k + w):
                    if not _keep(meet, bv, bt, bp, V[oc + j], S[oc + j], P[oc + j], skip):
                        bv, bp, bt = V[oc + j], P[oc + j], S[oc + j]
                V[o + k] = bv
                P[o + k] = bp
                S[o + k] = bt
        elif kd == 8 or kd == 9:
            _past_window(kd == 9, i, arg, win, start, length, off, cstart, children, V, P, S, skip)
        elif kd == 10 or kd == 11:
            _since(kd == 10, i, arg, win, start, length, off, cstart, children, V, P, S, skip)
        else:  # until (6) / release (7), literally: outer_d inner(q[k+d], inner p[k, k+d))
            until = kd == 6
            op_ = off[children[cstart[i]]]
            oq = off[children[cstart[i] + 1]]
            a, bnd = arg[i], win[i]
            for k in range(L):
                have_best = False
                have_run = False
                bv, bp, bt = 0.0, -1, -1
                rv, rp, rt = 0.0, -1, -1
                for d in range(bnd + 1):
                    if d >= a:
                        cv, cp, ct = V[oq + k + d], P[oq + k + d], S[oq + k + d]
                        if have_run and not _keep(until, cv, ct, cp, rv, rt, rp, skip):
                            cv, cp, ct = rv, rp, rt
                        if not have_best or not _keep(not until, bv, bt, bp, cv, ct, cp, skip):
                            bv, bp, bt = cv, cp, ct
                            have_best = True
                    if d < bnd:
                        pv, pp, pt = V[op_ + k + d], P[op_ + k + d], S[op_ + k + d]
                        if not have_run or not _keep(until, rv, rt, rp, pv, pt, pp, skip):
                            rv, rp, rt = pv, pp, pt
                            have_run = True
                V[o + k] = bv
                P[o + k] = bp
                S[o + k] = bt


@njit(cache=True)
def _past_window(meet, i, arg, win, start, length, off, cstart, children, V, P, S, skip):
    """once (join) / historically (meet) over the steps [t-b, t-a] that exist; none: the identity."""
    c = children[cstart[i]]
    oc, c0 = off[c], start[c]
    o, k0, a, b = off[i], start[i], arg[i], win[i]
    for k in range(length[i]):
        t = k0 + k
        bv, bp, bt = (np.inf if meet else -np.inf), -1, t
        have = False
        for tt in range(max(0, t - b), t - a + 1):
            j = oc + tt - c0
            if not have or not _keep(meet, bv, bt, bp, V[j], S[j], P[j], skip):
                bv, bp, bt = V[j], P[j], S[j]
                have = True
        V[o + k] = bv
        P[o + k] = bp
        S[o + k] = bt


@njit(cache=True)
def _since(since, i, arg, win, start, length, off, cstart, children, V, P, S, skip):
    """since / trigger, literally: outer_{d in [a, b], t-d >= 0} inner(q[t-d], inner p(t-d, t])."""
    cp, cq = children[cstart[i]], children[cstart[i] + 1]
    op_, p0, oq, q0 = off[cp], start[cp], off[cq], start[cq]
    o, k0, a, b = off[i], start[i], arg[i], win[i]
    for k in range(length[i]):
        t = k0 + k
        have_best = False
        have_run = False
        bv, bp, bt = (-np.inf if since else np.inf), -1, t
        rv, rp, rt = 0.0, -1, -1
        for d in range(min(b, t) + 1):
            tt = t - d
            if d >= a:
                j = oq + tt - q0
                cv, cp_, ct = V[j], P[j], S[j]
                if have_run and not _keep(since, cv, ct, cp_, rv, rt, rp, skip):
                    cv, cp_, ct = rv, rp, rt
                if not have_best or not _keep(not since, bv, bt, bp, cv, ct, cp_, skip):
                    bv, bp, bt = cv, cp_, ct
                    have_best = True
            if d < b:
                j = op_ + tt - p0
                if not have_run or not _keep(since, rv, rt, rp, V[j], S[j], P[j], skip):
                    rv, rp, rt = V[j], P[j], S[j]
                    have_run = True
        V[o + k] = bv
        P[o + k] = bp
        S[o + k] = bt


@njit(cache=True, inline="always", error_model="numpy")
def _mod(a, b):
    """Floored modulo (the sign of b), as torch.remainder (numba's float % is Python's)."""
    if b == 0.0:
        return np.nan
    return a % b


@njit(cache=True, error_model="numpy")  # IEEE results (inf, nan), never a Python exception
def pred_matrix(XT, code, consts, pstart, plo, phi, stack, PM):
    """PM[p, k] = predicate p at the steps k in [plo[p], phi[p]) of one trace XT [n, T].  Each program runs over
    whole signal vectors (one dispatch per operation, not per step), with the torch evaluation's
    IEEE operations in its order; a binary operation's right operand is the stack top (source 0),
    a signal (1) or a constant (2)."""
    for p in range(pstart.shape[0] - 1):
        k0, k1 = plo[p], phi[p]
        sp = 0
        for pc in range(pstart[p], pstart[p + 1]):
            op, src, a = code[pc, 0], code[pc, 1], code[pc, 2]
            if op == 0:
                for k in range(k0, k1):
                    stack[sp, k] = XT[a, k]
                sp += 1
            elif op == 1:
                c = consts[a]
                for k in range(k0, k1):
                    stack[sp, k] = c
                sp += 1
            elif op == 2:
                for k in range(k0, k1):
                    stack[sp - 1, k] = -stack[sp - 1, k]
            elif op == 7:
                for k in range(k0, k1):
                    stack[sp - 1, k] = stack[sp - 1, k] * stack[sp - 1, k]
            elif op <= 10 or op >= 40:
                if src == 0:
                    sp -= 1
                    Y = stack[sp]
                elif src == 1:
                    Y = XT[a]
                else:
                    Y = stack[sp]  # a free row: filled with the constant
                    c = consts[a]
                    for k in range(k0, k1):
                        Y[k] = c
                R = stack[sp - 1]
                # one tight loop per operation (the branch is outside the loop, so it vectorises)
                if op == 3:
                    for k in range(k0, k1):
                        R[k] = R[k] + Y[k]
                elif op == 4:
                    for k in range(k0, k1):
                        R[k] = R[k] - Y[k]
                elif op == 5:
                    for k in range(k0, k1):
                        R[k] = R[k] * Y[k]
                elif op == 6:
                    for k in range(k0, k1):
                        R[k] = R[k] / Y[k]
                elif op == 8:
                    for k in range(k0, k1):
                        R[k] = R[k] ** Y[k]
                elif op == 9:
                    for k in range(k0, k1):
                        R[k] = R[k] if R[k] <= Y[k] else Y[k]
                elif op == 10:
                    for k in range(k0, k1):
                        R[k] = R[k] if R[k] >= Y[k] else Y[k]
                elif op == 40:
                    for k in range(k0, k1):
                        R[k] = math.atan2(R[k], Y[k])
                else:
                    for k in range(k0, k1):
                        R[k] = _mod(R[k], Y[k])
            else:
                for k in range(k0, k1):
                    x = stack[sp - 1, k]
                    if op == 11:
                        r = abs(x)
                    elif op == 12:
                        r = math.sqrt(x) if x >= 0.0 else np.nan
                    elif op == 13:
                        r = math.exp(x)
                    elif op == 14:
                        r = math.log(x) if x > 0.0 else (-np.inf if x == 0.0 else np.nan)
                    elif op == 15:
                        r = math.sin(x)
                    elif op == 16:
                        r = math.cos(x)
                    elif op == 17:
                        r = math.tan(x)
                    elif op == 18:
                        r = math.tanh(x)
                    elif op == 19:
                        r = math.floor(x)
                    elif op == 20:
                        r = math.ceil(x)
                    elif op == 21:
                        r = np.sign(x)
                    else:
                        r = math.pi - _mod(math.pi - x, 2.0 * math.pi)
                    stack[sp - 1, k] = r
        for k in range(k0, k1):
            PM[p, k] = stack[0, k]


@njit(cache=True)
def _run(X, b, table, prog, out_v, out_p, out_t, PM, stack, V, P, S, skip):
    kind, arg, win, start, length, off, cstart, ccount, children = table
    code, consts, pstart, plo, phi = prog
    XT = stack[stack.shape[0] - X.shape[2]:]  # the trace, signal-major (contiguous rows)
    for k in range(X.shape[1]):
        for j in range(X.shape[2]):
            XT[j, k] = X[b, k, j]
    pred_matrix(XT, code, consts, pstart, plo, phi, stack, PM)
    evaluate_one(PM, kind, arg, win, start, length, off, cstart, ccount, children, V, P, S, skip)
    root = kind.shape[0] - 1
    out_v[b] = V[off[root]]
    out_p[b] = P[off[root]]
    out_t[b] = S[off[root]]


@njit(cache=True)
def critical_batch(X, table, prog, n_pred, depth, total, out_v, out_p, out_t, skip=False):
    """(value, predicate id, time) of the robustness at time 0 of every trace in X [B, T, n]."""
    PM = np.empty((max(n_pred, 1), X.shape[1]))
    stack = np.empty((depth + 1 + X.shape[2], X.shape[1]))
    V = np.empty(total)
    P = np.empty(total, np.int64)
    S = np.empty(total, np.int64)
    for b in range(X.shape[0]):
        _run(X, b, table, prog, out_v, out_p, out_t, PM, stack, V, P, S, skip)


@njit(cache=True, parallel=True)
def critical_batch_parallel(X, table, prog, n_pred, depth, total, out_v, out_p, out_t, skip=False):
    for b in prange(X.shape[0]):
        PM = np.empty((max(n_pred, 1), X.shape[1]))
        stack = np.empty((depth + 1 + X.shape[2], X.shape[1]))
        V = np.empty(total)
        P = np.empty(total, np.int64)
        S = np.empty(total, np.int64)
        _run(X, b, table, prog, out_v, out_p, out_t, PM, stack, V, P, S, skip)
