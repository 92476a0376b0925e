"""An unexpected exception (a bug) is one `internal error` line and exit 70, never a traceback.

`tests/cli_util.invoke` fails any test that reaches this guard, so a fuzz test counts bugs.
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from stlsynth import cli
from ..cli_util import invoke

runner = CliRunner()


def _boom(*args, **kwargs):
    raise RuntimeError("boom\non two lines")


@pytest.fixture
def broken_check(monkeypatch):
    """`check` hits an unexpected exception inside the command."""
    import stlsynth.spec
    monkeypatch.setattr(stlsynth.spec, "load_spec", _boom)


def test_unexpected_exception_in_a_command_is_one_line_exit_70(broken_check, monkeypatch, tmp_path):
    monkeypatch.delenv("STLSYNTH_DEBUG", raising=False)
    r = runner.invoke(cli.app, ["check", str(tmp_path / "s.stl")])
    assert r.exit_code == cli.INTERNAL_ERROR == 70
    assert r.stderr == ("stlsynth: internal error: RuntimeError: boom on two lines "
                        "(set STLSYNTH_DEBUG=1 for the traceback)\n")
    assert "Traceback" not in r.stdout + r.stderr


def test_debug_env_shows_the_traceback(broken_check, monkeypatch, tmp_path):
    monkeypatch.setenv("STLSYNTH_DEBUG", "1")
    r = runner.invoke(cli.app, ["check", str(tmp_path / "s.stl")])
    assert r.exit_code == 70
    assert "Traceback (most recent call last)" in r.stderr and "_boom" in r.stderr
    assert r.stderr.rstrip().splitlines()[-1].startswith("stlsynth: internal error: RuntimeError")


def test_invoke_fails_a_test_that_reaches_the_guard(broken_check, tmp_path):
    with pytest.raises(AssertionError, match="internal error"):
        invoke("check", tmp_path / "s.stl")


def test_user_errors_and_exits_are_not_internal_errors(tmp_path):
    assert invoke("check", tmp_path / "missing.stl").exit_code == 1
    assert invoke("--version").exit_code == 0


def test_main_guards_exceptions_outside_the_commands(monkeypatch, capsys):
    monkeypatch.delenv("STLSYNTH_DEBUG", raising=False)
    monkeypatch.setattr(cli, "app", _boom)
    with pytest.raises(SystemExit) as exc:
        cli.main()
    assert exc.value.code == 70
    err = capsys.readouterr().err
    assert err.startswith("stlsynth: internal error: RuntimeError: boom") and err.count("\n") == 1


# Inputs that once reached the guard: each must now be a user error (exit 1, one line).

def test_a_task_whose_spec_has_horizon_zero(tmp_path):
    (tmp_path / "model.toml").write_text('name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n'
                                         '[update]\nx = "x + a"\n')
    (tmp_path / "spec.stl").write_text("x > -5\n")
    task = tmp_path / "task.toml"
    task.write_text('model = "model.toml"\nspec = "spec.stl"\n[initial]\nlow = { x = 0 }\nhigh = { x = 1 }\n')
    for args in (["simulate", task], ["train", task, "--out", tmp_path / "o", "--engine", "torch"]):
        r = invoke(*args)
        assert r.exit_code == 1
        assert r.stderr.strip().endswith(f"{task}: error: the spec's horizon is 0 steps, so there is nothing "
                                         "to control; give the rollout length with `steps = K` (K >= 1)")
