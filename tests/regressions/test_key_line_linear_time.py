"""Locating an error in a TOML file takes linear time in the line length.

`key_line`'s old regex `^\\[+\\s*([^\\]]+?)\\s*\\]+$` backtracked cubically: a 4000-character line
took 153 s to report its error.  These inputs are 100k characters; each must finish in 5 s
(a SIGALRM guard, so a regression fails instead of hanging the suite).
"""

from __future__ import annotations

import pytest

from stlsynth.config import key_line
from stlsynth.spec import parse_spec
from stlsynth.errors import StlsynthError
from ..cli_util import invoke, time_limit

N = 100_000
LIMIT_S = 5


def deadline(seconds: int = LIMIT_S):
    return time_limit(seconds)


@pytest.mark.parametrize("line", [
    "[" + " " * N + "x",                     # the cubic case: a run of blanks after `[`
    "[" + " " * N,
    "[[" + " a" * (N // 2) + " ] x",
    '"' + "a" * N + '"' + " " * N + "x",     # a quoted key that never reaches `=`
    "a" * N + " " * N,
])
def test_key_line_is_linear(line):
    with deadline():
        assert key_line(line + "\nb = 1\n", ("b",)) == 2


def test_a_long_line_in_a_task_file_reports_its_error_quickly(tmp_path):
    (tmp_path / "model.toml").write_text('name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n'
                                         '[update]\nx = "x + a"\n')
    (tmp_path / "spec.stl").write_text("x > 0\n")
    task = tmp_path / "task.toml"
    task.write_text('model = "model.toml"\nspec = "spec.stl"\n[initial]\nlow = { x = 0 }\nhigh = { x = 1 }\n'
                    "[train.waypoints]\npoints = [\n[" + " " * N + "1.0],\n]\nbogus = 1\n")
    with deadline():
        r = invoke("simulate", task)
    assert r.exit_code == 1
    assert r.stderr.strip() == f"{task}:10: error: unknown key `train.waypoints.bogus`"


@pytest.mark.parametrize("text", [
    "G" + " " * N + "x > 0", "always" + " " * N, "x > " + "1" * N + "." + "1" * N + "e",
    "(" + " " * N, "x" * N + " > 0 and " + "#" * N])
def test_spec_lexing_is_linear(text):
    with deadline():
        try:
            parse_spec(text)
        except StlsynthError:
            pass
