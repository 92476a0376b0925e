"""DT-STL robustness over batched traces: one traversal, any min/max algebra.

Conventions (see README, "Semantics"):

* traces are `[batch, time, signal]`; the robustness *signal* of a sub-formula of horizon h on a
  trace of T steps is `[batch, T - h]`: it is defined at every k whose window lies inside the trace.
  Nothing is padded: a trace shorter than horizon + 1 steps is an error.
* intervals are in steps, both ends inclusive.
* `p until[a,b] q` at k = max_{k' in [k+a, k+b]} min(q(k'), min_{k'' in [k, k')} p(k'')), the empty
  min being +inf (k'' < k', so p need not hold at k').  Release is its dual.
* past operators read k' in [k-b, k-a]; steps before 0 do not exist: they are padded with the
  identity of the reduction (-inf for once, +inf for historically), whose time loses every tie,
  and a node at k < a (an empty window) is that identity.  `p since[a,b] q` at k =
  max_{k' in [k-b, k-a], k' >= 0} min(q(k'), min_{k'' in (k', k]} p(k'')); trigger is its dual.

Windowed reductions are balanced binary trees over the window, computed for all k at once by
halving (O(T log w) time, O(T) memory per level, no loop over time).  Timed until is
`G[0,a-1] p and shift_a(U_w)` where `U_w(j) = max_{k' in [j, j+w)} min(q(k'), min p[j, k'))` is
the composition of the clamp maps `u -> max(q_j, min(p_j, u))` over a window, again a balanced
tree (composition is associative), so until costs O(T log w) too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch

from ..errors import StlsynthError
from ..spec.expr import evaluate as eval_expr, torch_backend
from ..spec import ast as A
from ..spec.parser import Spec
from ..spec.printer import formula as formula_text
from ..spec.rewrite import evaluation_form, horizon, predicates, signals
from .algebra import Prefix, Tracked, algebra as make_algebra


# ------------------------------------------------------------------ signal helpers

def tslice(sig, start: int, length: int):
    """`sig[:, start:start+length]` for a tensor or any (nested) tuple of tensors."""
    if isinstance(sig, torch.Tensor):
        return sig[:, start:start + length]
    items = [tslice(s, start, length) for s in sig]
    return type(sig)(*items) if isinstance(sig, Tracked) else tuple(items)


def tlen(sig) -> int:
    return sig.shape[1] if isinstance(sig, torch.Tensor) else tlen(sig[0])


def reduce_list(items: Sequence, op: Callable) -> object:
    """Balanced binary tree of `op` over same-time operands, truncated to the shortest."""
    length = min(tlen(s) for s in items)
    items = [tslice(s, 0, length) for s in items]
    while len(items) > 1:
        nxt = [op(items[i], items[i + 1]) for i in range(0, len(items) - 1, 2)]
        if len(items) % 2:
            nxt.append(items[-1])
        items = nxt
    return items[0]


def reduce_window(sig, n: int, op: Callable, idempotent: bool = False):
    """out[k] = op-reduction of sig[k .. k+n-1], for k = 0 .. len-n, as a balanced tree.

    Non-idempotent ops get the halving tree W_n[k] = op(W_ceil(n/2)[k], W_floor(n/2)[k+ceil(n/2)]),
    the same depth-ceil(log2 n) tree at every k.  Idempotent ops (exact min/max) may overlap two
    power-of-two windows instead, which needs half the operations.
    """
    length = tlen(sig)
    out_len = length - n + 1
    if n == 1:
        return sig
    if idempotent:
        width, cur = 1, sig
        while 2 * width <= n:
            cur = op(tslice(cur, 0, tlen(cur) - width), tslice(cur, width, tlen(cur) - width))
            width *= 2
        if width == n:
            return tslice(cur, 0, out_len)
        return op(tslice(cur, 0, out_len), tslice(cur, n - width, out_len))
    memo = {1: sig}

    def window(m: int):
        if m not in memo:
            left, right = m - m // 2, m // 2
            wl, wr = window(left), window(right)
            memo[m] = op(tslice(wl, 0, length - m + 1), tslice(wr, left, length - m + 1))
        return memo[m]

    return window(n)


#: windows are fused (unfolded into [batch, out, n] and reduced in one kernel) up to this many
#: elements; larger ones use the tree, which has the same value and O(T) memory per level
FUSE_LIMIT = 1 << 22


def _reduce_list(alg, items: list, kind: str):
    """n-ary meet/join: the algebra's fused reduction when it has one, else a balanced tree."""
    fused = getattr(alg, f"{kind}_many", None)
    if fused is None or len(items) < 3:
        return reduce_list(items, getattr(alg, kind))
    return fused(torch.stack(items, dim=-1))  # operands share the time range they were asked for


