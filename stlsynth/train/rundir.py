"""A training run's folder: what it holds, and how a new run replaces an old one safely.

  controller.pt       checkpoint (weights + texts + training state), written atomically,
                      periodically and at the end (also on Ctrl-C)
  history.jsonl       one JSON line per iteration
  report.json/.md     the summary; learning_curve.png, signals.png, trajectories.png

Never overwritten without `force`.  With `force`, an earlier run's files (verification reports
and `attempts/` included) stay until the new run writes its first checkpoint: until then its
history goes to a hidden temporary file, so a run that fails early leaves the folder as it was.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from ..atomic import atomic_text, write_error
from ..errors import StlsynthError

OUTPUTS = ("controller.pt", "history.jsonl", "report.json", "report.md", "learning_curve.png",
           "trajectories.png", "signals.png")
VERIFY_OUTPUTS = ("verify.json", "verify.md", "robustness_hist.png", "verify_signals.png")
PARTIAL_HISTORY = ".history.jsonl.partial"  # a new run's history until its first checkpoint


def prepare_out(out: Path, resume: bool, force: bool) -> None:
    """Check `out` can take the run (refusing to clobber an earlier one without `force`) and create it."""
    if resume:
        if not (out / "controller.pt").exists():
            raise StlsynthError(f"nothing to resume: {out / 'controller.pt'} does not exist")
        return
    existing = previous_outputs(out)
    if existing and not force:
        raise StlsynthError(f"{out} already holds a training run ({existing[0].name}); pass --force to "
                            f"overwrite it, --resume to continue it, or choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out, exc) from None


def previous_outputs(out: Path) -> list[Path]:
    """What an earlier run (and its verification) left in `out`; `--force` replaces all of it."""
    return [out / f for f in (*OUTPUTS, *VERIFY_OUTPUTS, "attempts") if (out / f).exists()]


def remove_previous(out: Path) -> None:
    """Remove an earlier run's files (the checkpoint first, so no moment pairs an old checkpoint
    with a new history); called once the new run has produced its own."""
    try:
        for f in (*OUTPUTS, *VERIFY_OUTPUTS):  # OUTPUTS[0] is controller.pt
            (out / f).unlink(missing_ok=True)
        if (out / "attempts").is_dir():
            shutil.rmtree(out / "attempts")
    except OSError as exc:
        raise write_error(out, exc) from None


class History:
    """history.jsonl as the run appends to it.  A new run writes a hidden temporary file that
    replaces an earlier run's history (and its other files) at the first checkpoint."""

    def __init__(self, out: Path, resume: bool):
        self.out, self.path = out, out / "history.jsonl"
        self.pending: Path | None = None if resume else out / PARTIAL_HISTORY
        target = self.pending or self.path
        try:
            self.fh = open(target, "a" if resume else "w")
        except OSError as exc:
            raise write_error(target, exc) from None

    def write(self, line: str) -> None:
        try:
            self.fh.write(line)
            self.fh.flush()
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def publish(self) -> None:
        """Just before the first checkpoint lands: the earlier run's files go, this history stays
        (the open file follows the rename)."""
        if self.pending is not None:
            remove_previous(self.out)
            try:
                os.replace(self.pending, self.path)
            except OSError as exc:
                raise write_error(self.path, exc) from None
            self.pending = None

    def close(self) -> None:
        self.fh.close()

    def discard(self) -> None:
        if self.pending is not None:
            self.pending.unlink(missing_ok=True)


def truncate_history(path: Path, iteration: int) -> None:
    """Drop history lines written after the checkpoint (a crash between the two)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["iteration"] <= iteration:
                keep.append(line)
        except (ValueError, KeyError, TypeError):
            continue
    atomic_text(path, "".join(kept + "\n" for kept in keep))


def read_history(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
