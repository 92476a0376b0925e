"""The robustness ceiling (train/ceiling.py): a spec that no controller can satisfy from a
training state is one located error before training; the bound holds for every controller."""

from __future__ import annotations

import glob
import math
from pathlib import Path

import torch
from hypothesis import given, settings

from stlsynth.semantics import compile_spec, robustness
from stlsynth.spec.printer import formula as to_text
from stlsynth.task import load_task
from stlsynth.train.ceiling import ceiling, check_satisfiable, influenced_states

from . import reference as ref
from . import strategies as S
from .cli_util import invoke

ROOT = Path(__file__).resolve().parents[1]
NAMES = list(S.SIGNALS)

MODEL = """name = "lift"
states = ["z", "v", "p"]
actions = ["a"]
dt = 0.1
[inputs]
u = "2*tanh(a)"
[update]
z = "z + 0.1*v"
v = "v + 0.1*u"
p = "p + 0.1"      # a drifting marker no action changes
"""


def _task(tmp_path, spec: str, low="{ z = 0, v = 0, p = 0 }", high=None, extra="") -> Path:
    (tmp_path / "m.toml").write_text(MODEL)
    (tmp_path / "s.stl").write_text(spec)
    (tmp_path / "t.toml").write_text(f'model = "m.toml"\nspec = "s.stl"\n[initial]\nlow = {low}\n'
                                     f'high = {high or low}\n{extra}')
    return tmp_path / "t.toml"


def test_influence_closes_over_inputs_and_equations(tmp_path):
    task = load_task(_task(tmp_path, "param K = 5\neventually[0, K] z >= 1\n"))
    assert influenced_states(task.dynamics()) == {"z", "v"}  # a -> u -> v -> z; p never


def test_a_predicate_at_step_0_that_caps_robustness_at_0_is_a_located_error(tmp_path):
    t = _task(tmp_path, "param K = 20\nalways[0, K] z >= 0 and eventually[0, K] z >= 1\n")
    r = invoke("train", t, "--out", tmp_path / "run", "--engine", "torch")
    assert r.exit_code == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"{tmp_path / 's.stl'}:2:14: error: no controller can satisfy the spec from "
                               "training state 0 (z = 0, v = 0, p = 0): `z >= 0` at step 0 reads only the "
                               "initial state and caps the robustness at 0"), lines[0]
    assert not (tmp_path / "run" / "controller.pt").exists()


def test_a_state_no_action_changes_caps_robustness_at_a_later_step(tmp_path):
    # p reaches 2 at step 20: `always p <= 1` is violated by 1 whatever the controller does
    t = _task(tmp_path, "param K = 20\nalways[0, K] (p <= 1) and eventually[0, K] z >= 0.5\n")
    r = invoke("train", t, "--out", tmp_path / "run", "--engine", "torch")
    assert r.exit_code == 1
    assert "`p <= 1` at step 20 reads only states that no action changes and caps the robustness at -1" \
        in r.stderr, r.stderr


def test_satisfiable_specs_train_as_before(tmp_path):
    t = _task(tmp_path, "param K = 20\nalways[0, K] (p <= 3) and eventually[0, K] z >= 0.5\n")
    r = invoke("train", t, "--out", tmp_path / "run", "--engine", "torch", "--max-iterations", "2")
    assert r.exit_code in (0, 2) and "no controller can satisfy" not in r.stderr, r.stderr


def test_with_noise_it_is_a_warning_and_training_goes_on(tmp_path):
    t = _task(tmp_path, "param K = 20\nalways[0, K] z >= 0 and eventually[0, K] z >= 1\n",
              extra="[noise]\nprocess = { z = 0.01 }\n")
    r = invoke("train", t, "--out", tmp_path / "run", "--engine", "torch", "--max-iterations", "2")
    assert r.exit_code in (0, 2), r.stderr
    assert "warning: no controller can satisfy the spec from training state 0" in r.stderr
    assert (tmp_path / "run" / "controller.pt").exists()


def test_every_shipped_task_is_satisfiable_by_this_bound():
    for path in sorted(glob.glob(str(ROOT / "specs" / "**" / "task.toml"), recursive=True)):
        task = load_task(path)
        S0 = task.train_states(0)
        free = influenced_states(task.dynamics())
        assert free == set(task.states), path  # no shipped state is beyond the actions' reach
        trajectories = S0[:, None, :].expand(-1, task.steps + 1, -1)
        assert check_satisfiable(task, task.compiled_spec(), free, trajectories, noisy=False) is None, path


# ------------------------------------------------------------------ the bound itself

def _splice(fixed: dict, other: dict) -> dict:
    """x from `fixed` throughout, y from `fixed` at step 0 and from `other` after it."""
    return {"x": list(fixed["x"]), "y": [fixed["y"][0]] + list(other["y"][1:])}


@settings(max_examples=300)
@given(S.formula_and_trace(batch=3))
def test_no_trajectory_beats_the_ceiling(ft):
    """Any y after step 0 (the free signal), x and y[0] fixed: the brute-force reference's
    robustness never exceeds the ceiling."""
    f, (tr, alt1, alt2) = ft
    cs = compile_spec(f)
    cap = float(ceiling(cs, NAMES, {"y"}, S.to_tensor([tr])).value[0])
    for alt in (alt1, alt2, tr):
        got = ref.rob(f, _splice(tr, alt), 0)
        assert got <= cap, (to_text(f), tr, alt, got, cap)


@settings(max_examples=100)
@given(S.formula_and_trace(batch=2, past=True))
def test_no_trajectory_beats_the_ceiling_with_past_operators(ft):
    f, (tr, alt) = ft
    cap = float(ceiling(compile_spec(f), NAMES, {"y"}, S.to_tensor([tr])).value[0])
    assert ref.rob(f, _splice(tr, alt), 0) <= cap, to_text(f)


@settings(max_examples=100)
@given(S.formula_and_trace(discrete=False))
def test_with_nothing_free_the_ceiling_is_the_robustness(ft):
    f, (tr,) = ft
    cs = compile_spec(f)
    x = S.to_tensor([tr])
    cap = ceiling(cs, NAMES, set(), x)
    assert float(cap.value[0]) == float(robustness(cs, x, NAMES)[0])


def test_the_capping_predicate_and_step_are_named():
    f = compile_spec(load_spec_formula("always[0, 3] (x >= 1) and eventually[0, 3] y >= 5"))
    x = torch.tensor([[[0.5, 0.0], [2.0, 0.0], [0.7, 0.0], [3.0, 0.0]]], dtype=torch.float64)
    cap = ceiling(f, NAMES, {"y"}, x)
    assert math.isclose(float(cap.value[0]), -0.5)
    assert f.predicate_text(int(cap.pred[0])) == "x >= 1" and int(cap.time[0]) == 0
    free_all = ceiling(f, NAMES, {"x", "y"}, x)  # x free too: only step 0 of x is read
    assert math.isclose(float(free_all.value[0]), -0.5) and int(free_all.time[0]) == 0


def load_spec_formula(text: str):
    from stlsynth.spec import parse_formula
    return parse_formula(text)
