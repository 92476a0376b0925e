"""A NUL byte in a path, or a file that is not UTF-8, is a one-line error naming where it is.

`model = "a\\u0000b"` in a task used to raise `ValueError: embedded null byte`, and a non-UTF-8
spec reached through a task (`simulate task.toml`) a UnicodeDecodeError.
"""

from __future__ import annotations

import pytest

from ..cli_util import invoke

MODEL = 'name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n[update]\nx = "x + 0.1*tanh(a)"\n'


def _task(folder, model='"model.toml"', spec='"spec.stl"', extra=""):
    (folder / "model.toml").write_text(MODEL)
    (folder / "spec.stl").write_text("eventually[0, 3] (x > -5)\n")
    task = folder / "task.toml"
    task.write_text(f"model = {model}\nspec = {spec}\n[initial]\nlow = {{ x = 0 }}\nhigh = {{ x = 1 }}\n{extra}")
    return task


def _error(*args) -> str:
    r = invoke(*args)
    assert r.exit_code == 1, r.stdout + r.stderr
    assert r.stdout == "" and "Traceback" not in r.stderr
    lines = r.stderr.rstrip("\n").splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize("key, line, extra", [
    ("model", 1, ""), ("spec", 2, ""), ("controller.weights", 7, '[controller]\nweights = "w\\u0000.json"\n')])
def test_nul_byte_in_a_task_path_is_located(tmp_path, key, line, extra):
    values = {"model": '"a\\u0000b"' if key == "model" else '"model.toml"',
              "spec": '"a\\u0000b"' if key == "spec" else '"spec.stl"'}
    task = _task(tmp_path, values["model"], values["spec"], extra)
    for cmd in ("simulate", "train"):
        assert _error(cmd, task, "--out" if cmd == "train" else "--seed", tmp_path / "o" if cmd == "train" else 0) \
            == f"{task}:{line}: error: `{key}`: a path cannot contain a NUL byte"


@pytest.mark.parametrize("argv", [
    ["check", "a\0b.stl"], ["monitor", "spec.stl", "t\0.csv"], ["simulate", "t\0.toml"],
    ["train", "task.toml", "--out", "o\0ut"], ["verify", "c\0.pt"], ["export", "c.pt", "--format", "json", "--out", "x\0"]])
def test_nul_byte_on_the_command_line_is_a_usage_error(argv):
    r = invoke(*argv)  # typer rejects it while converting the argument
    assert r.exit_code == 2 and "null byte" in r.stderr and "Traceback" not in r.stderr


def test_non_utf8_spec_through_a_task_names_the_spec_file_and_byte(tmp_path):
    task = _task(tmp_path)
    (tmp_path / "spec.stl").write_bytes(b"eventually[0, 3]\n  (x > \xff5)\n")
    for args in (("simulate", task), ("train", task, "--out", tmp_path / "o")):
        assert _error(*args) == f"{tmp_path / 'spec.stl'}:2:8: error: cannot read spec: not UTF-8 text (byte 0xff)"
    assert _error("check", tmp_path / "spec.stl").endswith("spec.stl:2:8: error: cannot read spec: "
                                                           "not UTF-8 text (byte 0xff)")


@pytest.mark.parametrize("which", ["task", "model"])
def test_non_utf8_toml_names_the_file(tmp_path, which):
    task = _task(tmp_path)
    bad = task if which == "task" else tmp_path / "model.toml"
    line = bad.read_bytes().count(b"\n") + 1
    bad.write_bytes(bad.read_bytes() + b"# caf\xe9\n")
    assert _error("simulate", task) == f"{bad}:{line}:6: error: cannot read: not UTF-8 text (byte 0xe9)"


def test_non_utf8_weights_json(tmp_path):
    task = _task(tmp_path)
    (tmp_path / "w.json").write_bytes(b'{"layers": "\xff"}')
    assert _error("simulate", task, "--weights", tmp_path / "w.json") == \
        f"{tmp_path / 'w.json'}:1:13: error: cannot read weights: not UTF-8 text (byte 0xff)"
