"""`[agents]` expansion rewrites expression text: what it inserts must be only names that pass the
identifier rule and finite numbers that read back exactly -- never other text -- and hostile
input must fail as a located error, fast, never as a traceback or a hang."""

from __future__ import annotations

import math
import time

import pytest
import torch

from stlsynth.config import load_model
from stlsynth.dynamics import Dynamics
from stlsynth.errors import StlsynthError
from stlsynth.fast import codegen
from stlsynth.spec.names import name_problem

MODEL = '''\
name = "m"
dt = 0.1
states = ["x[i]"]
actions = ["a[i]"]
[agents]
count = 4
[derivatives]
"x[i]" = "{eq}"
[parameters]
g = {table}
'''


def load(tmp_path, eq="a[i] * g[i]", table="[1.0, 2.0, 3.0, 4.0]"):
    path = tmp_path / "m.toml"
    path.write_text(MODEL.format(eq=eq, table=table))
    return load_model(path)


def test_table_values_read_back_exactly(tmp_path):
    values = [1e150, -0.0, -5e-324, 0.1]
    m = load(tmp_path, eq="g[i]^2 + g[i]", table=repr(values))
    assert m.derivatives["x2"] == "(-0.0)^2 + (-0.0)"
    assert all(not name_problem(n) for n in m.states + m.actions)
    s = torch.zeros((1, 4), dtype=torch.float64)
    got = (Dynamics(m).step(s, torch.zeros((1, 4), dtype=torch.float64)) / m.dt)[0].tolist()
    want = [(0.0 + m.dt * (v ** 2 + v)) / m.dt for v in values]
    assert got == want and math.copysign(1, got[1]) == 1.0
    compile(codegen.model_source(Dynamics(m)), "<kernels>", "exec")


@pytest.mark.parametrize("table", ["[1.0, inf, 2.0, 3.0]", "[nan, 1.0, 2.0, 3.0]", '["os", 1.0]', "[true, 1.0]", "[]"])
def test_bad_tables_are_located(tmp_path, table):
    with pytest.raises(StlsynthError) as exc:
        load(tmp_path, table=table)
    assert str(exc.value).startswith(f"{tmp_path / 'm.toml'}:10: error: table `parameters.g`")


@pytest.mark.parametrize("eq", ["a[i]; import os", "a[i]\\nimport os", "__import__(a[i])", "a[i] + os.system"])
def test_smuggled_text_is_an_expression_error(tmp_path, eq):
    with pytest.raises(StlsynthError) as exc:
        load(tmp_path, eq=eq)
    assert str(exc.value).startswith(f"{tmp_path / 'm.toml'}:8: error:")


def test_deep_and_long_indices_fail_fast(tmp_path):
    deep = "a[" * 5000 + "1" + "]" * 5000
    t = time.perf_counter()
    with pytest.raises(StlsynthError, match="nested more than"):
        load(tmp_path, eq=deep)
    long = "max(" + ", ".join(["a[i] * g[i]"] * 2000) + ")"
    m = load(tmp_path, eq=long)
    assert m.derivatives["x4"].count("a4 * 4.0") == 2000
    assert time.perf_counter() - t < 10
