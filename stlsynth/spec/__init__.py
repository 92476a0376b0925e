"""The DT-STL spec language: grammar, immutable AST, resolver, rewrites and printer."""

from .parser import Definition, Spec, load_spec, parse_expression, parse_formula, parse_spec

__all__ = ["Definition", "Spec", "load_spec", "parse_expression", "parse_formula", "parse_spec"]
