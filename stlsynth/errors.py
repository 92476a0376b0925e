"""User-facing errors: one line `FILE:LINE:COL: message`, optionally the offending line with a caret.

Every error a user can cause is raised as `StlsynthError`; the CLI prints `str(err)` and exits 1,
so no traceback ever reaches the user.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Span:
    """1-based line and column of a construct in its source text (col 0: the whole line)."""

    line: int
    col: int


class StlsynthError(Exception):
    """An error in user input, located in a file when possible."""

    def __init__(self, message: str, *, file: str | None = None, span: Span | None = None,
                 source: str | None = None, hint: str | None = None):
        self.message = message
        self.file = file
        self.span = span
        self.source = source
        self.hint = hint
        super().__init__(self.render())

    def located(self, file: str | None, source: str | None = None) -> StlsynthError:
        """The same error, attributed to `file` (keeps an existing location)."""
        return StlsynthError(self.message, file=self.file or file, span=self.span,
                             source=self.source if self.source is not None else source, hint=self.hint)

    def render(self) -> str:
        where = self.file or ""
        if self.span is not None:
            where = (where or "<input>") + f":{self.span.line}" + (f":{self.span.col}" if self.span.col else "")
        text = f"{where or 'stlsynth'}: error: {self.message}"
        if self.hint:
            text += f" (hint: {self.hint})"
        if self.span is not None and self.span.col and self.source is not None:
            lines = self.source.splitlines()
            if 1 <= self.span.line <= len(lines):
                line = lines[self.span.line - 1]
                # keep tabs under tabs so the caret lines up in any terminal
                pad = "".join(c if c == "\t" else " " for c in line[:self.span.col - 1])
                text += "\n    " + line + "\n    " + pad + "^"
        return text

    def __str__(self) -> str:  # always render with the latest attribution
        return self.render()


class Rendered(StlsynthError):
    """An error already rendered elsewhere (a worker's `str(err)`), shown as it is."""

    def render(self) -> str:
        return self.message


class Unsupported(Exception):
    """A fast path (compiled engine or evaluator) does not cover this case: the caller falls back
    to the reference implementation.  Not a user error."""


@dataclass(frozen=True)
class Warning_:
    """A diagnostic that does not stop processing (printed as `FILE:LINE:COL: warning: ...`)."""

    message: str
    span: Span | None = None

    def render(self, file: str | None) -> str:
        where = file or "<input>"
        if self.span is not None:
            where += f":{self.span.line}:{self.span.col}"
        return f"{where}: warning: {self.message}"
