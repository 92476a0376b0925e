"""No text of a model file becomes code: the kernels name states, actions and inputs by
position (`s0_`, `a1_`, `t7`) and hold only float literals (issue 15).

The generator used to write `f"{state}_ = s[{i}]"`, so a state name could inject code.  These
tests bypass validation (`model_construct`) to feed the generator hostile names directly.
"""

from __future__ import annotations

import io
import keyword
import re
import tokenize
from pathlib import Path

import pytest

from stlsynth.config import ModelConfig, load_model
from stlsynth.dynamics import Dynamics
from stlsynth.fast import build, codegen

ROOT = Path(__file__).resolve().parents[2]
HOSTILE = ["y\nimport os\nos.system('touch PWNED')\ndef _f():\n    z", "y z", "\uff58", "__import__",
           "myspeed", "theta_hostile", "lambda", "t0"]

# everything the generator itself writes: its own identifiers, positional ones, math/np calls
OWN = {"njit", "cache", "def", "rhs", "rhs_jac", "jac_chain", "s", "a", "out", "Fs", "Fa", "Js", "Ja",
       "Ks", "Ka", "j", "for", "in", "range", "if", "else", "abs", "math", "np", "True", "False"}
POSITIONAL = re.compile(r"[sa]\d+_|t\d+\Z")
MATH = {"sqrt", "exp", "log", "sin", "cos", "tan", "tanh", "floor", "ceil", "inf", "nan"}


def unchecked_model(states, actions=("a",), inputs=None) -> ModelConfig:
    """A model built without validation; every hostile state's derivative is a constant."""
    eqs = {s: ("u" if inputs else "a") if s == "x" else "1.5" for s in states}
    return ModelConfig.model_construct(
        name="hostile", dt=0.1, states=list(states), actions=list(actions), inputs=dict(inputs or {}),
        derivatives=eqs, update=None, integrator=ModelConfig.model_fields["integrator"].default,
        parameters={})


def identifiers(src: str) -> set[str]:
    toks = tokenize.generate_tokens(io.StringIO(src).readline)
    return {t.string for t in toks if t.type == tokenize.NAME}


def assert_only_generated_identifiers(src: str) -> None:
    stray = {n for n in identifiers(src) if n not in OWN and n not in MATH and not POSITIONAL.match(n)}
    assert not stray, stray


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_state_names_never_reach_the_source(name):
    dyn = Dynamics(unchecked_model([name, "x"], inputs={"u": "2*a"}))
    model_src = codegen.model_source(dyn)
    full = build.source(dyn)
    kernels = (Path(build.__file__).parent / build.KERNELS).read_text()
    generated = full.replace(kernels, "")  # the header and the model's part: all that varies
    assert generated != full and model_src in generated
    if len(name) > 2:  # short ones (`t0`) are also positional names; the identifier check covers them
        assert name not in generated
    assert_only_generated_identifiers(model_src)
    compile(full, "<kernels>", "exec")  # valid Python whatever the names


def test_hostile_action_and_input_names_never_reach_the_source():
    evil = "b\nimport os\nos.system('touch PWNED')\ndef _g():\n    c"
    dyn = Dynamics(unchecked_model(["x"], actions=[evil, "a"], inputs={"u": "2*a"}))
    src = build.source(dyn)
    assert "PWNED" not in src and "import os" not in src
    assert_only_generated_identifiers(codegen.model_source(dyn))


@pytest.mark.parametrize("model", sorted(p.name for p in (ROOT / "models").glob("*.toml")))
def test_shipped_models_generate_positional_source(model):
    cfg = load_model(ROOT / "models" / model)
    src = codegen.model_source(Dynamics(cfg))
    assert_only_generated_identifiers(src)
    names = set(cfg.states) | set(cfg.actions) | set(cfg.inputs) | set(cfg.parameters)
    # `s` and `a` are the kernel's own arguments, not the model's names
    assert not (names - OWN - MATH) & identifiers(src), (names - OWN - MATH) & identifiers(src)


def test_non_finite_constants_stay_valid_source():
    assert codegen._num(float("inf")) == "math.inf" and codegen._num(float("nan")) == "math.nan"
    assert eval(codegen._num(-float("inf")), {"math": __import__("math")}) == -float("inf")
    assert codegen._num(0.1) == "0.1"


def test_python_keywords_are_not_names():
    from stlsynth.spec.names import name_problem
    assert all(name_problem(k) for k in keyword.kwlist)


@pytest.mark.parametrize("code", [3, -1, "0\nimport os", 1.0, True, None])
def test_activation_code_is_a_checked_integer(code):
    """The header's ACTIVATION is one of build.ACTIVATIONS' integers; anything else is refused."""
    dyn = Dynamics(unchecked_model(["x"]))
    with pytest.raises(ValueError, match="activation code"):
        build.source(dyn, code)
    assert "ACTIVATION = 2\n" in build.source(dyn, build.ACTIVATIONS["softplus"])
