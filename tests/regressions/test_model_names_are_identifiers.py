"""Every name in a model or task file follows the spec language's identifier rule (issue 15).

Names used to reach the generated numba source verbatim: a TOML quoted key could run code on
`train`, `"y z"` gave a SyntaxError traceback and a fullwidth `ｘ` was folded onto `x` by Python.
Now each is a one-line error naming the key and its line, and nothing runs.
"""

from __future__ import annotations

import json
import re

import pytest

from stlsynth.spec import parser
from stlsynth.spec.names import NAME_PATTERN, RESERVED, name_problem

from ..cli_util import invoke

MODEL = """name = "tiny"
dt = 0.1
states = [{states}]
actions = [{actions}]
{extra}
[derivatives]
{derivs}
"""

TASK = """model = "model.toml"
spec = "spec.stl"
{params}
[initial]
low = {{ {low} }}
high = {{ {high} }}
{task_extra}
"""


def quoted(name: str) -> str:
    return json.dumps(name)  # a TOML basic string (same escapes as JSON here)


def write(tmp_path, state="x", action="a", extra="", low=None, task_extra="", params="",
          spec="always[0, 3] x >= -10"):
    """A one-state task: `state`' = `action`; the spec reads `x` (so `state` need not parse)."""
    states = [state] if state == "x" else [state, "x"]
    derivs = "\n".join(f"{quoted(s)} = {quoted('a' if s == 'x' else '1')}" for s in states)
    (tmp_path / "model.toml").write_text(MODEL.format(
        states=", ".join(quoted(s) for s in states), actions=", ".join(quoted(a) for a in dict.fromkeys([action, "a"])),
        extra=extra, derivs=derivs))
    low = low or "x = 0"
    (tmp_path / "task.toml").write_text(TASK.format(low=low, high=low, task_extra=task_extra, params=params))
    (tmp_path / "spec.stl").write_text(spec + "\n")
    return tmp_path / "task.toml"


def one_line_error(r, file, line):
    assert r.exit_code == 1, r.stdout + r.stderr
    err = r.stderr.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert err.startswith(f"{file}:{line}: error: "), err
    return err


def test_toml_quoted_key_cannot_inject_code(tmp_path):
    canary = tmp_path / "PWNED"
    evil = f"y\nimport os\nos.system('touch {canary}')\ndef _f():\n    z"
    task = write(tmp_path, state=evil)
    results = [invoke("train", task, "--out", tmp_path / "run", "--max-iterations", "1", "--engine", "numba"),
               invoke("simulate", task)]
    assert not canary.exists()
    for r in results:
        err = one_line_error(r, tmp_path / "model.toml", 3)
        assert "`states.0`" in err and "not a valid name" in err and "\\n" in err
    assert not (tmp_path / "run" / "controller.pt").exists()


@pytest.mark.parametrize("name, why", [
    ("y z", "not a valid name"),
    ("\uff58", "U+FF58 FULLWIDTH LATIN SMALL LETTER X"),  # Python would fold it onto `x`
    ("1x", "not a valid name"),
    ("lambda", "Python keyword"),
    ("__class__", "reserved"),
    ("always", "keyword of the spec language"),
    ("exp", "function of the expression language"),
    ("", "empty"),
])
def test_bad_state_and_action_names(tmp_path, name, why):
    err = one_line_error(invoke("simulate", write(tmp_path, state=name)), tmp_path / "model.toml", 3)
    assert "`states.0`" in err and why in err
    err = one_line_error(invoke("simulate", write(tmp_path, action=name)), tmp_path / "model.toml", 4)
    assert "`actions.0`" in err and why in err


@pytest.mark.parametrize("section, line", [("inputs", 6), ("parameters", 6)])
def test_bad_input_and_parameter_keys(tmp_path, section, line):
    value = '"a"' if section == "inputs" else "1.0"
    task = write(tmp_path, extra=f'[{section}]\n"y z" = {value}\n')
    err = one_line_error(invoke("simulate", task), tmp_path / "model.toml", line)
    assert f"in `{section}`: `y z` is not a valid name" in err


@pytest.mark.parametrize("task_extra, where", [
    ('[noise]\nprocess = { "y z" = 0.1 }\n', "noise.process"),
    ('[plot]\nx = "x"\ny = "lambda"\n', "plot.y"),
    ('[train.waypoints]\ncoordinates = ["\uff58"]\npoints = [[1.0]]\n', "train.waypoints.coordinates.0"),
])
def test_bad_names_in_a_task(tmp_path, task_extra, where):
    r = invoke("simulate", write(tmp_path, task_extra=task_extra))
    assert r.exit_code == 1 and "\n" not in r.stderr.strip() and where in r.stderr, r.stderr
    assert re.match(rf"{re.escape(str(tmp_path / 'task.toml'))}:\d+: error: ", r.stderr), r.stderr


def test_bad_initial_and_params_keys(tmp_path):
    err = one_line_error(invoke("simulate", write(tmp_path, low='"y z" = 0')), tmp_path / "task.toml", 5)
    assert "in `initial.low`: `y z`" in err
    err = one_line_error(invoke("simulate", write(tmp_path, params='params = { "K\\u0000" = 1 }')),
                         tmp_path / "task.toml", 3)
    assert "in `params`" in err and "\\x00" in err
    pts = 'train_samples = [{ x = 0, "y z" = 1 }]'
    r = invoke("simulate", write(tmp_path, task_extra=pts))
    assert r.exit_code == 1 and "in `initial.train_samples.0`: `y z` is not a valid name" in r.stderr, r.stderr


def test_the_rule_is_the_spec_grammars():
    assert parser._parser().get_terminal("NAME").pattern.value == NAME_PATTERN
    assert parser.RESERVED is RESERVED
    for ok in ("x", "theta", "a_front", "x10", "_tmp", "G", "F", "t0", "s"):
        assert name_problem(ok) is None, ok


def test_every_shipped_task_still_loads():
    from pathlib import Path

    from stlsynth.task import load_task
    for task in sorted(Path(__file__).resolve().parents[2].glob("specs/*/task.toml")):
        load_task(task)
