"""Signals over time: one panel per signal the spec's predicates compare, every trajectory drawn
against step k, each threshold a line, its satisfying side shaded over the steps where it
matters (also marked as bars on the time axis), and the worst trajectory's critical predicate
and step highlighted.  Works for every spec: nothing here needs a plane.

Artists carry gids for tests (and for anyone post-processing an SVG): `threshold`, `satisfying`,
`window`, `critical`, `critical-step`, `trajectory`, `worst`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..spec import ast as A
from .figure import data_out_of_layout, new_figure, save_figure, set_suptitle
from .views import AVOID, PredView, predicate_views, show_pred, signal_label

MAX_PANELS = 8   # more signals than this: the rest are named in a note
MAX_LINES = 40   # trajectories drawn per panel (the worst always among them)
MAX_POINTS = 1000  # per line; longer runs are drawn at a stride
STRIP = 0.12     # depth of the satisfying-side shading, a fraction of the panel's height
ROLE_COLOR = {"reach": "tab:green", "avoid": "tab:red"}
LEGEND_ROWS = 10  # legend entries per column beside one panel


@dataclass
class Panel:
    signal: A.Expr
    label: str
    views: list[PredView] = field(default_factory=list)
    values: np.ndarray | None = None  # [B, T]


@dataclass
class SignalPlot:
    """Everything the panels draw, computed once (so a combined figure can place the axes)."""

    panels: list[Panel]
    hidden: list[str]
    steps: int
    robustness: np.ndarray | None
    worst: int | None = None
    critical: tuple[int, int] | None = None  # (predicate id, step) of the worst trajectory
    critical_text: str = ""
    lines: list[int] = field(default_factory=list)



def _critical(cs, states: np.ndarray, names: list[str]):
    """(robustness, pred, time) per trajectory from the critical algebra, or None if it cannot run."""
    import torch

    from ..errors import StlsynthError
    from ..semantics import critical
    try:
        with torch.no_grad():
            c = critical(cs, torch.as_tensor(np.asarray(states, dtype=np.float64)), names)
    except (StlsynthError, ValueError, RuntimeError):
        return None
    return c.value.numpy(), c.pred.numpy(), c.time.numpy()


def _evaluate(e: A.Expr, states: np.ndarray, names: list[str]) -> np.ndarray:
    """The signal `e` on every trajectory and step, [B, T] (the semantics' torch evaluator)."""
    import torch

    from ..spec.expr import evaluate, torch_backend, variables
    t = torch.as_tensor(np.asarray(states, dtype=np.float64))
    env = {v: t[:, :, names.index(v)] for v in variables(e)}
    with torch.no_grad():
        v = torch.as_tensor(evaluate(e, env, torch_backend()), dtype=torch.float64)
    return v.expand(t.shape[:2]).numpy()


def _choose_lines(n: int, worst: int | None) -> list[int]:
    if n <= MAX_LINES:
        return list(range(n))
    pick = set(np.linspace(0, n - 1, MAX_LINES - 1).round().astype(int).tolist())
    if worst is not None:
        pick.add(worst)
    return sorted(pick)


def prepare(states, state_names: list[str], spec, robustness=None, critical=None) -> SignalPlot:
    """Panels and data for `states` [B, T, n]; `critical` = (value, pred, time) arrays if known."""
    from ..semantics import compile_spec
    states = np.asarray(states)
    names = list(state_names)
    cs = compile_spec(spec)
    if critical is None:
        critical = _critical(cs, states, names)
    elif not isinstance(critical, tuple):  # a CriticalResult
        critical = (np.asarray(critical.value), np.asarray(critical.pred), np.asarray(critical.time))
    rob = None if robustness is None else np.asarray(robustness, dtype=float).reshape(-1)
    if rob is None and critical is not None:
        rob = np.asarray(critical[0], dtype=float)
    panels: dict[A.Expr, Panel] = {}
    for v in predicate_views(cs, spec):
        if v.signal not in panels:
            panels[v.signal] = Panel(v.signal, signal_label(v.signal, spec))
        panels[v.signal].views.append(v)
    order = list(panels.values())
    sp = SignalPlot([], [], states.shape[1], rob)
    if rob is not None and len(rob):
        sp.worst = int(np.nanargmin(np.where(np.isnan(rob), -np.inf, rob)))
    if critical is not None and sp.worst is not None and int(critical[1][sp.worst]) >= 0:
        pid = int(critical[1][sp.worst])
        sp.critical = (pid, int(critical[2][sp.worst]))
        sp.critical_text = show_pred(cs.predicates[pid])
        hit = next((p for p in order if any(v.pid == pid for v in p.views)), None)
        if hit is not None and hit in order[MAX_PANELS:]:  # the critical signal is always shown
            order.remove(hit)
            order.insert(MAX_PANELS - 1, hit)
    sp.panels, sp.hidden = order[:MAX_PANELS], [p.label for p in order[MAX_PANELS:]]
    for p in sp.panels:
        p.values = _evaluate(p.signal, states, names)
    sp.lines = _choose_lines(states.shape[0], sp.worst)
    return sp


def _threshold_label(v: PredView) -> str:
    if v.name is None:
        return v.text
    return f"{v.text} ({'not ' if v.role == AVOID else ''}{v.name})"


def _draw_panel(ax, p: Panel, sp: SignalPlot, stride: int, legend: bool) -> None:
    from matplotlib.patches import Rectangle
    T = sp.steps
    k = np.arange(T)[::stride]
    data = [p.values[b, ::stride] for b in sp.lines]
    for b, row in zip(sp.lines, data):
        bad = sp.robustness is not None and not float(sp.robustness[b]) > 0
        is_worst = b == sp.worst
        ax.plot(k, row, lw=1.8 if is_worst else 0.9, alpha=1.0 if is_worst else 0.7,
                color=("tab:orange" if bad else "tab:blue") if not is_worst else ("darkred" if bad else "navy"),
                zorder=3 if is_worst else 2, gid="worst" if is_worst else "trajectory",
                label=f"worst run #{b}" if is_worst else None)
    finite = np.concatenate([r[np.isfinite(r)] for r in data] + [np.array([v.threshold for v in p.views])])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (-1.0, 1.0)
    pad = 0.08 * (hi - lo) if hi > lo else max(1.0, abs(hi)) * 0.1
    lo, hi = lo - pad, hi + pad
    seen_windows: list[tuple[int, int]] = []
    for v in p.views:
        color = ROLE_COLOR[v.role]
        ax.axhline(v.threshold, color=color, lw=1.0, ls="--", gid="threshold",
                   label=_threshold_label(v) + ("" if v.window is not None else " (not read)"))
        w = None if v.window is None else (max(0, v.window[0]), min(T - 1, v.window[1]))
        if w is None or w[0] > w[1]:
            continue
        # a strip on the satisfying side: full shading of several thresholds would cover the panel
        depth = STRIP * (hi - lo) * (1 if v.above else -1)
        ax.add_patch(Rectangle((w[0] - 0.5, v.threshold), w[1] - w[0] + 1, depth,
                               color="tab:green", alpha=0.22, lw=0, gid="satisfying"))
        if w not in seen_windows:
            seen_windows.append(w)
    for j, (a, b) in enumerate(seen_windows):
        ax.add_patch(Rectangle((a - 0.5, 0.01 + 0.03 * j), b - a + 1, 0.022, color="dimgray", alpha=0.6,
                               transform=ax.get_xaxis_transform(), gid="window", clip_on=False,
                               label=f"window [{a}, {b}]"))
    if sp.critical is not None:
        pid, t = sp.critical
        ax.axvline(t, color="black", lw=0.8, ls=":", gid="critical-step")
        if any(v.pid == pid for v in p.views) and 0 <= t < T:
            y = float(p.values[sp.worst, t])
            ax.plot([t], [y], marker="*", ms=13, color="gold", mec="black", zorder=5, ls="none",
                    gid="critical", label=f"critical: {sp.critical_text} at k = {t}")
    data_out_of_layout(ax)
    ax.set_ylim(lo, hi)
    ax.set_xlim(-0.5, T - 0.5)
    ax.set_ylabel(p.label, parse_math=False)
    if legend:
        handles, labels = ax.get_legend_handles_labels()
        uniq = dict(zip(labels, handles))
        # a panel is ~1.9 in tall, room for ~LEGEND_ROWS entries at fontsize 7: more go in
        # columns, so one panel's legend never runs over the next panel's
        ncol = max(1, -(-len(uniq) // LEGEND_ROWS))
        ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5),
                  ncol=ncol, columnspacing=1.0)


def draw_panels(axes, sp: SignalPlot) -> None:
    """Draw `sp` into one axes per panel (stacked, sharing the time axis)."""
    stride = max(1, -(-sp.steps // MAX_POINTS))
    for ax, p in zip(axes, sp.panels):
        _draw_panel(ax, p, sp, stride, legend=True)
    if axes:
        axes[-1].set_xlabel("step k")
        if sp.hidden:
            axes[-1].text(0.0, -0.35, f"{len(sp.hidden)} more signals not shown: "
                          + ", ".join(sp.hidden[:6]) + (" ..." if len(sp.hidden) > 6 else ""),
                          transform=axes[-1].transAxes, fontsize=7, parse_math=False)


def signals_caption(sp: SignalPlot, n: int) -> str:
    noun = "trajectory" if n == 1 else "trajectories"
    drawn = f"{len(sp.lines)} of {n} {noun}" if len(sp.lines) < n else f"{n} {noun}"
    return (f"{drawn} (orange = violates; dashed: thresholds, shaded on the satisfying side; "
            f"bars: steps where a predicate matters; * critical)")


def draw_signals(states, state_names: list[str], spec, title: str = "", robustness=None,
                 critical=None):
    """The figure (not saved): tests read its artists."""
    sp = prepare(states, state_names, spec, robustness, critical)
    n = max(1, len(sp.panels))
    fig = new_figure(9.0, 1.0 + 1.9 * n)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0].tolist()
    if sp.panels:
        draw_panels(axes, sp)
    else:
        axes[0].text(0.5, 0.5, "the spec compares no signal", ha="center", transform=axes[0].transAxes)
    set_suptitle(fig, (title + "\n" if title else "") + signals_caption(sp, np.asarray(states).shape[0]))
    return fig


def plot_signals(path: str | Path, states, state_names: list[str], spec, title: str = "",
                 robustness=None, critical=None) -> None:
    """Write the signals-over-time plot of `states` [B, T, n] for `spec` (a Spec or a formula)."""
    save_figure(draw_signals(states, state_names, spec, title, robustness, critical), path)
