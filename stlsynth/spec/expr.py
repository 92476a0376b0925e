"""Arithmetic expressions over named signals, evaluated with any array library.

The same expression AST is used in predicates (`x - xf >= -1`) and, later, in model
equations.  `evaluate` is backend-agnostic: pass `MATH` for Python floats (constants,
interval bounds), or the torch backend for batched tensors.  Nothing here imports torch.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

from ..errors import StlsynthError
from .ast import BinOp, Call, Expr, Neg, Num, Var

#: function name -> (min arity, max arity or None for variadic)
FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "abs": (1, 1), "min": (2, None), "max": (2, None), "sqrt": (1, 1), "exp": (1, 1),
    "log": (1, 1), "sin": (1, 1), "cos": (1, 1), "tan": (1, 1), "tanh": (1, 1),
    "floor": (1, 1), "ceil": (1, 1), "atan2": (2, 2), "mod": (2, 2), "wrap": (1, 1),
    "sign": (1, 1), "clip": (3, 3),
}

#: built-in constants: a name the file defines or declares (or a model state) shadows them
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}

TWO_PI = 2.0 * math.pi


def _py_mod(a: float, b: float) -> float:
    """Floored modulo (the sign of b), as torch.remainder and numba's `%` compute it."""
    if b == 0:
        raise ZeroDivisionError("mod by zero")
    return float(a % b)


def _py_sign(a: float) -> float:
    return 1.0 if a > 0 else (-1.0 if a < 0 else (0.0 if a == 0 else a))


class Backend:
    """The operations an expression needs, for one array library."""

    def __init__(self, fns: Mapping[str, Callable[..., Any]], pow_: Callable[[Any, Any], Any]):
        self.fns = dict(fns)
        self.pow = pow_


def _math_fn(f):
    def wrapped(*args):
        try:
            return float(f(*args))
        except (ValueError, OverflowError) as exc:
            raise ArithmeticError(str(exc)) from None
    return wrapped


def _real_pow(a: float, b: float) -> float:
    if a < 0 and not float(b).is_integer():
        raise ArithmeticError("negative base with a fractional exponent")
    return float(a) ** b


MATH = Backend(
    {"abs": abs, "min": min, "max": max, "sqrt": _math_fn(math.sqrt), "exp": _math_fn(math.exp),
     "log": _math_fn(math.log), "sin": math.sin, "cos": math.cos, "tan": math.tan,
     "tanh": math.tanh, "floor": lambda v: float(math.floor(v)), "ceil": lambda v: float(math.ceil(v)),
     "atan2": math.atan2, "mod": _py_mod, "wrap": lambda a: math.pi - _py_mod(math.pi - a, TWO_PI),
     "sign": _py_sign, "clip": lambda x, lo, hi: min(max(x, lo), hi)},
    _math_fn(_real_pow),
)


def torch_backend():
    """Backend over torch tensors (imported lazily so `stlsynth check` never loads torch)."""
    import torch

    def reduce(f):
        def g(*args):
            like = next(a for a in args if isinstance(a, torch.Tensor))  # constants are folded
            args = [torch.as_tensor(a, dtype=like.dtype, device=like.device) for a in args]
            out = args[0]
            for a in args[1:]:
                out = f(out, a)
            return out
        return g

    def tensors(f):
        def g(*args):
            like = next(a for a in args if isinstance(a, torch.Tensor))
            return f(*(torch.as_tensor(a, dtype=like.dtype, device=like.device) for a in args))
        return g

    fns = {"abs": torch.abs, "min": reduce(torch.minimum), "max": reduce(torch.maximum),
           "sqrt": torch.sqrt, "exp": torch.exp, "log": torch.log, "sin": torch.sin,
           "cos": torch.cos, "tan": torch.tan, "tanh": torch.tanh, "floor": torch.floor,
           "ceil": torch.ceil, "atan2": tensors(torch.atan2), "mod": tensors(torch.remainder),
           "wrap": lambda a: math.pi - torch.remainder(math.pi - a, TWO_PI), "sign": torch.sign,
           "clip": tensors(lambda x, lo, hi: torch.minimum(torch.maximum(x, lo), hi))}
    return Backend(fns, torch.pow)


