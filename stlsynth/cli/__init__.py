"""The `stlsynth` command line: one module per command over the library, sharing `base`.

`stlsynth.cli:main` is the console script, `stlsynth.cli.app` the typer application (tests drive
it in process); `python -m stlsynth.cli` runs it too.
"""

from __future__ import annotations

import sys

import typer

from .base import INTERNAL_ERROR, app, internal_error, parse_params, parse_sets, user_errors

# each module registers its command; --help lists them in this order
from . import check, monitor, simulate, train, sweep, verify, export  # noqa: E402,F401  isort: skip

__all__ = ["INTERNAL_ERROR", "app", "internal_error", "main", "parse_params", "parse_sets", "user_errors"]


def main() -> None:
    """The console script: `app` behind the last-resort guard (an exception raised outside a
    command, by argument conversion or click itself, is an internal error too)."""
    try:
        app()
    except Exception as exc:
        try:
            internal_error(exc)
        except typer.Exit as stop:
            sys.exit(stop.exit_code)
