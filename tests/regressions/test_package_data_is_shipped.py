"""Files the package reads at run time that are not Python modules (the kernels' source text,
the spec grammar) must be listed as package data, or an installed stlsynth cannot find them."""

from __future__ import annotations

import tomllib
from fnmatch import fnmatch
from pathlib import Path

from stlsynth.fast import build

ROOT = Path(__file__).resolve().parents[2]


def test_resources_read_at_run_time_are_package_data():
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["stlsynth"]
    resources = [f"fast/{name}" for name in build.DEPENDS if not name.endswith(".py")]
    resources += [p.relative_to(ROOT / "stlsynth").as_posix() for p in (ROOT / "stlsynth" / "spec").glob("*.lark")]
    assert "fast/kernels.py.in" in resources
    for path in resources:
        assert (ROOT / "stlsynth" / path).is_file(), path
        assert any(fnmatch(path, g) for g in globs), f"{path} is not package data ({globs})"
