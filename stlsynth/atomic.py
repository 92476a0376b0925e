"""Atomic file writes: a temporary file in the target's folder, then a rename, so a reader (or a
crash) never sees a half-written checkpoint, report or exported model.

The temporary file is created with mode 0o666 and the kernel applies the umask itself, so the
process umask is never changed (changing it is racy with other threads).  A failed write (a
read-only folder, a full disk) leaves no temporary file behind and is a one-line error naming
the target.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path

from .errors import StlsynthError


def _create_tmp(path: Path) -> Path:
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name next to {path}")


def write_error(path: str | Path, exc: OSError) -> StlsynthError:
    """The one-line error for an OSError while writing `path`."""
    from .files import os_reason, shown
    return StlsynthError(f"cannot write: {os_reason(exc)}", file=shown(path))


def atomic_write(path: str | Path, write: Callable[[Path], None],
                 before_replace: Callable[[], None] | None = None) -> None:
    """Call `write(tmp)` to fill a temporary file, then move it onto `path` (mode per umask);
    `before_replace()`, if given, runs once the file is complete, just before the move."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _create_tmp(path)
        write(tmp)
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise write_error(path, exc) from None
    except BaseException:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise


def atomic_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text))


def atomic_bytes(path: str | Path, data: bytes) -> None:
    """A file that came back from a worker as bytes, written atomically."""
    atomic_write(path, lambda p: p.write_bytes(data))


def atomic_copy(src: str | Path, dst: str | Path) -> None:
    """Copy `src` onto `dst` atomically (the copy's mode follows the umask, like any output)."""
    import shutil
    atomic_write(dst, lambda p: shutil.copyfile(src, p))
