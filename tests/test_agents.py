"""`[agents]` model blocks: per-agent entries expand to exactly the flat model a written-out file gives."""

from __future__ import annotations

import json
import shutil
import textwrap
import tomllib
from pathlib import Path

import pytest
import torch

from stlsynth.agents import expand, flat_toml
from stlsynth.config import load_model
from stlsynth.dynamics import Dynamics
from stlsynth.errors import StlsynthError
from stlsynth.fast.codegen import model_source
from stlsynth.task import load_task
from tests.cli_util import invoke

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).with_name("data")
NEW, OLD = REPO / "models" / "multi_dubins10.toml", DATA / "multi_dubins10_expanded.toml"


def model(tmp_path, body: str, name: str = "m.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def dynamics(path: Path) -> Dynamics:
    return Dynamics(load_model(path), str(path), path.read_text())


# ------------------------------------------------------------ multi_dubins10

def test_multi_dubins10_is_short_and_expands_to_the_written_out_file():
    assert len(NEW.read_text().splitlines()) <= 15
    new, old = load_model(NEW), load_model(OLD)
    assert new == old
    assert json.dumps(new.model_dump()) == json.dumps(old.model_dump())  # same order everywhere
    assert new.states[:4] == ["x1", "y1", "x2", "y2"] and new.states[-1] == "y10"
    assert new.actions[:3] == ["a_speed1", "a_heading1", "a_speed2"]


def test_multi_dubins10_kernels_and_trajectories_are_bit_identical():
    new, old = dynamics(NEW), dynamics(OLD)
    assert model_source(new) == model_source(old)
    gen = torch.Generator().manual_seed(0)
    s = torch.rand((8, 20), generator=gen, dtype=torch.float64) * 12
    a, b = s.clone(), s.clone()
    for _ in range(60):
        u = torch.randn((8, 20), generator=gen, dtype=torch.float64) * 3
        a, b = new.step(a, u), old.step(b, u)
        assert torch.equal(a, b)


def test_multi_dubins10_task_simulates_identically(tmp_path):
    """The shipped task and a copy pointing at the written-out model: same robustness, same traces."""
    task = REPO / "specs" / "multi_dubins10" / "task.toml"
    copy = tmp_path / "task.toml"
    shutil.copy(REPO / "specs" / "multi_dubins10" / "spec.stl", tmp_path / "spec.stl")
    copy.write_text(task.read_text().replace('"../../models/multi_dubins10.toml"', json.dumps(str(OLD))))
    outs = []
    for t, d in ((task, tmp_path / "a"), (copy, tmp_path / "b")):
        r = invoke("simulate", t, "--json", "--csv", d)
        assert r.exit_code == 0, r.stderr
        outs.append((json.loads(r.stdout)["robustness"] if "robustness" in r.stdout else r.stdout,
                     sorted((p.name, p.read_bytes()) for p in d.iterdir())))
    assert outs[0] == outs[1] and outs[0][1]


def test_flat_toml_round_trip():
    m = load_model(NEW)
    text = flat_toml(m)
    assert tomllib.loads(text) == tomllib.loads(OLD.read_text())
    written = OLD.read_text()
    assert text == written[written.index("name ="):]  # the test data is exactly the expansion


# ------------------------------------------------------------ every other model

@pytest.mark.parametrize("path", sorted(p.relative_to(REPO) for p in (REPO / "models").rglob("*.toml")))
def test_models_without_agents_pass_through_untouched(path):
    text = (REPO / path).read_text()
    data = tomllib.loads(text)
    if "agents" in data:
        assert load_model(REPO / path) == load_model(OLD)
        return
    flat, agents = expand(data, REPO / path, text)
    assert flat is data and agents is None


# ------------------------------------------------------------ expansion rules

def test_order_shared_entries_tables_and_index(tmp_path):
    path = model(tmp_path, '''\
        name = "ring"
        dt = 0.5
        states = ["t", "p[k]", "q[k]", "z"]
        actions = ["u[k]"]
        [agents]
        range = [0, 2]
        index = "k"
        [inputs]
        "v[k]" = "tanh(u[k]) * g[k + 1]"
        "w[k]" = "v[mod(k + 1, 3)] + k"
        [update]
        t = "t + 1"
        "p[k]" = "p[k] + w[k] + c"
        "q[k]" = "q[k] - g[k+1]"
        z = "z + p[0] + p[2]"
        [parameters]
        c = 0.5
        g = [1.5, -2.0, 3e-3]
        ''')
    m = load_model(path)
    assert m.states == ["t", "p0", "q0", "p1", "q1", "p2", "q2", "z"]
    assert m.actions == ["u0", "u1", "u2"]
    assert list(m.inputs) == ["v0", "v1", "v2", "w0", "w1", "w2"]  # key by key: w may use every v
    assert m.inputs["v1"] == "tanh(u1) * (-2.0)" and m.inputs["w2"] == "v0 + 2"
    assert m.update["q2"] == "q2 - 0.003" and m.update["z"] == "z + p0 + p2"
    assert m.parameters == {"c": 0.5}  # tables are substituted, not parameters
    flat = tmp_path / "flat.toml"
    flat.write_text(flat_toml(m))
    assert load_model(flat) == m
    s = torch.tensor([[0.0, 1, 2, 3, 4, 5, 6, 7]], dtype=torch.float64)
    u = torch.tensor([[0.1, 0.2, 0.3]], dtype=torch.float64)
    assert torch.equal(dynamics(path).step(s, u), dynamics(flat).step(s, u))


def test_inline_agents_and_count(tmp_path):
    path = model(tmp_path, '''\
        name = "m"
        dt = 0.1
        states = ["x[i]"]
        actions = ["a[i]"]
        agents = { count = 3 }
        [derivatives]
        "x[i]" = "a[i] * i"
        ''')
    m = load_model(path)
    assert m.states == ["x1", "x2", "x3"] and m.derivatives == {"x1": "a1 * 1", "x2": "a2 * 2", "x3": "a3 * 3"}


BASE = '''\
name = "m"
dt = 0.1
states = {states}
actions = ["a[i]"]
[agents]
{agents}
[derivatives]
{eqs}
[parameters]
gx = [1.0, 2.0]
'''
GOOD = dict(states='["x[i]"]', agents="count = 2", eqs='"x[i]" = "a[i]"')

ERRORS = {  # case: (fields, line, message)
    "count_zero": (dict(agents="count = 0"), 6, "`agents.count` must be a positive integer, got 0"),
    "count_float": (dict(agents="count = 2.5"), 6, "positive integer"),
    "count_bool": (dict(agents="count = true"), 6, "positive integer"),
    "count_string": (dict(agents='count = "2"'), 6, "positive integer"),
    "count_huge": (dict(agents="count = 100000000"), 6, "STLSYNTH_MAX_AGENTS"),
    "both": (dict(agents="count = 2\nrange = [1, 2]"), 5, "exactly one of"),
    "neither": (dict(agents='index = "i"'), 5, "exactly one of"),
    "range_empty": (dict(agents="range = [3, 1]"), 6, "empty or negative"),
    "range_negative": (dict(agents="range = [-1, 1]"), 6, "empty or negative"),
    "unknown_key": (dict(agents="count = 2\nsize = 3"), 7, "unknown key `agents.size`"),
    "bad_index_name": (dict(agents='count = 2\nindex = "not"'), 7, "`agents.index` must be a name"),
    "wrong_agent": (dict(eqs='"x[i]" = "a[i] + x[3]"'), 8, "there is no agent 3 (agents 1 to 2)"),
    "table_range": (dict(agents="count = 3", eqs='"x[i]" = "a[i] + gx[i]"'), 8,
                    "index 3 is out of range: table `gx` has 2 entries"),
    "unknown_family": (dict(eqs='"x[i]" = "a[i] + y[i]"'), 8, "`y` is neither a table"),
    "non_constant_index": (dict(eqs='"x[i]" = "a[x[1]]"'), 8, "index `x1`"),
    "fraction_index": (dict(eqs='"x[i]" = "a[i / 2]"'), 8, "is not an integer"),
    "bare_family": (dict(eqs='"x[i]" = "a"'), 8, "`a` is per-agent: write `a[i]`"),
    "bare_table": (dict(eqs='"x[i]" = "a[i] + gx"'), 8, "`gx` is a table"),
    "bare_index_shared": (dict(states='["x[i]", "z"]', eqs='"x[i]" = "a[i]"\nz = "i"'), 9,
                          "only defined in per-agent entries"),
    "clash": (dict(states='["x[i]", "x2"]', eqs='"x[i]" = "a[i]"\nx2 = "0"'), 3,
              "name clash after expansion: `x2` comes from `x2` in `states` and from `x[i]` for agent 2"),
    "clash_family_twice": (dict(states='["x[i]", "x[i]"]'), 3, "already per-agent"),
    "clash_with_table": (dict(states='["gx[i]"]', eqs='"gx[i]" = "a[i]"'), 3, "already a table"),
    "bad_entry": (dict(states='["x[j]"]'), 3, "a per-agent entry is written `NAME[i]`"),
    "eq_not_state": (dict(eqs='"x[i]" = "a[i]"\n"a[i]" = "0"'), 9, "is not a per-agent state"),
    "expression_error": (dict(eqs='"x[i]" = "a[i] + bogus"'), 8, "(agent 1: `a1 + bogus`): unknown name `bogus`"),
    "syntax_error": (dict(eqs='"x[i]" = "a[i] +"'), 8, "syntax error"),
    "unclosed": (dict(eqs='"x[i]" = "a[i"'), 8, "has no closing `]`"),
    "keyword_name": (dict(states='["if[i]"]', eqs='"if[i]" = "a[i]"'), 3, None),
}


@pytest.mark.parametrize("case", sorted(ERRORS))
def test_agent_errors_are_located(tmp_path, case):
    fields, line, needle = ERRORS[case]
    path = tmp_path / "m.toml"
    path.write_text(BASE.format(**{**GOOD, **fields}))
    try:
        m = load_model(path)
    except StlsynthError as exc:
        msg = str(exc)
        assert msg.startswith(f"{path}:{line}: error: "), msg
        assert needle is None or needle in msg, msg
        assert "\n" not in msg
        return
    assert case == "keyword_name" and m.states == ["if1", "if2"]  # `if1` is a valid name


def test_per_agent_entries_need_agents(tmp_path):
    path = model(tmp_path, 'name = "m"\ndt = 0.1\nstates = ["x[i]"]\nactions = ["a"]\n[derivatives]\n"x[i]" = "a"\n')
    with pytest.raises(StlsynthError, match="declares no agents"):
        load_model(path)


# ------------------------------------------------------------ task files

TASK = '''\
model = "m.toml"
spec = "s.stl"
[initial]
low = {low}
high = {high}
{noise}
'''


def agents_task(tmp_path, low, high, noise="") -> Path:
    model(tmp_path, '''\
        name = "m"
        dt = 0.1
        states = ["x[i]", "y[i]", "t"]
        actions = ["a[i]"]
        [agents]
        count = 3
        [derivatives]
        "x[i]" = "a[i]"
        "y[i]" = "0"
        t = "1"
        ''')
    (tmp_path / "s.stl").write_text("always[0, 3] (x1 < 5 and y3 < 5)\n")
    path = tmp_path / "task.toml"
    path.write_text(TASK.format(low=low, high=high, noise=noise))
    return path


def test_task_initial_set_per_agent(tmp_path):
    path = agents_task(tmp_path, '{ "x[i]" = [1, 2, 3], "y[i]" = 0, t = 0 }',
                       '{ "x[i]" = [1, 2, 4], "y[i]" = 0.5, t = 0 }',
                       '[noise]\ninitial = { "x[i]" = 0.01 }')
    task = load_task(path)
    low, high = task.initial_box()
    assert task.states == ["x1", "y1", "x2", "y2", "x3", "y3", "t"]
    assert low.tolist() == [1, 0, 2, 0, 3, 0, 0] and high.tolist() == [1, 0.5, 2, 0.5, 4, 0.5, 0]
    assert task.initial_std().tolist() == [0.01, 0, 0.01, 0, 0.01, 0, 0]


TASK_ERRORS = {
    "length": ('{ "x[i]" = [1, 2] }', '{ "x[i]" = [1, 2] }', "has 2 values but the model has 3 agents"),
    "not_per_agent": ('{ "t[i]" = 0 }', '{ "t[i]" = 0 }', "`t` is not a per-agent state"),
    "index_var": ('{ "x[j]" = 0 }', '{ "x[j]" = 0 }', "indexed by `i`"),
    "clash": ('{ "x[i]" = 0, x2 = 1 }', '{ "x[i]" = 0, x2 = 1 }', "name clash after expansion"),
    "list_flat": ('{ t = [1, 2] }', '{ t = [1, 2] }', "a list is for a per-agent key"),
    "box": ('{ "x[i]" = [1, 2, 3] }', '{ "x[i]" = [1, 2, 2] }', "low.x[i][3] = 3.0 exceeds"),
}


@pytest.mark.parametrize("case", sorted(TASK_ERRORS))
def test_task_agent_errors_through_cli(tmp_path, case):
    low, high, needle = TASK_ERRORS[case]
    path = agents_task(tmp_path, low, high)
    r = invoke("simulate", path)
    assert r.exit_code == 1
    assert r.stderr.startswith(f"{path}:4: error: ") or r.stderr.startswith(f"{path}:3: error: "), r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr


def test_task_per_agent_key_needs_agents(tmp_path):
    model(tmp_path, 'name = "m"\ndt = 0.1\nstates = ["x1"]\nactions = ["a"]\n[derivatives]\nx1 = "a"\n')
    (tmp_path / "s.stl").write_text("always[0, 3] (x1 < 5)\n")
    path = tmp_path / "task.toml"
    path.write_text(TASK.format(low='{ "x[i]" = 0 }', high='{ "x[i]" = 0 }', noise=""))
    r = invoke("simulate", path)
    assert r.exit_code == 1 and "declares no agents" in r.stderr, r.stderr
