"""The one identifier rule for every name a user gives: spec definitions, model and task keys.

A name is what the spec grammar's NAME token accepts (`[A-Za-z_][A-Za-z0-9_]*`, ASCII only, so
no Unicode look-alike is folded onto another name), and it is not a spec keyword, a function of
the expression language, a Python keyword, or `__`-prefixed.  Model names reach the compiled
kernels only as data, never as source text; the rule keeps them unambiguous everywhere else
(trace columns, CSV headers, the spec's signals).
"""

from __future__ import annotations

import keyword
import re
import unicodedata

from .expr import FUNCTIONS

#: the spec grammar's NAME terminal (grammar.lark); tests check that the two agree
NAME_PATTERN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAME = re.compile(NAME_PATTERN)

#: spec keywords that cannot name anything
RESERVED = frozenset({"param", "let", "signal", "signals", "and", "or", "not", "implies", "in",
                      "true", "false", "always", "eventually", "until", "release",
                      "once", "historically", "since", "trigger", "next"})


def show(name: str, limit: int = 40) -> str:
    """`name` printable on one line: escapes control characters, shortens long names."""
    text = name if name.isprintable() else ascii(name)[1:-1]
    return text if len(text) <= limit else text[:limit] + "..."


def name_problem(name: object) -> str | None:
    """Why `name` is not a valid name, or None when it is."""
    if not isinstance(name, str) or not name:
        return "a name cannot be empty"
    shown = show(name)
    bad = next((c for c in name if not c.isascii()), None)
    if bad is not None:
        label = unicodedata.name(bad, "")
        return (f"`{shown}` is not a valid name: it contains the non-ASCII character "
                f"U+{ord(bad):04X}{' ' + label if label else ''} (names are ASCII letters, digits and _)")
    if not _NAME.fullmatch(name):
        return (f"`{shown}` is not a valid name (names are ASCII letters, digits and _, "
                f"not starting with a digit)")
    if name in RESERVED:
        return f"`{name}` is a keyword of the spec language and cannot be a name"
    if name in FUNCTIONS:
        return f"`{name}` is a function of the expression language and cannot be a name"
    if keyword.iskeyword(name):
        return f"`{name}` is a Python keyword and cannot be a name"
    if name.startswith("__"):
        return f"`{name}` is not a valid name (names starting with `__` are reserved)"
    return None


def check_name(name: str) -> str:
    """`name` if valid, else ValueError (for pydantic validators)."""
    problem = name_problem(name)
    if problem is not None:
        raise ValueError(problem)
    return name
