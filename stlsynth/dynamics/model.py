"""Model equations (strings in the spec expression language) -> a batched torch step `f(s, a)`.

Expressions are parsed by the same Lark grammar as specs (never Python `eval`), with the model's
`[parameters]` folded in as constants, then compiled to closures once.  A step works on the list
of state columns (`[batch]` tensors) and stacks once, so sub-stepped integrators (e.g. 100 Euler
sub-steps for the 12-D quad-rotor) allocate no intermediate `[batch, n]` tensors.
"""

from __future__ import annotations

import torch

from ..config import ModelConfig, key_line
from ..errors import Span, StlsynthError
from ..spec.expr import compile_expr, torch_backend
from ..spec.parser import parse_expression


class Dynamics:
    """`step(s [B, n], a [B, m]) -> s' [B, n]` for one control period `dt`."""

    def __init__(self, model: ModelConfig, file: str | None = None, text: str = ""):
        self.model = model
        self.states = list(model.states)
        self.actions = list(model.actions)
        self.dt = model.dt
        backend = torch_backend()
        names = set(self.states) | set(self.actions)
        self._inputs = []
        self.input_exprs = []  # (name, parsed expression): for code generation (stlsynth.fast)
        for name, src in model.inputs.items():
            e = self._parse("inputs", name, src, names, file, text)
            self.input_exprs.append((name, e))
            self._inputs.append((name, compile_expr(e, backend)))
            names.add(name)
        eqs = model.derivatives if model.derivatives is not None else model.update
        section = "derivatives" if model.derivatives is not None else "update"
        self.continuous = model.derivatives is not None
        self.equation_exprs = [self._parse(section, s, eqs[s], names, file, text) for s in self.states]
        self._eqs = [compile_expr(e, backend) for e in self.equation_exprs]
        self.method = model.integrator.method
        self.substeps = model.integrator.substeps if self.continuous else 1

    @property
    def evaluations_per_step(self) -> int:
        """Evaluations of the equations per step: 1 for an update, the substeps (x 4 for RK4) for
        derivatives (the cost bound of the warm start's sampled search)."""
        return self.substeps * (4 if self.continuous and self.method == "rk4" else 1)

    def _parse(self, section, name, src, names, file, text):
        try:
            return parse_expression(src, constants=self.model.parameters, names=names)
        except StlsynthError as exc:
            line = key_line(text, (section, name))
            col = f" (column {exc.span.col} of the expression)" if exc.span else ""
            raise StlsynthError(f"in [{section}] {name} = \"{src}\": {exc.message}{col}", file=file,
                                span=Span(line, 0) if line else None, hint=exc.hint) from None

    # -- evaluation on column lists
    def _env(self, cols, acts):
        env = dict(zip(self.states, cols))
        env.update(zip(self.actions, acts))
        for name, f in self._inputs:
            env[name] = f(env)
        return env

    def _rhs(self, cols, acts):
        env = self._env(cols, acts)
        return [f(env) for f in self._eqs]

    def inputs(self, s: torch.Tensor, a: torch.Tensor) -> dict[str, torch.Tensor]:
        """Derived inputs (e.g. saturated commands) at states `s` and raw actions `a`."""
        env = self._env(list(s.unbind(1)), list(a.unbind(1)))
        return {n: torch.as_tensor(env[n], dtype=s.dtype, device=s.device).expand(s.shape[0])
                for n, _ in self._inputs}

    def step(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        cols, acts = list(s.unbind(1)), list(a.unbind(1))
        if not self.continuous:
            new = self._rhs(cols, acts)
        else:
            h = self.dt / self.substeps
            for _ in range(self.substeps):
                cols = self._euler(cols, acts, h) if self.method == "euler" else self._rk4(cols, acts, h)
            new = cols
        batch = s.shape[0]
        return torch.stack([torch.as_tensor(c, dtype=s.dtype, device=s.device).expand(batch)
                            for c in new], dim=1)

    def _euler(self, cols, acts, h):
        return [c + h * d for c, d in zip(cols, self._rhs(cols, acts))]

    def _rk4(self, cols, acts, h):
        k1 = self._rhs(cols, acts)
        k2 = self._rhs([c + 0.5 * h * d for c, d in zip(cols, k1)], acts)
        k3 = self._rhs([c + 0.5 * h * d for c, d in zip(cols, k2)], acts)
        k4 = self._rhs([c + h * d for c, d in zip(cols, k3)], acts)
        return [c + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
                for c, d1, d2, d3, d4 in zip(cols, k1, k2, k3, k4)]