def _reduce_window(alg, sig, n: int, kind: str):
    """out[k] = meet/join of sig[k .. k+n-1]: fused where the algebra allows and memory is small."""
    fused = getattr(alg, f"{kind}_many", None)
    out_len = tlen(sig) - n + 1
    if fused is not None and n > 2 and sig.shape[0] * out_len * n <= FUSE_LIMIT:
        return fused(sig.unfold(1, n, 1))
    return reduce_window(sig, n, getattr(alg, kind), alg.idempotent)


# ------------------------------------------------------------------------- compile

@dataclass(frozen=True)
class CompiledSpec:
    """A formula ready to evaluate: positive normal form, constants folded, predicates numbered.

    `source` is the formula as written (its horizon decides the required trace length);
    `formula` is what the traversal evaluates; `predicates[i]` is the predicate with id i.
    """

    source: A.Formula
    formula: A.Formula
    predicates: tuple[A.Pred, ...]
    horizon: int
    signals: tuple[str, ...]
    past: bool = False  # has past operators, so robustness signals may be +-inf inside

    def predicate_text(self, pred_id: int) -> str:
        """The predicate in the user's terms: `not (x in [3, 7])` is reported as `x < 3` or `x > 7`."""
        if pred_id < 0:
            return "true" if self.formula == A.Const(True) else "false"
        return formula_text(self.predicates[pred_id], digits=12)

    def predicate_line(self, pred_id: int) -> int | None:
        """The source line the predicate came from (its `let` definition when inlined)."""
        if pred_id < 0 or self.predicates[pred_id].span is None:
            return None
        return self.predicates[pred_id].span.line

    def predicate_value(self, pred_id: int, env: dict) -> torch.Tensor:
        """Robustness of predicate `pred_id` on signal values `env` (differentiable)."""
        return _pred_value(self.predicates[pred_id], env)


def compile_spec(spec: Spec | A.Formula) -> CompiledSpec:
    source = spec.formula if isinstance(spec, Spec) else spec
    f = evaluation_form(source)
    return CompiledSpec(source, f, tuple(predicates(f)), horizon(source), tuple(signals(source)),
                        _has_past(f))


def _has_past(f: A.Formula) -> bool:
    stack = [f]
    while stack:
        g = stack.pop()
        if isinstance(g, A.PAST):
            return True
        stack.extend(A.children(g))
    return False


def _pred_value(p: A.Pred, env: dict) -> torch.Tensor:
    backend = torch_backend()
    lhs, rhs = eval_expr(p.lhs, env, backend), eval_expr(p.rhs, env, backend)
    value = lhs - rhs if p.op in (">=", ">") else rhs - lhs
    like = next(iter(env.values()))
    return torch.as_tensor(value, dtype=like.dtype, device=like.device).expand(like.shape)


# ----------------------------------------------------------------------- traversal

def _operands(f, alg, kind: str) -> tuple:
    """The arguments of an and/or; nested ones of the same kind are flattened into one n-ary node
    when the algebra has a fused (hence associative) reduction -- same value, fewer kernels."""
    if getattr(alg, f"{kind}_many", None) is None:
        return f.args
    out = []
    for a in f.args:
        out.extend(_operands(a, alg, kind) if type(a) is type(f) else (a,))
    return tuple(out)


def _evaluate(f: A.Formula, env: dict, alg, counter: list[int], lo: int, n: int):
    """The robustness signal of `f` at the n times lo .. lo+n-1 (only what the caller needs:
    `eventually[1100, 1500] p` evaluates p on 401 steps, not on the whole trace)."""
    if isinstance(f, A.Pred):
        pid = counter[0]
        counter[0] += 1
        return alg.leaf(_pred_value(f, {k: v[:, lo:lo + n] for k, v in env.items()}), pid, lo)
    if isinstance(f, A.Const):  # the whole formula folded, or under a past operator
        return _identity(alg, env, float("inf") if f.value else float("-inf"), n, lo)
    if isinstance(f, (A.And, A.Or)):
        kind = "meet" if isinstance(f, A.And) else "join"
        return _reduce_list(alg, [_evaluate(a, env, alg, counter, lo, n) for a in _operands(f, alg, kind)], kind)
    if isinstance(f, (A.Always, A.Eventually)):
        kind = "meet" if isinstance(f, A.Always) else "join"
        w = f.b - f.a + 1
        return _reduce_window(alg, _evaluate(f.arg, env, alg, counter, lo + f.a, n + w - 1), w, kind)
    if isinstance(f, (A.Until, A.Release)):
        p = _evaluate(f.left, env, alg, counter, lo, n + f.b)
        q = _evaluate(f.right, env, alg, counter, lo, n + f.b)
        # until: inner = meet, outer = join; release: the dual.
        inner, outer = (alg.meet, alg.join) if isinstance(f, A.Until) else (alg.join, alg.meet)
        if getattr(alg, "literal_until", False):
            return _until_literal(p, q, f.a, f.b, inner, outer)
        pairs = (q, p)

        def compose(x, y):  # (f_x o f_y) for clamp maps f(u) = outer(alpha, inner(beta, u))
            return outer(x[0], inner(x[1], y[0])), inner(x[1], y[1])

        u = tslice(reduce_window(pairs, f.b - f.a + 1, compose)[0], f.a, n)
        if f.a == 0:
            return u
        prefix = reduce_window(p, f.a, inner, alg.idempotent)
        return inner(tslice(prefix, 0, n), u)
    if isinstance(f, (A.Once, A.Historically)):
        return _past_unary(f, env, alg, counter, lo, n)
    if isinstance(f, (A.Since, A.Trigger)):
        return _since(f, env, alg, counter, lo, n)
    raise TypeError(f"unexpected node in positive normal form: {type(f).__name__}")


