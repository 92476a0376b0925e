"""PNG plots (kept as the stable entry point; the drawing lives in `stlsynth.plots`).

`regions` reads axis-aligned boxes off a spec: a conjunction bounding both plotted signals by
constants is a box (green where the spec wants it, red under a negation); a disjunction of the
outward faces of a box (`x <= a or x >= b or y <= c or y >= d`) is the complement of a box, i.e.
an obstacle.  The plane plot draws more than boxes (plots/plane.py).
"""

from __future__ import annotations

from .plots import (  # noqa: F401 (re-exported)
    _plt,
    draw_signals,
    draw_simulation,
    draw_trajectories,
    plot_learning_curve,
    plot_signals,
    plot_simulation,
    plot_trajectories,
    save_figure,
    task_title,
    write_report_plots,
)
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

