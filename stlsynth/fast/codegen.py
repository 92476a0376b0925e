"""Model equations -> scalar Python source for numba: the right-hand side and its Jacobians.

The expressions are the ones the torch compiler uses (parsed once by `Dynamics`).  Code is
emitted in SSA form; derivatives come from forward-mode differentiation done *at generation
time* with sparse tangents: each temporary carries only the partials w.r.t. the states and
actions it actually depends on, so `rhs_jac` writes just the structurally nonzero entries of

    Fs[i, j] = d f_i / d s_j,    Fa[i, j] = d f_i / d a_j.

Exact derivatives (no finite differences); `abs`, `min`, `max` (and `clip`, which is
`min(max(x, lo), hi)`) take the derivative of the active branch (0 for abs at 0), `floor`, `ceil`
and `sign` have zero derivative, `mod(a, b)` has da - floor(a / b) db and `wrap(a)` da (away
from their jumps).

Only positional identifiers (`s0_`, `a1_`, `t7`), float literals and operators appear in the
source: no text of a model file ever becomes code.
"""

from __future__ import annotations

import math

from ..spec.ast import BinOp, Call, Expr, Neg, Num, Var


def _num(v: float) -> str:
    """A float literal (parameters and constants are validated finite; keep the source valid anyway)."""
    v = float(v)
    if math.isfinite(v):
        return repr(v)
    return "math.nan" if math.isnan(v) else ("math.inf" if v > 0 else "(-math.inf)")


class _Emitter:
    def __init__(self, tangents: bool):
        self.lines: list[str] = []
        self.n = 0
        self.tangents = tangents
        self._seen: dict[str, str] = {}  # common subexpressions (e.g. repeated cos(theta))

    def tmp(self, code: str) -> str:
        if code in self._seen:
            return self._seen[code]
        name = f"t{self.n}"
        self.n += 1
        self.lines.append(f"{name} = {code}")
        self._seen[code] = name
        return name

    # value, {independent index: tangent code}
    def expr(self, e: Expr, env: dict) -> tuple[str, dict]:
        T = self.tangents
        if isinstance(e, Num):
            return _num(e.value), {}
        if isinstance(e, Var):
            return env[e.name]
        if isinstance(e, Neg):
            a, da = self.expr(e.arg, env)
            return self.tmp(f"-{a}"), ({j: self.tmp(f"-{d}") for j, d in da.items()} if T else {})
        if isinstance(e, BinOp):
            a, da = self.expr(e.left, env)
            b, db = self.expr(e.right, env)
            op = e.op
            if op in "+-":
                v = self.tmp(f"{a} {op} {b}")
                if not T:
                    return v, {}
                out = {}
                for j in set(da) | set(db):
                    if j in da and j in db:
                        out[j] = self.tmp(f"{da[j]} {op} {db[j]}")
                    elif j in da:
                        out[j] = da[j]
                    else:
                        out[j] = db[j] if op == "+" else self.tmp(f"-{db[j]}")
                return v, out
            if op == "*":
                v = self.tmp(f"{a} * {b}")
                if not T:
                    return v, {}
                out = {}
                for j in set(da) | set(db):
                    terms = ([f"{da[j]} * {b}"] if j in da else []) + ([f"{a} * {db[j]}"] if j in db else [])
                    out[j] = self.tmp(" + ".join(terms))
                return v, out
            if op == "/":
                v = self.tmp(f"{a} / {b}")
                if not T:
                    return v, {}
                out = {}
                for j in set(da) | set(db):
                    num = da.get(j, "0.0")
                    out[j] = self.tmp(f"({num} - {v} * {db[j]}) / {b}" if j in db else f"{num} / {b}")
                return v, out
            # power
            if isinstance(e.right, Num):
                c = e.right.value
                v = self.tmp(f"{a} * {a}" if c == 2.0 else f"{a} ** {_num(c)}")
                if not T or not da:
                    return v, {}
                dv = self.tmp(f"{_num(2.0)} * {a}" if c == 2.0 else f"{_num(c)} * {a} ** {_num(c - 1)}")
                return v, {j: self.tmp(f"{dv} * {d}") for j, d in da.items()}
            v = self.tmp(f"{a} ** {b}")
            if not T:
                return v, {}
            out = {}
            for j in set(da) | set(db):
                terms = ([f"{db[j]} * math.log({a})"] if j in db else []) + \
                        ([f"{b} * {da[j]} / {a}"] if j in da else [])
                out[j] = self.tmp(f"{v} * ({' + '.join(terms)})")
            return v, out
        if isinstance(e, Call) and e.fn == "clip":
            x, lo, hi = e.args
            return self.expr(Call("min", (Call("max", (x, lo)), hi)), env)
        if isinstance(e, Call) and e.fn in ("atan2", "mod"):
            return self._binary_call(e.fn, *(self.expr(x, env) for x in e.args))
        if isinstance(e, Call):
            args = [self.expr(x, env) for x in e.args]
            fn = e.fn
            if fn in ("min", "max"):
                (a, da) = args[0]
                for (b, db) in args[1:]:
                    cmp = "<=" if fn == "min" else ">="
                    v = self.tmp(f"{a} if {a} {cmp} {b} else {b}")
                    if T:
                        da = {j: self.tmp(f"{da.get(j, '0.0')} if {a} {cmp} {b} else {db.get(j, '0.0')}")
                              for j in set(da) | set(db)}
                    a = v
                return a, (da if T else {})
            (a, da), = args
            if fn == "abs":
                v = self.tmp(f"abs({a})")
                if not T or not da:
                    return v, {}
                sg = self.tmp(f"1.0 if {a} > 0.0 else (-1.0 if {a} < 0.0 else 0.0)")
                return v, {j: self.tmp(f"{sg} * {d}") for j, d in da.items()}
            if fn in ("floor", "ceil", "sign"):
                return self.tmp(f"np.{fn}({a})"), {}
            if fn == "wrap":  # pi - mod(pi - a, 2 pi), as torch computes it
                v = self.tmp(f"math.pi - (math.pi - {a}) % {_num(2.0 * math.pi)}")
                return v, (dict(da) if T else {})
            v = self.tmp(f"math.{fn}({a})")
            if not T or not da:
                return v, {}
            deriv = {"sqrt": f"0.5 / {v}", "exp": v, "log": f"1.0 / {a}", "sin": f"math.cos({a})",
                     "cos": f"-math.sin({a})", "tan": f"1.0 + {v} * {v}", "tanh": f"1.0 - {v} * {v}"}[fn]
            dv = self.tmp(deriv)
            return v, {j: self.tmp(f"{dv} * {d}") for j, d in da.items()}
        raise TypeError(f"not an expression: {e!r}")

    def _binary_call(self, fn: str, left, right) -> tuple[str, dict]:
        (a, da), (b, db) = left, right
        if fn == "mod":
            v = self.tmp(f"{a} % {b}")  # numba's float % is floored, as torch.remainder
            if not self.tangents:
                return v, {}
            q = self.tmp(f"math.floor({a} / {b})") if db else None
            out = {}
            for j in set(da) | set(db):
                out[j] = (self.tmp(f"{da[j]} - {q} * {db[j]}") if j in da and j in db else
                          da[j] if j in da else self.tmp(f"-{q} * {db[j]}"))
            return v, out
        v = self.tmp(f"math.atan2({a}, {b})")  # d atan2(y, x) = (x dy - y dx) / (x^2 + y^2)
        if not self.tangents:
            return v, {}
        r2 = self.tmp(f"{a} * {a} + {b} * {b}")
        out = {}
        for j in set(da) | set(db):
            terms = ([f"{b} * {da[j]}"] if j in da else []) + ([f"- {a} * {db[j]}"] if j in db else [])
            out[j] = self.tmp(f"({' '.join(terms)}) / {r2}")
        return v, out


