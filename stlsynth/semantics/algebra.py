"""The min/max algebras every robustness flavour plugs into the one traversal (`robustness.py`).

Table 1 of the paper only ever combines robustness values with min (and, always, the inner
part of until) and max (or, eventually), so a flavour is just a binary `meet` and `join`:

* `Exact`:     meet = min, join = max.
* `Critical`:  exact min/max that also carries, per value, the predicate id and the time it came
               from.  Candidates are ordered by (value, then earliest time, then lowest predicate
               id); meet/join select under that total order, so the carried value *is* a
               predicate value, bit for bit, and ties go to the earliest time.
* `LB4TL`:     smin(a, c) = a - softplus_b(a - c) = -log(e^{-ba} + e^{-bc}) / b
               smax(a, c) = c + swish_b(a - c)    = (a e^{ba} + c e^{bc}) / (e^{ba} + e^{bc})
               Both are <= their exact counterparts, and exact min/max are monotone, so any
               tree of them is a lower bound of the exact robustness; each binary level loses at
               most ln2/b (min) or W(1/e)/b = 0.27846/b (max).
* `LogSumExp`: the stlcg soft min/max with temperature 1/b.  Not a bound (its max over-estimates).

n-ary and windowed reductions are balanced binary trees of these (depth ceil(log2 n)), built by
`robustness.reduce_window` / `reduce_list`; idempotent algebras (exact, critical) may use
overlapping windows, which is cheaper and gives the same values.

Exact min/max and LB4TL's smin are associative -- smin(smin(a, c), d) = -log(e^{-ba} + e^{-bc} + e^{-bd}) / b -- so
every tree of it is the n-ary log-sum-exp, whatever its shape.  Algebras may therefore offer a
fused `meet_many(x)` / `join_many(x)` over the last dimension of a stacked tensor (one kernel
instead of a tree of them), present only where the operation is associative; the traversal then
also flattens nested and/or nodes.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

#: max over x > 0 of x * sigmoid(-x): the worst gap of one smooth max node at b = 1
SWISH_GAP = 0.2784645427610738  # = LambertW(1/e)
SOFTPLUS_GAP = math.log(2.0)


class Tracked(NamedTuple):
    """A robustness signal with its provenance: all tensors [batch, time]."""

    value: torch.Tensor
    pred: torch.Tensor  # int64 predicate id (index in CompiledSpec.predicates); -1 for true/false
    time: torch.Tensor  # int64 absolute time step of that predicate value


class Exact:
    name = "exact"
    idempotent = True

    def leaf(self, values: torch.Tensor, pred_id: int, start: int = 0):
        return values

    def const(self, value: float, like: torch.Tensor):
        return torch.full_like(like, value)

    def value(self, sig) -> torch.Tensor:
        return sig

    def meet(self, a, c):
        return torch.minimum(a, c)

    def join(self, a, c):
        return torch.maximum(a, c)

    def meet_many(self, x):
        return x.amin(dim=-1)

    def join_many(self, x):
        return x.amax(dim=-1)


class Critical(Exact):
    name = "critical"
    # Tie-breaking makes meet and join non-distributive (the earliest of two equal values is the
    # "smaller" for meet but the "larger" for join), so until/release are evaluated as the table
    # brackets them rather than by clamp-map composition.
    literal_until = True
    meet_many = join_many = None  # the selection carries provenance: binary trees only

    def leaf(self, values, pred_id, start=0):
        batch, length = values.shape
        time = torch.arange(start, start + length, device=values.device).expand(batch, length)
        return Tracked(values, torch.full((batch, length), pred_id, dtype=torch.long,
                                          device=values.device), time)

    def const(self, value, like):
        return self.leaf(torch.full_like(like, value), -1)

    def value(self, sig):
        return sig.value

    @staticmethod
    def _select(first: torch.Tensor, a: Tracked, c: Tracked) -> Tracked:
        return Tracked(torch.where(first, a.value, c.value), torch.where(first, a.pred, c.pred),
                       torch.where(first, a.time, c.time))

    @staticmethod
    def _tie(a: Tracked, c: Tracked) -> torch.Tensor:
        # Among equal values: earliest time, then lowest predicate id.
        return (a.value == c.value) & ((a.time < c.time) | ((a.time == c.time) & (a.pred <= c.pred)))

    def meet(self, a, c):
        return self._select((a.value < c.value) | self._tie(a, c), a, c)

    def join(self, a, c):
        return self._select((a.value > c.value) | self._tie(a, c), a, c)


class LB4TL(Exact):
    """Smooth lower bound (STL2NN/LB4TL) with sharpness b."""

    name = "lb4tl"
    idempotent = False

    def __init__(self, b: float = 15.0):
        if not b > 0 or not math.isfinite(b):
            raise ValueError("b must be a positive finite number")
        self.b = float(b)

    def meet(self, a, c):
        # a - softplus_b(a - c) written as a log-sum-exp: stable for any magnitude, and its
        # gradient (a softmax) is exact everywhere, including a == c.
        return -torch.logaddexp(-self.b * a, -self.b * c) / self.b

    def meet_many(self, x):
        """Any tree of smin over the last dimension: -logsumexp(-b x) / b (smin is associative)."""
        return -torch.logsumexp(x * -self.b, dim=-1) / self.b

    def join(self, a, c):
        d = a - c
        return c + d * torch.sigmoid(self.b * d)

    join_many = None  # smax is not associative: the balanced tree is the definition


class LogSumExp(LB4TL):
    """stlcg's soft min/max: -T log sum e^{-x/T} and T log sum e^{x/T}, T = 1/b (not a bound)."""

    name = "logsumexp"

    def join(self, a, c):
        return torch.logaddexp(self.b * a, self.b * c) / self.b

    def join_many(self, x):
        return torch.logsumexp(x * self.b, dim=-1) / self.b


