"""User text (paths, names, predicates) is printed as is: rich never reads it as markup.

`check 'mk[/x]/s.stl'` used to raise rich's MarkupError, and `[inputs]` vanished from
`export --help`.  Every command's help is rendered and every help text must appear whole.
"""

from __future__ import annotations

import re

import pytest
import typer.main

from stlsynth.cli import app
from ..cli_util import invoke

HOSTILE = "mk[/x][bold]"  # a closing tag with nothing open, and a style tag


def _tiny_task(folder):
    """A one-state task that trains and simulates in well under a second."""
    folder.mkdir(parents=True)
    (folder / "model.toml").write_text('name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n'
                                       '[update]\nx = "x + 0.1*tanh(a)"\n')
    (folder / "spec.stl").write_text("eventually[0, 3] (x > -5)\n")
    (folder / "task.toml").write_text('model = "model.toml"\nspec = "spec.stl"\n'
                                      '[initial]\nlow = { x = 0 }\nhigh = { x = 1 }\n'
                                      '[controller]\nhidden = [2]\n[plot]\nx = "x"\ny = "x"\n')
    return folder / "task.toml"


@pytest.fixture
def wide(monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # no wrapping: lines are compared whole


def test_check_prints_a_bracketed_file_name(tmp_path, wide):
    spec = tmp_path / HOSTILE / "s.stl"
    spec.parent.mkdir(parents=True)
    spec.write_text("let near = x in [1, 2]\nalways[0, 3] near\n")
    r = invoke("check", spec)
    assert r.exit_code == 0, r.stderr
    assert f"{spec}: ok" in r.stdout


def test_simulate_train_and_verify_print_bracketed_paths(tmp_path, wide):
    task = _tiny_task(tmp_path / HOSTILE)
    r = invoke("simulate", task, "--csv", task.parent / "csv")
    assert r.exit_code == 0, r.stderr
    assert "[bold]/task.toml (" in r.stdout  # the table title (wrapped to the table's width)
    assert f"CSV traces: {task.parent / 'csv'}/" in r.stdout
    out = task.parent / "run[/y]"
    r = invoke("train", task, "--out", out, "--engine", "torch", "--max-iterations", "1")
    assert r.exit_code in (0, 2), r.stderr
    assert f"training {task.parent.name} (" in r.stderr and f"controller: {out / 'controller.pt'}" in r.stderr
    r = invoke("verify", out / "controller.pt", "--samples", "20", "--engine", "torch")
    assert r.exit_code in (0, 2), r.stderr
    assert f"reports: {out}/verify.md" in r.stdout


def _help_texts(cmd):
    yield cmd.help or ""
    for p in cmd.params:
        yield getattr(p, "help", None) or ""


@pytest.mark.parametrize("name", ["", *sorted(typer.main.get_command(app).commands)])
def test_help_shows_every_help_text_whole(name, wide):
    """Each command's help and the top level's (its own text, options, and command summaries)."""
    group = typer.main.get_command(app)
    cmd = group.commands[name] if name else group
    r = invoke(*([name] if name else []), "--help")
    assert r.exit_code == 0, r.stderr
    shown = " ".join(re.sub(r"[│╭╮╰╯─]", " ", r.stdout).split())
    texts = [*_help_texts(cmd), *([] if name else [c.help or "" for c in group.commands.values()])]
    assert all(texts[:1]), "the command has no help text"
    for text in texts:
        plain = " ".join(text.replace("\\[", "[").split())
        assert plain in shown, plain


def test_bracketed_help_words_are_shown():
    texts = [t for c in typer.main.get_command(app).commands.values() for t in _help_texts(c)]
    assert any("\\[inputs]" in t for t in texts)  # the case that was eaten, still covered above
