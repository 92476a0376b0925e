"""Matplotlib setup (headless) and the one way plots reach the disk: atomically."""

from __future__ import annotations

import os
from pathlib import Path


def _plt():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def new_figure(width: float, height: float):
    """A figure laid out by matplotlib's constrained layout (legends outside axes fit)."""
    return _plt().figure(figsize=(width, height), layout="constrained")


def set_suptitle(fig, text: str, fontsize: float = 10) -> None:
    """A figure title wrapped to the figure's width: constrained layout does not shrink or wrap a
    suptitle, so an unwrapped long caption is cut at both edges of the image."""
    import textwrap
    width_pt = fig.get_figwidth() * 72.0
    # an average glyph of DejaVu Sans is about 0.55 em wide; keep a margin for wide glyphs
    chars = max(20, int(width_pt / (0.6 * fontsize)))
    lines = [w for line in text.split("\n") for w in (textwrap.wrap(line, chars) or [""])]
    fig.suptitle("\n".join(lines), fontsize=fontsize, parse_math=False)


def save_figure(fig, path: str | Path) -> None:
    """Write `fig` atomically, in the format the file name asks for (PNG without a suffix)."""
    from ..atomic import atomic_write
    from ..errors import StlsynthError
    plt = _plt()
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    try:
        if fmt not in fig.canvas.get_supported_filetypes():
            raise StlsynthError(f"cannot write a plot as `.{fmt}` (use .png, .svg or .pdf)", file=str(path))
        if fig.get_layout_engine() is None:
            fig.tight_layout()
        atomic_write(path, lambda p: fig.savefig(p, dpi=110, format=fmt))
    finally:
        plt.close(fig)


def data_out_of_layout(ax) -> None:
    """Keep the data artists (clipped to the axes anyway) out of the layout's bounding boxes:
    measuring every long line and contour path made a plot's layout pass cost as much as drawing it."""
    for a in [*ax.lines, *ax.patches, *ax.collections, *ax.texts]:
        a.set_in_layout(False)
