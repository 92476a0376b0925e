"""Dev dependencies (pyproject's `[dev]` extra) the tests compare against.

A missing one is an import error, so CI fails instead of silently skipping the comparison; set
STLSYNTH_ALLOW_MISSING_DEV=1 to skip those tests on a machine without them.
"""

from __future__ import annotations

import importlib
import os

import pytest


def dev_dependency(name: str):
    """Import `name`; skip only where STLSYNTH_ALLOW_MISSING_DEV=1 says a missing one is fine."""
    if os.environ.get("STLSYNTH_ALLOW_MISSING_DEV") == "1":
        return pytest.importorskip(name)
    return importlib.import_module(name)
