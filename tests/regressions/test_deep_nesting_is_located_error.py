"""Deep nesting is a located error at a documented limit, and everything within it runs.

~400 nested temporal operators or ~3000 parentheses used to raise RecursionError (in the
parser's warning pass and AST builders, and downstream in NNF, horizon, the printer and the
semantics).  Now `stlsynth.spec.nesting` checks MAX_DEPTH levels (and MAX_NODES with `let`s
inlined) before any recursive pass runs; specs exactly at the limit must pass through every
pass with stack to spare.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from stlsynth.errors import StlsynthError
from stlsynth.spec import parse_spec
from stlsynth.spec import printer, rewrite
from stlsynth.spec.nesting import MAX_DEPTH, MAX_NODES
from stlsynth.semantics import compile_spec, critical, robustness
from ..cli_util import invoke


def _lets(levels: int, step: str, first: str = "x > 0") -> str:
    lines = [f"let f0 = {first}"] + [f"let f{i} = {step.format(f'f{i - 1}')}" for i in range(1, levels)]
    return "\n".join(lines) + f"\nf{levels - 1}\n"


# Each builds a spec with exactly `n` levels (an operator or a function call is one level).
SHAPES = {
    "always": lambda n: "always[0, 1] " * (n - 1) + "x > 0",
    "mixed temporal": lambda n: "".join("always[0, 1] " if i % 2 else "eventually[0, 1] " for i in range(n - 1)) + "x > 0",
    "parenthesised": lambda n: "(always[0, 1] " * (n - 1) + "(x > 0)" + ")" * (n - 1),
    "not": lambda n: "not " * (n - 1) + "x > 0",
    "implies": lambda n: "x > 0 implies " * (n - 1) + "x > 0",
    "until": lambda n: "x > 0 until[0, 1] " * (n - 1) + "x > 0",
    "sum": lambda n: "x" + " + x" * (n - 1) + " > 0",
    "unary minus": lambda n: "- " * (n - 1) + "x > 0",
    "power": lambda n: "x ^ " * (n - 1) + "x > 0",
    "calls": lambda n: "max(" * (n - 1) + "x" + ", 1)" * (n - 1) + " > 0",
    "and in parentheses": lambda n: "(x > 0 and " * (n - 1) + "x > 0" + ")" * (n - 1),
    "formula lets": lambda n: _lets(n, "always[0, 1] {}"),
    "expression lets": lambda n: _lets(n - 1, "{} + x", first="x + x").replace(f"\nf{n - 2}\n", f"\nf{n - 2} > 0\n"),
}


def _levels_ok(text: str) -> None:
    parse_spec(text, "deep.stl")


@pytest.mark.parametrize("shape", SHAPES)
def test_one_level_too_many_is_a_located_error(shape):
    _levels_ok(SHAPES[shape](MAX_DEPTH))
    with pytest.raises(StlsynthError) as info:
        parse_spec(SHAPES[shape](MAX_DEPTH + 1), "deep.stl")
    assert re.match(rf"deep\.stl:\d+:\d+: error: nested too deeply: more than {MAX_DEPTH} levels", str(info.value))


@pytest.mark.parametrize("text, where", [
    ("always[0, 1] " * 400 + "x > 0", f"deep.stl:1:{1 + 13 * MAX_DEPTH}:"),  # the operator one too many
    ("(" * 3000 + "x " + "+ (x " * 300 + ")" * 3300 + " > 0",             # `>` is the first level
     f"deep.stl:1:{3001 + 5 * (MAX_DEPTH - 1)}:"),
    ("x > 0 and\n  " + "not " * 5000 + "x > 0", f"deep.stl:2:{3 + 4 * (MAX_DEPTH - 1)}:"),
])
def test_the_error_points_at_the_first_level_too_many(text, where):
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, "deep.stl")
    assert str(info.value).startswith(where + " error: nested too deeply"), str(info.value)


def test_parentheses_are_free():
    s = parse_spec("(" * 3000 + "x > 0" + ")" * 3000 + " and " + "(" * 3000 + "-x > 1" + ")" * 3000)
    assert rewrite.predicates(s.formula)[1] == parse_spec("-x > 1").formula


def test_let_expansion_is_bounded():
    doubling = "let f0 = x > 0\n" + "".join(f"let f{i} = f{i - 1} and f{i - 1}\n" for i in range(1, 60)) + "f59\n"
    with pytest.raises(StlsynthError, match=rf"deep\.stl:\d+:\d+: error: too large: more than {MAX_NODES:,}"):
        parse_spec(doubling, "deep.stl")


# The CLI calls the passes at most ~60 frames deep (measured under pytest: train, verify,
# simulate); they must still run with this many more frames on the stack.
EXTRA_FRAMES = 250


def _with_stack(extra: int, fn):
    """Run `fn` `extra` frames deeper: the trainer and verifier call the passes from deep stacks."""
    if extra == 0:
        return fn()
    return _with_stack(extra - 1, fn)


@pytest.mark.parametrize("shape", SHAPES)
def test_every_pass_runs_at_the_limit(shape):
    s = parse_spec(SHAPES[shape](MAX_DEPTH), "deep.stl")
    X = torch.linspace(-1, 1, 2 * (s.horizon + 1), dtype=torch.float64).reshape(2, s.horizon + 1, 1)

    def passes():
        ev = rewrite.evaluation_form(s.formula)
        _ = (s.horizon, s.signals, s.nnf, rewrite.predicates(ev))
        for f in (s.formula, ev):
            parse_spec(printer.formula(f, digits=12))  # the printed text is within the limit too
        cs = compile_spec(s)
        for sem in ("exact", "lb4tl", "logsumexp"):
            robustness(cs, X, ["x"], sem, 15.0)
        critical(cs, X, ["x"])
        from stlsynth.fast.spec_program import node_table, predicate_programs
        _, preds, _ = node_table(cs.formula)
        predicate_programs(preds, ["x"])
        from stlsynth.plot import regions
        regions(s.formula, "x", "x")
    _with_stack(EXTRA_FRAMES, passes)


@pytest.mark.parametrize("shape", ["always", "sum", "calls", "formula lets"])
def test_cli_at_the_limit_and_beyond(tmp_path, shape):
    spec = tmp_path / "deep.stl"
    spec.write_text(SHAPES[shape](MAX_DEPTH) + "\n")
    assert invoke("check", spec).exit_code == 0
    n = parse_spec(spec.read_text()).horizon + 1
    trace = tmp_path / "t.csv"
    trace.write_text("x\n" + "".join(f"{v}\n" for v in np.linspace(-1, 1, n)))
    for sem in ("exact", "lb4tl"):
        r = invoke("monitor", spec, trace, "--critical", "--semantics", sem)
        assert r.exit_code == 0, r.stderr
    spec.write_text(SHAPES[shape](MAX_DEPTH + 1) + "\n")
    r = invoke("check", spec)
    assert r.exit_code == 1 and re.match(rf"{re.escape(str(spec))}:\d+:\d+: error: nested too deeply", r.stderr)


MODEL = 'name = "m"\ndt = 0.1\nstates = ["x"]\nactions = ["a"]\n[update]\nx = "{}"\n'


@pytest.mark.parametrize("expr", [
    "x" + " + 0.001*a" * (MAX_DEPTH - 1),
    "tanh(" * (MAX_DEPTH - 1) + "x + a" + ")" * (MAX_DEPTH - 1),
    "max(" * (MAX_DEPTH - 1) + "x + a" + ", -1)" * (MAX_DEPTH - 1),
])
def test_model_expressions_at_the_limit_simulate(tmp_path, expr):
    (tmp_path / "model.toml").write_text(MODEL.format(expr))
    (tmp_path / "spec.stl").write_text("eventually[0, 3] (x > -5)\n")
    task = tmp_path / "task.toml"
    task.write_text('model = "model.toml"\nspec = "spec.stl"\n[initial]\nlow = { x = 0 }\nhigh = { x = 1 }\n')
    r = invoke("simulate", task, "--json")
    assert r.exit_code == 0, r.stderr


def test_model_expression_too_deep_is_located(tmp_path):
    (tmp_path / "model.toml").write_text(MODEL.format("tanh(" * 300 + "x + a" + ")" * 300))
    (tmp_path / "spec.stl").write_text("eventually[0, 3] (x > -5)\n")
    task = tmp_path / "task.toml"
    task.write_text('model = "model.toml"\nspec = "spec.stl"\n[initial]\nlow = { x = 0 }\nhigh = { x = 1 }\n')
    r = invoke("simulate", task)
    assert r.exit_code == 1
    assert r.stderr.startswith(f"{tmp_path / 'model.toml'}:6: error: in [update] x = ")
    assert f"nested too deeply: more than {MAX_DEPTH} levels" in r.stderr
    assert f"(column {1 + 5 * MAX_DEPTH} of the expression)" in r.stderr


@pytest.mark.parametrize("text", ["a = " + "[" * 5000 + "]" * 5000, "a = " + "{b = " * 5000 + "}" * 5000])
def test_deep_toml_is_a_one_line_error(tmp_path, text):
    task = tmp_path / "task.toml"
    task.write_text(text + "\n")
    r = invoke("simulate", task)
    assert r.exit_code == 1
    assert r.stderr.strip() == f"{task}: error: invalid TOML: arrays or inline tables nested too deeply"