def evaluate(e: Expr, env: Mapping[str, Any], backend: Backend = MATH) -> Any:
    """Value of `e` with signal values from `env`."""
    if isinstance(e, Num):
        return e.value
    if isinstance(e, Var):
        return env[e.name]
    if isinstance(e, Neg):
        return -evaluate(e.arg, env, backend)
    if isinstance(e, BinOp):
        a = evaluate(e.left, env, backend)
        b = evaluate(e.right, env, backend)
        if e.op == "+":
            return a + b
        if e.op == "-":
            return a - b
        if e.op == "*":
            return a * b
        if e.op == "/":
            return a / b
        return backend.pow(a, b)
    if isinstance(e, Call):
        return backend.fns[e.fn](*(evaluate(a, env, backend) for a in e.args))
    raise TypeError(f"not an expression: {e!r}")


def constant_value(e: Expr) -> float:
    """Evaluate a constant expression with Python floats; arithmetic faults become located errors."""
    try:
        value = evaluate(e, {}, MATH)
    except ZeroDivisionError:
        raise StlsynthError("division by zero in a constant expression", span=e.span) from None
    except (ArithmeticError, ValueError, OverflowError):
        raise StlsynthError("invalid arithmetic in a constant expression (domain error or overflow)",
                            span=e.span) from None
    except KeyError as exc:
        raise StlsynthError(f"`{exc.args[0]}` is not a constant", span=e.span) from None
    if not math.isfinite(value):
        raise StlsynthError("constant expression is not finite", span=e.span)
    return float(value)


def variables(e: Expr) -> list[str]:
    """Signal names used in `e`, in order of first appearance."""
    out: list[str] = []

    def walk(x: Expr) -> None:
        if isinstance(x, Var):
            if x.name not in out:
                out.append(x.name)
        elif isinstance(x, Neg):
            walk(x.arg)
        elif isinstance(x, BinOp):
            walk(x.left)
            walk(x.right)
        elif isinstance(x, Call):
            for a in x.args:
                walk(a)

    walk(e)
    return out


def fold(e: Expr) -> Expr:
    """Replace every constant sub-expression by its value (keeps the outer span)."""
    if isinstance(e, (Num, Var)):
        return e
    if isinstance(e, Neg):
        arg = fold(e.arg)
        return Num(-arg.value, e.span) if isinstance(arg, Num) else Neg(arg, e.span)
    if isinstance(e, BinOp):
        left, right = fold(e.left), fold(e.right)
        new = BinOp(e.op, left, right, e.span)
        if isinstance(left, Num) and isinstance(right, Num):
            return Num(constant_value(new), e.span)
        return new
    if isinstance(e, Call):
        args = tuple(fold(a) for a in e.args)
        new = Call(e.fn, args, e.span)
        if all(isinstance(a, Num) for a in args):
            return Num(constant_value(new), e.span)
        return new
    raise TypeError(e)


def compile_expr(e: Expr, backend: Backend) -> Callable[[Mapping[str, Any]], Any]:
    """`e` as a tree of closures: evaluating it in a hot loop skips the AST dispatch."""
    if isinstance(e, Num):
        v = e.value
        return lambda env: v
    if isinstance(e, Var):
        name = e.name
        return lambda env: env[name]
    if isinstance(e, Neg):
        f = compile_expr(e.arg, backend)
        return lambda env: -f(env)
    if isinstance(e, BinOp):
        lf, rf = compile_expr(e.left, backend), compile_expr(e.right, backend)
        if e.op == "+":
            return lambda env: lf(env) + rf(env)
        if e.op == "-":
            return lambda env: lf(env) - rf(env)
        if e.op == "*":
            return lambda env: lf(env) * rf(env)
        if e.op == "/":
            return lambda env: lf(env) / rf(env)
        pw = backend.pow
        if isinstance(e.right, Num) and e.right.value == 2.0:
            return lambda env: (lambda x: x * x)(lf(env))
        return lambda env: pw(lf(env), rf(env))
    if isinstance(e, Call):
        fn = backend.fns[e.fn]
        args = [compile_expr(a, backend) for a in e.args]
        if len(args) == 1:
            a0 = args[0]
            return lambda env: fn(a0(env))
        return lambda env: fn(*(a(env) for a in args))
    raise TypeError(f"not an expression: {e!r}")