#: the time of the padding before step 0: later than any step, so it never wins a tie
_NO_TIME = 1 << 62


def _tcat(parts: list):
    """Concatenate signals (tensors or Tracked) along time."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts, dim=1)
    return type(parts[0])(*(torch.cat([p[i] for p in parts], dim=1) for i in range(len(parts[0]))))


def _identity(alg, env: dict, value: float, length: int, start: int):
    """`length` steps of the constant `value` (no predicate), at times start, start + 1, ..."""
    like = next(iter(env.values()))[:, :1].expand(-1, length)
    return alg.leaf(torch.full_like(like, value), -1, start)


def _before_zero(f, env: dict, alg, counter: list[int], lo: int, need_lo: int, need_hi: int,
                 child, pad: float):
    """`child` on the times need_lo .. need_hi, the steps before 0 padded with `pad`."""
    real_lo = max(0, need_lo)
    if need_hi < real_lo:  # nothing exists: skip the child but keep the predicate numbering
        counter[0] += len(predicates(child))
        return _identity(alg, env, pad, need_hi - need_lo + 1, _NO_TIME)
    sig = _evaluate(child, env, alg, counter, real_lo, need_hi - real_lo + 1)
    if real_lo > need_lo:
        sig = _tcat([_identity(alg, env, pad, real_lo - need_lo, _NO_TIME), sig])
    return sig


def _empty_windows(f, env: dict, alg, out, lo: int, n: int, value: float):
    """At k < a the window [k-b, k-a] is empty: the node is `value` there (no predicate, time k)."""
    empty = min(n, max(0, f.a - lo))
    if not empty:
        return out
    return _tcat([_identity(alg, env, value, empty, lo), tslice(out, empty, n - empty)])


def _past_unary(f, env: dict, alg, counter: list[int], lo: int, n: int):
    """once / historically at lo .. lo+n-1: a window over the child on [k-b, k-a]."""
    once = isinstance(f, A.Once)
    kind, ident = ("join", float("-inf")) if once else ("meet", float("inf"))
    sig = _before_zero(f, env, alg, counter, lo, lo - f.b, lo + n - 1 - f.a, f.arg, ident)
    out = _reduce_window(alg, sig, f.b - f.a + 1, kind)
    return _empty_windows(f, env, alg, out, lo, n, ident)


def _since(f, env: dict, alg, counter: list[int], lo: int, n: int):
    """since / trigger at lo .. lo+n-1, as the table brackets it, one vectorised step per offset:
    out[k] = outer_{d in [a, b]} inner(q[k-d], inner_{k'' in (k-d, k]} p[k''])."""
    since = isinstance(f, A.Since)
    inner, outer = (alg.meet, alg.join) if since else (alg.join, alg.meet)
    inf = float("inf")
    p = _before_zero(f, env, alg, counter, lo, lo - f.b, lo + n - 1, f.left, inf if since else -inf)
    q = _before_zero(f, env, alg, counter, lo, lo - f.b, lo + n - 1 - f.a, f.right,
                     -inf if since else inf)
    best = run = None
    for d in range(f.b + 1):  # index i + b - d of the padded signals is time lo + i - d
        if d >= f.a:
            qd = tslice(q, f.b - d, n)
            cand = qd if run is None else inner(qd, run)
            best = cand if best is None else outer(best, cand)
        if d < f.b:
            pd = tslice(p, f.b - d, n)
            run = pd if run is None else inner(run, pd)
    return _empty_windows(f, env, alg, best, lo, n, -inf if since else inf)


def _until_literal(p, q, a: int, b: int, inner, outer):
    """Until/release exactly as the table brackets it, in O(b) vectorised steps:
    out[k] = outer_{d in [a, b]} inner(q[k+d], inner_{k'' in [k, k+d)} p[k'']).

    For algebras whose meet and join do not distribute over each other (the critical algebra's
    tie-breaking), so the clamp-map composition would pick a different one of two tied values.
    """
    out_len = min(tlen(p), tlen(q)) - b
    run = None if a == 0 else tslice(reduce_window(p, a, inner, True), 0, out_len)  # p over [k, k+a)
    best = None
    for d in range(a, b + 1):
        qd = tslice(q, d, out_len)
        cand = qd if run is None else inner(qd, run)
        best = cand if best is None else outer(best, cand)
        if d < b:
            pd = tslice(p, d, out_len)
            run = pd if run is None else inner(run, pd)
    return best


def _env(cs: CompiledSpec, traces: torch.Tensor, names: Sequence[str] | None) -> dict:
    if traces.ndim != 3:
        raise StlsynthError(f"traces must be [batch, time, signal], got shape {tuple(traces.shape)}")
    names = list(names) if names is not None else list(cs.signals)
    if len(names) != traces.shape[2]:
        raise StlsynthError(f"{traces.shape[2]} trace columns but {len(names)} signal names")
    missing = [s for s in cs.signals if s not in names]
    if missing:
        raise StlsynthError(f"the trace has no signal `{missing[0]}` (it has: {', '.join(names)})")
    steps = traces.shape[1]
    if steps < cs.horizon + 1:
        raise StlsynthError(f"the trace has {steps} steps but the spec's horizon is {cs.horizon}: "
                            f"at least {cs.horizon + 1} steps are needed")
    env = {n: traces[:, :, names.index(n)] for n in cs.signals}
    return env or {"_": traces[:, :, 0] if traces.shape[2] else traces.new_zeros(traces.shape[:2])}


def robustness_signal(cs: CompiledSpec, traces: torch.Tensor, names: Sequence[str] | None = None,
                      semantics: str = "exact", b: float = 15.0) -> torch.Tensor:
    """Robustness at every defined time step, `[batch, T - horizon]` (or longer if folded)."""
    alg = make_algebra(semantics, b, cs.past)
    n = traces.shape[1] - horizon(cs.formula)
    return alg.value(_evaluate(cs.formula, _env(cs, traces, names), alg, [0], 0, n))


def robustness(cs: CompiledSpec, traces: torch.Tensor, names: Sequence[str] | None = None,
               semantics: str = "exact", b: float = 15.0, known: int | None = None) -> torch.Tensor:
    """Robustness at time 0 of each trace, `[batch]` (evaluates only what time 0 depends on).
    `known` = k: only the trace's first k steps count, the rest is unknown (`algebra.Prefix`:
    the optimistic bound, +inf where nothing is decided yet; a smooth semantics of a spec
    without past operators uses a finite stand-in for +inf, so that it needs no guard)."""
    if known is None:
        alg = make_algebra(semantics, b, cs.past)
    else:
        finite = semantics in ("lb4tl", "logsumexp") and not cs.past
        alg = Prefix(make_algebra(semantics, b, not finite), known, finite=finite)
    return robustness_in(alg, cs, traces, names)


def robustness_in(alg, cs: CompiledSpec, traces: torch.Tensor, names: Sequence[str] | None = None) -> torch.Tensor:
    """`robustness` in the given algebra (`algebra.algebra(...)`, a `Prefix` of one), `[batch]`:
    for comparing variants that `robustness` picks between, e.g. the guarded prefix."""
    return alg.value(_evaluate(cs.formula, _env(cs, traces, names), alg, [0], 0, 1))[:, 0]


@dataclass(frozen=True)
class CriticalResult:
    """Per trace: robustness, and the predicate id and time whose value it is (bit for bit)."""

    value: torch.Tensor
    pred: torch.Tensor
    time: torch.Tensor


def critical(cs: CompiledSpec, traces: torch.Tensor,
             names: Sequence[str] | None = None, alg=None) -> CriticalResult:
    """Exact robustness at time 0 with its critical predicate and critical time (`alg`: a
    variant of the critical algebra, e.g. one that skips some predicate values)."""
    alg = make_algebra("critical") if alg is None else alg
    sig = _evaluate(cs.formula, _env(cs, traces, names), alg, [0], 0, 1)
    return CriticalResult(sig.value[:, 0], sig.pred[:, 0], sig.time[:, 0])
