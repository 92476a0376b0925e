"""Built-in constants (pi, e) and the functions atan2, mod, wrap, sign, clip: in specs (constant
folding, torch, the compiled evaluator, the brute-force reference) and in models (torch step, and
the generated scalar code with its forward-mode derivatives)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stlsynth.config import ModelConfig
from stlsynth.dynamics import Dynamics
from stlsynth.errors import StlsynthError
from stlsynth.spec import ast as A
from stlsynth.spec import parse_expression, parse_formula, parse_spec
from stlsynth.spec.expr import MATH, evaluate, fold, torch_backend
from stlsynth.semantics import compile_spec, critical, robustness_signal

from . import reference as ref

F64 = torch.float64


def test_pi_and_e_are_built_in():
    assert parse_formula("x > pi").rhs == A.Num(math.pi)
    assert parse_formula("x > 2*e").rhs == A.Num(2 * math.e)
    assert parse_spec("param T = floor(10*pi)\nalways[0, T] x > 0").formula.b == 31


def test_definitions_and_declarations_shadow_the_constants():
    assert parse_spec("param pi = 3\nx > pi").formula.rhs == A.Num(3.0)
    assert parse_spec("let e = x * 2\ne > 1").formula.lhs == A.BinOp("*", A.Var("x"), A.Num(2.0))
    assert parse_spec("signal e, x\nx > e").formula.rhs == A.Var("e")
    assert parse_spec("x > e", signals=["x", "e"]).formula.rhs == A.Var("e")  # a model state e
    assert parse_expression("e + pi", names={"e"}) == A.BinOp("+", A.Var("e"), A.Num(math.pi))


@pytest.mark.parametrize("text, want", [
    ("atan2(1, -1)", math.atan2(1, -1)),
    ("mod(-7, 3)", 2.0),
    ("mod(7, -3)", -2.0),
    ("mod(7.5, 2)", 1.5),
    ("wrap(pi)", math.pi),
    ("wrap(-pi)", math.pi),          # (-pi, pi]
    ("wrap(3*pi/2)", -math.pi / 2),
    ("wrap(0.5)", 0.5),
    ("sign(-3)", -1.0), ("sign(0)", 0.0), ("sign(2.5)", 1.0),
    ("clip(5, 0, 1)", 1.0), ("clip(-5, 0, 1)", 0.0), ("clip(0.25, 0, 1)", 0.25),
])
def test_constant_folding(text, want):
    e = fold(parse_expression(text))
    assert isinstance(e, A.Num) and e.value == pytest.approx(want, abs=1e-15)


def test_mod_by_zero_in_a_constant_is_located():
    with pytest.raises(StlsynthError, match="division by zero"):
        parse_spec("x > mod(3, 0)")


@pytest.mark.parametrize("text, col, fragment", [
    ("atan2(x) > 0", 1, "`atan2` takes 2 argument(s), got 1"),
    ("clip(x, 0) > 0", 1, "`clip` takes 3 argument(s), got 2"),
    ("sign(x, y) > 0", 1, "`sign` takes 1 argument(s), got 2"),
])
def test_arity_errors_are_located(text, col, fragment):
    with pytest.raises(StlsynthError) as info:
        parse_spec(text, "spec.stl")
    head = str(info.value).splitlines()[0]
    assert head.startswith(f"spec.stl:1:{col}: error: ") and fragment in head, head


# ------------------------------------------------------------------- fitting hints

def test_undefined_constant_in_an_interval_suggests_a_param():
    with pytest.raises(StlsynthError) as info:
        parse_spec("always[0, T] x > 0")
    assert "define one with `param T = ...`" in info.value.hint


def test_undefined_name_against_a_models_states_suggests_a_param():
    with pytest.raises(StlsynthError) as info:
        parse_spec("x > R", signals=["x", "y"])
    assert "unknown name `R`" in info.value.message
    assert "param R" in info.value.hint and "signal" not in info.value.hint


def test_undefined_name_in_a_model_equation_points_at_parameters():
    with pytest.raises(StlsynthError) as info:
        Dynamics(ModelConfig(name="m", dt=0.1, states=["x"], actions=["u"],
                             derivatives={"x": "g * u"}))
    assert "[parameters]" in (info.value.hint or "")


# ------------------------------------------------------------------- backends

EXPRS = ["atan2(y, x)", "mod(x, 1.5)", "mod(x, y)", "wrap(3*x)", "sign(x - y)", "clip(x, -0.5, y)",
         "atan2(y - 1, x*x + 0.1) + pi"]


@pytest.mark.parametrize("text", EXPRS)
def test_torch_equals_python(text):
    e = parse_expression(text)
    g = torch.Generator().manual_seed(0)
    xs, ys = 4 * torch.rand(50, generator=g, dtype=F64) - 2, 4 * torch.rand(50, generator=g, dtype=F64) - 2
    xs[:3] = torch.tensor([0.0, -1.5, 1.5], dtype=F64)
    got = evaluate(e, {"x": xs, "y": ys}, torch_backend())
    for i in range(50):
        env = {"x": float(xs[i]), "y": float(ys[i])}
        want = evaluate(e, env, MATH)
        assert float(got[i]) == pytest.approx(want, abs=1e-14), (text, env)
        trace = {"x": [env["x"]], "y": [env["y"]]}
        assert ref.expr_value(e, trace, 0) == pytest.approx(want, abs=1e-14)


@pytest.mark.parametrize("text", EXPRS)
def test_compiled_spec_evaluator(text):
    pytest.importorskip("numba")
    from stlsynth.fast.spec_engine import FastCritical
    cs = compile_spec(parse_formula(f"always[0, 30] ({text} >= 0.1) or eventually[0, 30] ({text} <= -1)"))
    g = torch.Generator().manual_seed(1)
    X = 4 * torch.rand(8, 31, 2, generator=g, dtype=F64) - 2
    v, p, t = FastCritical(cs, ["x", "y"])(X.numpy())
    want = critical(cs, X, ["x", "y"])
    np.testing.assert_allclose(v, want.value.numpy(), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(t, want.time.numpy())


def test_spec_with_functions_matches_reference():
    f = parse_formula("eventually[0, 3] (abs(wrap(x - pi)) < 1 and clip(y, 0, 1) >= sign(x) * 0.5)")
    tr = {"x": [0.1, 3.0, -2.9, 6.5], "y": [0.2, 2.0, -1.0, 0.7]}
    X = torch.tensor([list(zip(tr["x"], tr["y"]))], dtype=F64)
    got = robustness_signal(compile_spec(f), X, ["x", "y"])[0].tolist()
    assert got == pytest.approx(ref.rob_signal(f, tr, 1), abs=1e-14)


# ---------------------------------------------------------- models: torch and codegen

MODEL = ModelConfig(
    name="fns", dt=0.1, states=["px", "py", "th"], actions=["u", "w"],
    inputs={"v": "clip(u, -1, 2)", "heading": "wrap(th + w)"},
    derivatives={"px": "v*cos(heading) + 0.1*sign(px)",
                 "py": "v*sin(heading) + 0.2*mod(px, 1.3)",
                 "th": "atan2(py - 1, px + 2) - th + mod(py, px + 5) / pi"},
    parameters={})


def _generated(dyn):
    """The generated source, executed as plain Python (numba's decorator is the identity)."""
    from stlsynth.fast.codegen import model_source
    ns = {"njit": lambda **kw: (lambda f: f), "math": math, "np": np}
    exec(compile(model_source(dyn), "<model>", "exec"), ns)  # our generated code, not user text
    return ns


def test_model_step_uses_the_functions():
    dyn = Dynamics(MODEL)
    s = torch.tensor([[0.5, -0.3, 3.0]], dtype=F64)
    a = torch.tensor([[5.0, 0.4]], dtype=F64)
    d = [float(c) for c in dyn._rhs(list(s.unbind(1)), list(a.unbind(1)))]
    heading = math.pi - (math.pi - 3.4) % (2 * math.pi)
    assert d[0] == pytest.approx(2 * math.cos(heading) + 0.1)
    assert d[1] == pytest.approx(2 * math.sin(heading) + 0.2 * (0.5 % 1.3))
    assert d[2] == pytest.approx(math.atan2(-1.3, 2.5) - 3.0 + ((-0.3) % 5.5) / math.pi)


@pytest.mark.parametrize("seed", range(6))
def test_generated_code_and_derivatives(seed):
    dyn = Dynamics(MODEL)
    ns = _generated(dyn)
    g = torch.Generator().manual_seed(seed)
    s = (3 * torch.rand(3, generator=g, dtype=F64) - 1.5)
    a = (4 * torch.rand(2, generator=g, dtype=F64) - 2)
    out = np.empty(3)
    ns["rhs"](s.numpy(), a.numpy(), out)

    def f(sv, av):
        return torch.stack([torch.as_tensor(c, dtype=F64).reshape(()) for c in
                            dyn._rhs(list(sv.reshape(1, 3).unbind(1)), list(av.reshape(1, 2).unbind(1)))])

    np.testing.assert_allclose(out, f(s, a).numpy(), rtol=0, atol=1e-14)
    Fs, Fa, out2 = np.zeros((3, 3)), np.zeros((3, 2)), np.empty(3)
    ns["rhs_jac"](s.numpy(), a.numpy(), out2, Fs, Fa)
    Js, Ja = torch.autograd.functional.jacobian(f, (s, a))
    np.testing.assert_allclose(Fs, Js.numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Fa, Ja.numpy(), rtol=1e-12, atol=1e-12)


def test_generated_code_compiles_with_numba():
    numba = pytest.importorskip("numba")
    from stlsynth.fast.codegen import model_source
    dyn = Dynamics(MODEL)
    ns = {"njit": lambda **kw: numba.njit, "math": math, "np": np}
    exec(compile(model_source(dyn), "<model>", "exec"), ns)
    s, a = np.array([0.5, -0.3, 3.0]), np.array([5.0, 0.4])
    out, plain = np.empty(3), np.empty(3)
    ns["rhs"](s, a, out)
    _generated(dyn)["rhs"](s, a, plain)
    np.testing.assert_array_equal(out, plain)  # numba's % and sign are Python's
