"""Learning curves: min exact robustness per iteration, coloured by the update chosen."""

from __future__ import annotations

from pathlib import Path

from .figure import _plt, save_figure

_COLORS = {"waypoint": "tab:purple", "critical": "tab:green", "smooth": "tab:orange",
           "backoff": "tab:olive"}


def plot_learning_curve(path: str | Path, robustness: list[float], objectives: list[str] | None = None,
                        title: str = "learning curve", iterations: list[int] | None = None) -> None:
    """Min exact robustness over the training states per iteration, coloured by update kind."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    its = list(iterations) if iterations is not None else list(range(len(robustness)))
    ax.plot(its, robustness, color="tab:blue", lw=1.0)
    if objectives:
        drawn = False
        for kind, c in _COLORS.items():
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
