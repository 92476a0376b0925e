"""Self-contained controller checkpoints: `controller.pt`.

A checkpoint holds only tensors and plain data (str, int, float, bool, list, dict), so it loads
with `torch.load(weights_only=True)` -- loading never executes pickled code.  It carries the
task, model and spec *texts* (a checkpoint still simulates and verifies after the files change
or move), the controller architecture and weights, and the training state for `--resume`.
Writes are atomic: a temporary file in the same folder, then a rename.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

from .. import __version__
from ..atomic import atomic_write
from ..errors import StlsynthError

FORMAT = "stlsynth-controller"
VERSION = 1
REQUIRED = ("format", "version", "controller", "theta", "task", "model", "spec", "params")


def save_checkpoint(path: str | Path, payload: dict) -> None:
    path = Path(path)
    data = {"format": FORMAT, "version": VERSION, "stlsynth_version": __version__,
            "torch_version": str(torch.__version__), **payload}

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            torch.save(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
    atomic_write(path, write)


def load_checkpoint(path: str | Path) -> dict:
    """The checkpoint's contents, or a clear error for anything that is not a valid checkpoint."""
    path = Path(path)
    if not path.exists():
        raise StlsynthError("no such file", file=str(path))
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        import re
        m = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(exc))
        what = f"it references `{m.group(1)}`" if m else "it holds objects other than tensors and plain data"
        raise StlsynthError(f"refusing to load: {what}, and loading it could run arbitrary code "
                            f"(not a stlsynth checkpoint, or a tampered one)", file=str(path)) from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile, KeyError, TypeError) as exc:
        raise StlsynthError(f"not a stlsynth checkpoint (cannot be read: {type(exc).__name__})",
                            file=str(path)) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise StlsynthError("not a stlsynth controller checkpoint", file=str(path))
    version = data.get("version")
    if not isinstance(version, int) or version > VERSION or version < 1:
        raise StlsynthError(f"checkpoint format version {version!r} is not supported by this stlsynth "
                            f"({__version__} reads version {VERSION}); upgrade stlsynth", file=str(path))
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise StlsynthError(f"damaged checkpoint: missing `{missing[0]}`", file=str(path))
    theta = data["theta"]
    if not isinstance(theta, torch.Tensor) or theta.ndim != 1:
        raise StlsynthError("damaged checkpoint: `theta` is not a parameter vector", file=str(path))
    ctrl = data["controller"]
    if not isinstance(ctrl, dict) or ctrl.get("kind") not in ("mlp", "open_loop"):
        raise StlsynthError("damaged checkpoint: unknown controller", file=str(path))
    for key in ("task", "model", "spec"):
        item = data[key]
        if not isinstance(item, dict) or not isinstance(item.get("text"), str) \
                or not isinstance(item.get("path"), str):
            raise StlsynthError(f"damaged checkpoint: `{key}` has no text", file=str(path))
    if not torch.isfinite(theta).all():
        raise StlsynthError("damaged checkpoint: the weights are not finite", file=str(path))
    return data