def _body(dynamics, tangents: bool) -> tuple[list[str], list[tuple[str, dict]]]:
    em = _Emitter(tangents)
    n = len(dynamics.states)
    env: dict = {}
    # positional identifiers: the user's names are keys of `env`, never text of the source
    for i, s in enumerate(dynamics.states):
        em.lines.append(f"s{i}_ = s[{i}]")
        env[s] = (f"s{i}_", {i: "1.0"} if tangents else {})
    for i, a in enumerate(dynamics.actions):
        em.lines.append(f"a{i}_ = a[{i}]")
        env[a] = (f"a{i}_", {n + i: "1.0"} if tangents else {})
    for name, e in dynamics.input_exprs:
        env[name] = em.expr(e, env)
    outs = [em.expr(e, env) for e in dynamics.equation_exprs]
    return em.lines, outs


def _chain(n: int, m: int, pattern: list[set[int]]) -> list[str]:
    """`jac_chain(Fs, Fa, Js, Ja, Ks, Ka)`: Ks = Fs Js, Ka = Fs Ja + Fa over Fs's structural
    nonzeros only (the sub-step Jacobian chain, O(nnz n) instead of O(n^3))."""
    src = ["@njit(cache=True)", "def jac_chain(Fs, Fa, Js, Ja, Ks, Ka):"]
    for i in range(n):
        cols = sorted(j for j in pattern[i] if j < n)
        acts = sorted(j - n for j in pattern[i] if j >= n)
        s_terms = " + ".join(f"Fs[{i}, {l}] * Js[{l}, j]" for l in cols) or "0.0"
        a_terms = " + ".join(f"Fs[{i}, {l}] * Ja[{l}, j]" for l in cols)
        src.append(f"    for j in range({n}):")
        src.append(f"        Ks[{i}, j] = {s_terms}")
        src.append(f"    for j in range({m}):")
        fa = " + ".join([f"Fa[{i}, j]"] if acts else [])
        src.append(f"        Ka[{i}, j] = {' + '.join(t for t in (fa, a_terms) if t) or '0.0'}")
    return src


def model_source(dynamics) -> str:
    """Source defining `rhs(s, a, out)`, `rhs_jac(s, a, out, Fs, Fa)` (Fs, Fa pre-zeroed) and
    `jac_chain` (the Jacobian chain rule specialised to the sparsity of Fs)."""
    n = len(dynamics.states)
    lines, outs = _body(dynamics, tangents=False)
    src = ["@njit(cache=True)", "def rhs(s, a, out):"]
    src += [f"    {l}" for l in lines]
    src += [f"    out[{i}] = {v}" for i, (v, _) in enumerate(outs)]
    src += ["", "", "@njit(cache=True)", "def rhs_jac(s, a, out, Fs, Fa):"]
    lines, outs = _body(dynamics, tangents=True)
    src += [f"    {l}" for l in lines]
    for i, (v, d) in enumerate(outs):
        src.append(f"    out[{i}] = {v}")
        for j in sorted(d):
            target = f"Fs[{i}, {j}]" if j < n else f"Fa[{i}, {j - n}]"
            src.append(f"    {target} = {d[j]}")
    src += ["", ""] + _chain(n, len(dynamics.actions), [set(d) for _, d in outs])
    return "\n".join(src) + "\n"
