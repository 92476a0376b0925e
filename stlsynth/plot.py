"""PNG plots: trajectories with the spec's regions drawn, and learning curves.

Regions are read off the spec: a conjunction bounding both plotted signals by constants is a box
(green where the spec wants it, red under a negation); a disjunction of the outward faces of a
box (`x <= a or x >= b or y <= c or y >= d`) is the complement of a box, i.e. an obstacle.
"""

from __future__ import annotations

import os
from pathlib import Path

from .spec import ast as A
from .spec.rewrite import nnf


def _bound(p: A.Pred):
    """(var, 'lo'|'hi', value) for `var op const` or `const op var`."""
    if isinstance(p.lhs, A.Var) and isinstance(p.rhs, A.Num):
        var, c, ge = p.lhs.name, p.rhs.value, p.op in (">=", ">")
    elif isinstance(p.rhs, A.Var) and isinstance(p.lhs, A.Num):
        var, c, ge = p.rhs.name, p.lhs.value, p.op in ("<=", "<")
    else:
        return None
    return var, ("lo" if ge else "hi"), c


def _flatten(f, cls):
    if isinstance(f, cls):
        for a in f.args:
            yield from _flatten(a, cls)
    else:
        yield f


def _bounds(preds, x: str, y: str):
    """(x lo, x hi, y lo, y hi) if `preds` are exactly constant bounds on x and y, else None."""
    b = {}
    for p in preds:
        r = _bound(p) if isinstance(p, A.Pred) else None
        if r is None or r[0] not in (x, y):
            return None
        b[(r[0], r[1])] = r[2]
    keys = [(x, "lo"), (x, "hi"), (y, "lo"), (y, "hi")]
    return tuple(b[k] for k in keys) if set(keys) <= set(b) else None


def regions(formula: A.Formula, x: str, y: str) -> list[tuple[str, tuple[float, float, float, float]]]:
    """[(kind, (x0, x1, y0, y1))], kind 'goal' or 'obstacle', found in the positive normal form."""
    out = []

    def walk(f):
        if isinstance(f, (A.And, A.Or)):
            box = _bounds(list(_flatten(f, type(f))), x, y)
            if box is not None:
                if isinstance(f, A.And):  # inside a box
                    out.append(("goal", box))
                else:  # outside: faces x <= x0 or x >= x1 ... read as hi = x0, lo = x1
                    xlo, xhi, ylo, yhi = box
                    out.append(("obstacle", (xhi, xlo, yhi, ylo)))
                return
        for c in A.children(f):
            walk(c)

    walk(nnf(formula))
    return out


def _plt():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: str | Path) -> None:
    """Write `fig` atomically, in the format the file name asks for (PNG without a suffix)."""
    from .atomic import atomic_write
    from .errors import StlsynthError
    plt = _plt()
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    try:
        if fmt not in fig.canvas.get_supported_filetypes():
            raise StlsynthError(f"cannot write a plot as `.{fmt}` (use .png, .svg or .pdf)", file=str(path))
        fig.tight_layout()
        atomic_write(path, lambda p: fig.savefig(p, dpi=110, format=fmt))
    finally:
        plt.close(fig)


def plot_trajectories(path: str | Path, states, state_names: list[str], formula: A.Formula,
                      x: str, y: str, title: str = "", robustness=None) -> None:
    """Trajectories [B, T, n] in the (x, y) plane, spec regions drawn, start/end marked."""
    plt = _plt()
    from matplotlib.patches import Rectangle
    ix, iy = state_names.index(x), state_names.index(y)
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    for kind, (x0, x1, y0, y1) in regions(formula, x, y):
        color = "tab:green" if kind == "goal" else "tab:red"
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=color, alpha=0.3, lw=1.5,
                               label=kind))
    for b in range(states.shape[0]):
        tr = states[b]
        ok = robustness is not None and float(robustness[b]) > 0
        c = "tab:blue" if robustness is None or ok else "tab:orange"
        ax.plot(tr[:, ix], tr[:, iy], color=c, lw=1.0, alpha=0.8)
        ax.plot(tr[0, ix], tr[0, iy], "o", color="black", ms=4)
        ax.plot(tr[-1, ix], tr[-1, iy], "x", color=c, ms=6)
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    if uniq:
        ax.legend(uniq.values(), uniq.keys(), loc="best")
    ax.set_xlabel(x, parse_math=False)  # user text is never mathtext (`$\frac$` fails to draw)
    ax.set_ylabel(y, parse_math=False)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title or "trajectories (o start, x end; orange = violates)", parse_math=False)
    save_figure(fig, path)


def plot_learning_curve(path: str | Path, robustness: list[float], objectives: list[str] | None = None,
                        title: str = "learning curve", iterations: list[int] | None = None) -> None:
    """Min exact robustness over the training states per iteration, coloured by update kind."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    its = list(iterations) if iterations is not None else list(range(len(robustness)))
    ax.plot(its, robustness, color="tab:blue", lw=1.0)
    if objectives:
        colors = {"waypoint": "tab:purple", "critical": "tab:green", "smooth": "tab:orange",
                  "backoff": "tab:olive"}
        drawn = False
        for kind, c in colors.items():
            pts = [(i, r) for i, r, o in zip(its, robustness, objectives) if o == kind]
            if pts:
                ax.scatter(*zip(*pts), s=8, color=c, label=kind, zorder=3)
                drawn = True
        if drawn:
            ax.legend(loc="lower right")
    ax.axhline(0.0, color="gray", lw=0.8, ls="--")
    ax.set_xlabel("iteration")
    ax.set_ylabel("min exact robustness")
    ax.set_title(title, parse_math=False)
    save_figure(fig, path)
