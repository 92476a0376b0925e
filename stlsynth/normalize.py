"""Controller input normalisation: the fixed affine map x = (s - c) / d on the state inputs.

Robustness, states and actions come in the user's units (a Dubins arena of 100, a quad at
0.1); with N(0, 0.5^2) first-layer weights, inputs of size 50 saturate every tanh unit before
training starts.  The map is applied before the first layer by every evaluator of the network
(torch, the compiled kernels, the exports) and is not trained: folding it into the first layer
would change how Adam scales that layer's updates.

`[controller] normalize = "auto"` derives (c_i, d_i) for each state i from the task:

    T_i  = the thresholds of the spec's predicates that bound state i alone: a predicate whose
           robustness is affine in the one signal s_i, a s_i + b (a != 0; `px >= 6`,
           `px in [2, 4]`, `2*px - 1 <= 3`), has the threshold -b / a; predicates that read
           several signals or are not affine (`x - xf >= 1`, `cos(theta) <= -0.9`) are ignored
    [l_i, h_i] = the hull of the initial box's range of s_i and T_i
    c_i  = (l_i + h_i) / 2
    d_i  = (h_i - l_i) / 2           if T_i is not empty and (h_i - l_i) / 2 >= FLOOR * max(1, |c_i|)
           1                         if T_i is not empty but the hull is (nearly) a point
           max((h_i - l_i) / 2, 1)   if T_i is empty: the initial box alone does not say how far
                                     the state moves, so it never amplifies, only shrinks a box wider than 2

so the spec's workspace maps to about [-1, 1].  `input_center` / `input_scale` give c_i / d_i
of named states explicitly, in either mode (the rest: auto's values, or 0 and 1 with "none").
The resolved (c, d) are stored in the checkpoint, so simulate, verify and export never
recompute them.
"""

from __future__ import annotations

import math

from .spec import ast as A
from .spec.rewrite import predicates

FLOOR = 1e-3  # a workspace narrower than this, relative to where it is, is no extent

Affine = tuple[dict[str, float], float]  # coefficients per signal, constant


def affine(e: A.Expr) -> Affine | None:
    """`e` as sum_j a_j s_j + b, or None where it is not affine in the signals."""
    if isinstance(e, A.Num):
        return {}, e.value
    if isinstance(e, A.Var):
        return {e.name: 1.0}, 0.0
    if isinstance(e, A.Neg):
        a = affine(e.arg)
        return None if a is None else ({k: -v for k, v in a[0].items()}, -a[1])
    if not isinstance(e, A.BinOp):
        return None
    left, right = affine(e.left), affine(e.right)
    if left is None or right is None:
        return None
    (la, lb), (ra, rb) = left, right
    if e.op in "+-":
        sign = 1.0 if e.op == "+" else -1.0
        coef = dict(la)
        for k, v in ra.items():
            coef[k] = coef.get(k, 0.0) + sign * v
        return coef, lb + sign * rb
    if e.op == "*" and (not la or not ra):
        const, (coef, b) = (lb, right) if not la else (rb, left)
        return {k: const * v for k, v in coef.items()}, const * b
    if e.op == "/" and not ra and rb != 0.0:
        return {k: v / rb for k, v in la.items()}, lb / rb
    return None


def thresholds(formula: A.Formula, states: list[str]) -> dict[str, list[float]]:
    """Per state, the thresholds of the predicates that bound it alone (see the module docstring)."""
    out: dict[str, list[float]] = {s: [] for s in states}
    for p in predicates(formula):
        lhs, rhs = affine(p.lhs), affine(p.rhs)
        if lhs is None or rhs is None:
            continue
        coef = dict(lhs[0])
        for k, v in rhs[0].items():
            coef[k] = coef.get(k, 0.0) - v
        live = {k: v for k, v in coef.items() if v != 0.0}
        if len(live) != 1:
            continue
        (name, a), = live.items()
        t = (rhs[1] - lhs[1]) / a
        if name in out and math.isfinite(t):
            out[name].append(t)
    return out


def auto(low: list[float], high: list[float], bounds: list[list[float]]) -> tuple[list[float], list[float]]:
    """(center, scale) per state from its initial range [low, high] and its thresholds."""
    center, scale = [], []
    for lo, hi, ts in zip(low, high, bounds, strict=True):
        lo, hi = min([lo, *ts]), max([hi, *ts])
        c, r = (lo + hi) / 2, (hi - lo) / 2
        if not ts:
            d = max(r, 1.0)
        else:
            d = r if r >= FLOOR * max(1.0, abs(c)) else 1.0
        center.append(c)
        scale.append(d)
    return center, scale


def resolve(task) -> tuple[list[float], list[float]] | None:
    """The task's input map (center, scale) per state, or None: raw state inputs."""
    cfg = task.config.controller
    if cfg.kind != "mlp" or (cfg.normalize == "none" and not cfg.input_center and not cfg.input_scale):
        return None
    states = task.states
    if cfg.normalize == "auto":
        low, high = (t.tolist() for t in task.initial_box())
        bounds = thresholds(task.spec.formula, states)
        center, scale = auto(low, high, [bounds[s] for s in states])
    else:
        center, scale = [0.0] * len(states), [1.0] * len(states)
    center = [float(cfg.input_center.get(s, c)) for s, c in zip(states, center, strict=True)]
    scale = [float(cfg.input_scale.get(s, d)) for s, d in zip(states, scale, strict=True)]
    return center, scale


def describe(states: list[str], center: list[float] | None, scale: list[float] | None) -> dict | None:
    """The input map for reports: {state: {"center": c, "scale": d}} (None: raw inputs)."""
    if center is None or scale is None:
        return None
    return {s: {"center": c, "scale": d} for s, c, d in zip(states, center, scale, strict=True)}