class Guarded:
    """A smooth algebra made exact wherever an operand is infinite, with finite gradients.

    Past operators over steps before 0 yield +-inf (`once` of nothing is false), which smooth
    formulas turn into nan (`c + d sigmoid(b d)` with d = inf); min/max with an infinite operand
    is what the smooth operation tends to, so that is the value.  The smooth branch sees zeros
    there (no nan in its gradient).  Only specs with past operators pay for the guard.
    """

    idempotent = False
    meet_many = join_many = None

    def __init__(self, base):
        self.base, self.name, self.b = base, base.name, base.b

    def leaf(self, values, pred_id, start=0):
        return values

    def const(self, value, like):
        return torch.full_like(like, value)

    def value(self, sig):
        return sig

    def _guard(self, smooth, exact, a, c):
        finite = torch.isfinite(a) & torch.isfinite(c)
        zero = torch.zeros((), dtype=a.dtype, device=a.device)
        a0, c0 = torch.where(finite, a, zero), torch.where(finite, c, zero)
        return torch.where(finite, smooth(a0, c0), exact(a, c))

    def meet(self, a, c):
        return self._guard(self.base.meet, torch.minimum, a, c)

    def join(self, a, c):
        return self._guard(self.base.join, torch.maximum, a, c)


class Prefix:
    """`base` on a trace whose predicate values from step `known` on are not known yet: they are
    +inf, so the robustness is the optimistic bound of robust online monitoring (every predicate
    is a leaf of the positive normal form, where robustness is monotone in each leaf, so no
    continuation of the trace scores higher).  `always` over a prefix is the min over its known
    steps; an `eventually` whose window reaches past it is +inf (not yet decidable).  A smooth
    base is either `Guarded`, or unguarded with `finite`: the unknown values are then the
    finite stand-in sqrt(max float) instead, which the smooth meet and join treat as the exact
    min and max do +inf (a softmax weight of 0, no nan) while the fused window reductions still
    apply (`python bench/semantics.py` times both: the guarded prefix costs several times
    the whole trace's LB4TL)."""

    def __init__(self, base, known: int, finite: bool = False):
        self.base, self.known, self.finite = base, int(known), finite
        self.name, self.idempotent = base.name, base.idempotent
        self.meet_many, self.join_many = getattr(base, "meet_many", None), getattr(base, "join_many", None)
        self.literal_until = getattr(base, "literal_until", False)

    def leaf(self, values, pred_id, start=0):
        if pred_id < 0:  # a constant (true, false, a past operator's padding) is known everywhere
            return self.base.leaf(values, pred_id, start)
        t = start + torch.arange(values.shape[1], device=values.device)
        unknown = math.sqrt(torch.finfo(values.dtype).max) if self.finite else math.inf
        return self.base.leaf(torch.where(t < self.known, values, unknown), pred_id, start)

    def const(self, value, like):
        return self.base.const(value, like)

    def value(self, sig):
        return self.base.value(sig)

    def meet(self, a, c):
        return self.base.meet(a, c)

    def join(self, a, c):
        return self.base.join(a, c)


def algebra(semantics: str, b: float = 15.0, infinite: bool = False):
    """The algebra for a semantics name (`exact`, `critical`, `lb4tl`, `logsumexp`); `infinite`:
    operands may be +-inf (specs with past operators), so smooth algebras are `Guarded`."""
    if infinite and semantics in ("lb4tl", "logsumexp"):
        return Guarded(algebra(semantics, b))
    if semantics == "exact":
        return Exact()
    if semantics == "critical":
        return Critical()
    if semantics == "lb4tl":
        return LB4TL(b)
    if semantics == "logsumexp":
        return LogSumExp(b)
    raise ValueError(f"unknown semantics {semantics!r} (exact, lb4tl, logsumexp)")
