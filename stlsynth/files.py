"""Reading user files: every failure is one `StlsynthError` line that names the path.

A missing file, a directory where a file is expected, a permission problem, bytes that are not
UTF-8 (located at the first bad byte) and a NUL byte in the path all end here, so no
`OSError`, `UnicodeDecodeError` or `ValueError: embedded null byte` reaches the user.
"""

from __future__ import annotations

import errno
from pathlib import Path

from .errors import Span, StlsynthError


def shown(path: str | Path) -> str:
    """A path as printed in messages: a NUL byte would cut a terminal line short."""
    return str(path).replace("\0", "\\0")


def check_path(path: str | Path, what: str = "path") -> None:
    """The operating system cannot name a file with a NUL byte: say so instead of a ValueError."""
    if "\0" in str(path):
        raise StlsynthError(f"{what} contains a NUL byte", file=shown(path))


def os_reason(exc: OSError) -> str:
    """A short reason for an OSError, without Python's `[Errno N] ...: 'path'` decoration."""
    if isinstance(exc, FileNotFoundError):
        return "no such file"
    if isinstance(exc, IsADirectoryError):
        return "is a directory, expected a file"
    if isinstance(exc, NotADirectoryError):
        return "a component of the path is not a directory"
    if isinstance(exc, PermissionError):
        return "permission denied"
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno == errno.EROFS:
        return "read-only file system"
    return exc.strerror or str(exc) or type(exc).__name__


def os_error(exc: OSError) -> StlsynthError:
    """The one-line error for an OSError, naming the file the OS names (for a rename, the target)."""
    file = exc.filename2 if exc.filename2 is not None else exc.filename
    return StlsynthError(os_reason(exc), file=None if file is None else shown(file))


def decode_error(data: bytes, exc: UnicodeDecodeError) -> tuple[str, Span]:
    """'not UTF-8 text (byte 0xff)' and the line/column of the first bad byte."""
    before = data[:exc.start]
    line = before.count(b"\n") + 1
    col = len(before) - (before.rfind(b"\n") + 1) + 1
    return f"not UTF-8 text (byte 0x{data[exc.start]:02x})", Span(line, col)


def read_text(path: str | Path, what: str = "") -> str:
    """A UTF-8 text file's contents (universal newlines, like `Path.read_text`).

    `what` names the kind of file in the message: "cannot read spec: permission denied".
    A missing file is just "no such file".
    """
    path = Path(path)
    check_path(path)
    prefix = f"cannot read {what}: " if what else "cannot read: "
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise StlsynthError("no such file", file=str(path)) from None
    except OSError as exc:
        raise StlsynthError(prefix + os_reason(exc), file=str(path)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        msg, span = decode_error(data, exc)
        raise StlsynthError(prefix + msg, file=str(path), span=span) from None
    return text.replace("\r\n", "\n").replace("\r", "\n")
