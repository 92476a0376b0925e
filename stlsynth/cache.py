"""stlsynth's private cache folder (compiled kernels, the spec parser's tables).

What is cached there is executed or unpickled on the next run, so the folder must be one only
this user can write: it is created 0700, and a folder owned by another user or writable by
group or others is refused (`UnsafeCache`), never used.  Location: `$STLSYNTH_CACHE`, else
`$XDG_CACHE_HOME/stlsynth`, else `~/.cache/stlsynth`.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import StlsynthError


class UnsafeCache(StlsynthError):
    """The cache folder could be written by someone else (or cannot be created)."""


def cache_root() -> Path:
    if os.environ.get("STLSYNTH_CACHE"):
        return Path(os.environ["STLSYNTH_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    return Path(base) / "stlsynth"


def _uid() -> int:
    return os.geteuid()


def _checked(path: Path) -> Path:
    """Create `path` 0700 if missing; refuse it unless it is this user's and only theirs to write."""
    try:
        try:
            path.mkdir(mode=0o700)
            os.chmod(path, 0o700)  # whatever the umask
        except FileExistsError:
            pass
        st = os.stat(path)
    except OSError as exc:
        raise UnsafeCache(f"cache folder {path} cannot be created ({exc.strerror or exc})") from None
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafeCache(f"cache folder {path} is not a folder")
    if st.st_uid != _uid():
        raise UnsafeCache(f"cache folder {path} belongs to another user (uid {st.st_uid}); "
                          f"set STLSYNTH_CACHE to a folder of your own")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeCache(f"cache folder {path} is writable by other users (mode "
                          f"{stat.S_IMODE(st.st_mode):o}); `chmod go-w` it or set STLSYNTH_CACHE")
    return path


def private_dir(*parts: str) -> Path:
    """The cache folder (or a sub-folder of it), created 0700 and checked at every level."""
    root = cache_root()
    try:
        root.parent.mkdir(parents=True, exist_ok=True)  # e.g. ~/.cache: not ours to judge
    except OSError as exc:
        raise UnsafeCache(f"cache folder {root} cannot be created ({exc.strerror or exc})") from None
    path = _checked(root)
    for part in parts:
        path = _checked(path / part)
    return path
