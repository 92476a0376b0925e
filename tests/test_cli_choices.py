"""Enumerated options: --help lists their values, and any other value is a one-line user error
with exit 1 (not typer's usage panel and exit 2, which stlsynth uses for "not satisfied")."""

from __future__ import annotations

from pathlib import Path

import pytest

from .cli_util import invoke

ROOT = Path(__file__).resolve().parent.parent
TASK = ROOT / "specs" / "dubins_10" / "task.toml"
SPEC = ROOT / "specs" / "dubins" / "spec.stl"

CHOICES = [
    (["monitor", SPEC, "t.csv"], "--dtype", "float32|float64"),
    (["monitor", SPEC, "t.csv"], "--semantics", "exact|lb4tl|logsumexp"),
    (["simulate", TASK], "--dtype", "float32|float64"),
    (["train", TASK], "--algorithm", "dropout|standard"),
    (["train", TASK], "--engine", "auto|numba|torch"),
    (["verify", "c.pt"], "--engine", "auto|numba|torch"),
    (["train", TASK], "--backend", "local|ray"),
    (["verify", "c.pt"], "--backend", "local|ray"),
    (["sweep", TASK, "--out", "x"], "--backend", "local|ray"),
    (["sweep", TASK, "--out", "x"], "--engine", "auto|numba|torch"),
    (["export", "c.pt", "--out", "x"], "--format", "onnx|torchscript|json"),
    (["export", "c.pt", "--format", "json", "--out", "x"], "--dtype", "float32|float64"),
]


@pytest.mark.parametrize("args, flag, values", CHOICES)
def test_help_lists_the_values(args, flag, values):
    r = invoke(args[0], "--help")
    assert r.exit_code == 0 and f"[{values}]" in r.stdout


@pytest.mark.parametrize("args, flag, values", CHOICES)
def test_another_value_is_a_one_line_error(args, flag, values):
    r = invoke(*args, flag, "bogus[red]")
    alternatives = values.split("|")
    expected = (f"stlsynth: error: {flag} must be {', '.join(alternatives[:-1])} or {alternatives[-1]}, "
                f"got `bogus[red]`")
    assert r.exit_code == 1 and r.stderr.splitlines() == [expected] and r.stdout == "", r.stderr

