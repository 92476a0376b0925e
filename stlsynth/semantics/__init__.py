"""Robustness semantics: one AST traversal, pluggable min/max algebras (exact, critical, LB4TL)."""

from .robustness import (CompiledSpec, CriticalResult, compile_spec, critical, reduce_list,
                         reduce_window, robustness, robustness_signal)

__all__ = ["CompiledSpec", "CriticalResult", "compile_spec", "critical", "reduce_list",
           "reduce_window", "robustness", "robustness_signal"]
