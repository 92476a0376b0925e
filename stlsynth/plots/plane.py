"""Trajectories in the task's `[plot]` (x, y) plane, with the spec's regions drawn.

A region is any boolean sub-formula over the plotted states (boxes, half-planes, discs and
ellipses, `abs` bands, their and/or/not): it is filled where it holds, a filled contour of its
robustness on a grid, with the states other than x and y held at one value (the initial set's
centre, or the trajectories' mean start; the legend says which).  Avoided regions are red,
reached ones green (polarity: views.py); a region whose set is the outside of something (it
holds on the whole border of the view) is drawn as that something with the opposite role, so
`always dist >= r` shows a red disc.

Artists carry gids: `region:<label>`, `trajectory`, `start`, `end`.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from ..spec import ast as A
from .figure import data_out_of_layout, new_figure, save_figure
from .views import AVOID, REACH, Region, bare_constants, plane_regions

GRID = 160
# orange is taken: it marks violating trajectories
SHADES = {REACH: ["tab:green", "olivedrab", "tab:cyan", "darkgreen"],
          AVOID: ["tab:red", "tab:pink", "firebrick", "tab:purple"]}
DEFAULT_LABEL = {REACH: "goal", AVOID: "obstacle"}


def _value(f: A.Formula, env: dict, backend):
    """Robustness of a boolean formula on grid tensors (min/max, negation flips the sign)."""
    import torch

    from ..spec.expr import evaluate
    if isinstance(f, A.Pred):
        lhs, rhs = evaluate(f.lhs, env, backend), evaluate(f.rhs, env, backend)
        v = lhs - rhs if f.op in (">=", ">") else rhs - lhs
        return torch.as_tensor(v, dtype=torch.float64).expand(next(iter(env.values())).shape)
    if isinstance(f, A.Not):
        return -_value(f.arg, env, backend)
    if isinstance(f, A.Implies):
        return torch.maximum(-_value(f.left, env, backend), _value(f.right, env, backend))
    vals = [_value(a, env, backend) for a in f.args]
    out = vals[0]
    for v in vals[1:]:
        out = torch.minimum(out, v) if isinstance(f, A.And) else torch.maximum(out, v)
    return out


def _view(states: np.ndarray, ix: int, iy: int, regions: list[Region], x: str, y: str):
    """(x0, x1, y0, y1): the trajectories, extended to the regions' constant bounds nearby."""
    out = []
    for i, var in ((ix, x), (iy, y)):
        col = states[:, :, i][np.isfinite(states[:, :, i])]
        lo, hi = (float(col.min()), float(col.max())) if col.size else (0.0, 1.0)
        span = max(hi - lo, 1.0)
        mid = 0.5 * (lo + hi)
        for r in regions:
            for c in bare_constants(r.node, var):
                if abs(c - mid) <= 50 * span:  # not a far-off sanity bound
                    lo, hi = min(lo, c), max(hi, c)
        pad = 0.08 * (hi - lo) if hi > lo else 0.5
        out += [lo - pad, hi + pad]
    return tuple(out)


def _set(r: Region, env: dict, backend) -> np.ndarray:
    import torch
    with torch.no_grad():
        V = _value(r.node, env, backend).numpy()
    return np.nan_to_num(V, nan=-1.0, posinf=1e30, neginf=-1e30)


def _reach_regions(view, regions: list[Region], x: str, y: str, fixed: dict[str, float]):
    """Extend the view to the nearest point of each region it misses (searched in a view 10x
    as large, at least 5 units each way): `cos(theta) <= -0.9` is not near a pendulum hanging
    at theta = 0."""
    from ..spec.expr import torch_backend
    x0, x1, y0, y1 = view
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hx, hy = max(5 * (x1 - x0), 5.0), max(5 * (y1 - y0), 5.0)
    X, Y, env = _grid_env((cx - hx, cx + hx, cy - hy, cy + hy), x, y, fixed)
    inside = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
    d = ((X - cx) / (x1 - x0)) ** 2 + ((Y - cy) / (y1 - y0)) ** 2
    backend = torch_backend()
    found = []
    for r in regions:
        S = _set(r, env, backend) >= 0
        if S.any() and not (S & inside).any():
            j = np.unravel_index(np.argmin(np.where(S, d, np.inf)), d.shape)
            found.append((float(X[j]), float(Y[j])))
    for px, py in found:
        x0, x1, y0, y1 = min(x0, px), max(x1, px), min(y0, py), max(y1, py)
    pad_x, pad_y = 0.12 * (x1 - x0), 0.12 * (y1 - y0)
    return (x0, x1, y0, y1) if (x0, x1, y0, y1) == view else (x0 - pad_x, x1 + pad_x, y0 - pad_y, y1 + pad_y)


def _grid_env(view, x: str, y: str, fixed: dict[str, float]):
    import torch
    x0, x1, y0, y1 = view
    gx = torch.linspace(x0, x1, GRID, dtype=torch.float64)
    gy = torch.linspace(y0, y1, GRID, dtype=torch.float64)
    Y, X = torch.meshgrid(gy, gx, indexing="ij")
    env = {x: X, y: Y}
    for k, v in fixed.items():
        env.setdefault(k, torch.full_like(X, float(v)))
    return X.numpy(), Y.numpy(), env


def _border(S: np.ndarray) -> np.ndarray:
    return np.concatenate([S[0], S[-1], S[:, 0], S[:, -1]])


def draw_regions(ax, regions: list[Region], view, x: str, y: str, fixed: dict[str, float]) -> list:
    """Fill each region on a grid over `view`; returns (label, role, legend patch) per region drawn."""
    from matplotlib.patches import Patch

    from ..spec.expr import torch_backend
    X, Y, env = _grid_env(view, x, y, fixed)
    backend = torch_backend()
    drawn, used = [], {REACH: 0, AVOID: 0}
    for r in regions:
        V = _set(r, env, backend)
        S = V >= 0
        role, label = r.role, r.name
        if S.any() and _border(S).all():  # the outside of something: draw the something
            V, S = -V, ~S
            role = AVOID if role == REACH else REACH
            label = None if label is None else f"not {label}"
        if not S.any() or S.all():
            continue
        label = label or DEFAULT_LABEL[role]
        color = SHADES[role][used[role] % len(SHADES[role])]
        used[role] += 1
        cs = ax.contourf(X, Y, V, levels=[0.0, max(float(V.max()), 1e-12)], colors=[color], alpha=0.3)
        cs.set_gid(f"region:{label}")
        ax.contour(X, Y, V, levels=[0.0], colors=[color], linewidths=1.2)
        px, py = X[S], Y[S]
        j = int(np.argmin((px - px.mean()) ** 2 + (py - py.mean()) ** 2))  # a point inside, near its middle
        ax.text(px[j], py[j], label, ha="center", va="center", fontsize=9, color="black", zorder=4,
                parse_math=False, gid=f"region-label:{label}")
        drawn.append((label, role, Patch(color=color, alpha=0.3, label=label)))
    return drawn


HELD_SHOWN = 6  # states named in the legend's "regions with ..." note; more are counted


def _held_note(others: list[str], fixed: dict[str, float], what: str) -> str:
    """"regions with z = 1, ... (the initial set's centre)", wrapped, so that a task with many
    states (multi_dubins10: 19 others) does not get a legend wider than its figure."""
    items = [f"{s} = {fixed.get(s, 0.0):.3g}" for s in others]
    if len(items) > HELD_SHOWN:
        items = items[:HELD_SHOWN] + [f"and {len(others) - HELD_SHOWN} more"]
    return textwrap.fill("regions with " + ", ".join(items) + f" ({what})", width=44)


def draw_plane(ax, states, state_names: list[str], spec, x: str, y: str, robustness=None,
               centre: dict[str, float] | None = None) -> list:
    """Regions and trajectories [B, T, n] in ax; returns the regions drawn as (label, role)."""
    from matplotlib.lines import Line2D
    states = np.asarray(states)
    ix, iy = state_names.index(x), state_names.index(y)
    regions = plane_regions(spec, x, y, state_names)
    if centre is None:
        fixed, what = dict(zip(state_names, states[:, 0].mean(axis=0).tolist())), "the trajectories' mean start"
    else:
        fixed, what = dict(centre), "the initial set's centre"
    view = _reach_regions(_view(states, ix, iy, regions, x, y), regions, x, y, fixed)
    drawn = draw_regions(ax, regions, view, x, y, fixed)
    for b in range(states.shape[0]):
        tr = states[b]
        ok = robustness is None or float(robustness[b]) > 0
        c = "tab:blue" if ok else "tab:orange"
        ax.plot(tr[:, ix], tr[:, iy], color=c, lw=1.0, alpha=0.8, gid="trajectory")
        ax.plot(tr[0, ix], tr[0, iy], "o", color="black", ms=4, gid="start")
        ax.plot(tr[-1, ix], tr[-1, iy], "x", color=c, ms=6, gid="end")
    handles = [h for _, _, h in drawn]
    others = sorted({s for r in regions for s in r.others})
    if others and drawn:
        handles.append(Line2D([], [], ls="none", label=_held_note(others, fixed, what)))
    if handles:
        ax.legend(handles=handles, loc="best", fontsize=8)
    data_out_of_layout(ax)
    x0, x1, y0, y1 = view
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    if max(x1 - x0, y1 - y0) <= 3 * min(x1 - x0, y1 - y0):
        ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(x, parse_math=False)  # user text is never mathtext (`$\frac$` fails to draw)
    ax.set_ylabel(y, parse_math=False)
    return [(label, role) for label, role, _ in drawn]


def draw_trajectories(states, state_names: list[str], spec, x: str, y: str, title: str = "",
                      robustness=None, centre: dict[str, float] | None = None):
    """The plane figure (not saved): tests read its artists."""
    fig = new_figure(6.4, 5.6)
    ax = fig.subplots()
    draw_plane(ax, states, state_names, spec, x, y, robustness, centre)
    ax.set_title(title or "trajectories (o start, x end; orange = violates)", parse_math=False)
    return fig


def plot_trajectories(path: str | Path, states, state_names: list[str], formula, x: str, y: str,
                      title: str = "", robustness=None, centre: dict[str, float] | None = None) -> None:
    """Trajectories [B, T, n] in the (x, y) plane, spec regions drawn, start/end marked.

    `formula` may be the task's Spec (then regions carry their `let` names) or a bare formula.
    """
    save_figure(draw_trajectories(states, state_names, formula, x, y, title, robustness, centre), path)
