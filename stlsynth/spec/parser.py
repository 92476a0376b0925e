"""Spec text -> resolved `Spec`: parse with Lark, then resolve names, params and `let`s.

Parsing (grammar.lark) yields a syntax tree in which formulas and expressions are one kind of
term.  The resolver walks it once, in file order:

* `param NAME = const` binds a number (a caller's override wins);
* `let NAME = term` / `NAME := term` binds a formula or an expression, inlined at each use
  (inlined nodes keep the spans of the definition, so explanations point at it);
* `signal a, b` declares signals; once any are declared, other free names are errors;
* the final term must be a formula.  Interval bounds are constant integer expressions.

Every problem is a `StlsynthError` located at FILE:LINE:COL.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable, Mapping

import lark
from lark import Token, Tree

from ..errors import Span, StlsynthError, Warning_
from ..files import read_text
from ..limits import MAX_STEPS
from .expr import CONSTANTS, FUNCTIONS, constant_value, fold
from .lines import StatementEnds
from .nesting import Families, Measure, check_tree
from .names import NAME_PATTERN, RESERVED
from . import ast as A

GRAMMAR = Path(__file__).with_name("grammar.lark")


@lru_cache(maxsize=1)
def _parser() -> lark.Lark:
    # Lark unpickles its cached LALR tables (~70 ms saved per start), so the cache lives in
    # stlsynth's private folder -- never a predictable file in the shared temp directory -- and
    # is skipped when that folder is not private.
    import sys
    from ..cache import UnsafeCache, private_dir
    try:
        cache: str | bool = str(private_dir() / f"spec_grammar_py{sys.version_info[0]}{sys.version_info[1]}.lark")
    except UnsafeCache:
        cache = False
    # The basic lexer (not the contextual one): the post-lexer looks ahead over the tokens.
    return lark.Lark(GRAMMAR.read_text(), parser="lalr", lexer="basic", postlex=StatementEnds(),
                     propagate_positions=True, maybe_placeholders=False, cache=cache)


@dataclass(frozen=True)
class Definition:
    """One `param`, `let` or `signal` statement, as resolved."""

    name: str
    kind: str  # "param" | "formula" | "expression" | "signal"
    value: object  # float for params, AST for lets, None for signals
    line: int


@dataclass(frozen=True)
class Spec:
    """A resolved specification: self-contained formula plus what the file defined."""

    formula: A.Formula
    params: Mapping[str, float]
    definitions: tuple[Definition, ...]
    declared_signals: tuple[str, ...] | None
    file: str | None = None
    text: str = ""
    warnings: tuple[Warning_, ...] = field(default=())
    #: the formula as written, when it uses families (quantifiers, `f(i)`, `x[i]`): the AST is expanded
    compact: str | None = None

    @property
    def horizon(self) -> int:
        from .rewrite import horizon
        return horizon(self.formula)

    @property
    def signals(self) -> list[str]:
        """Signals the formula reads, in order of first appearance."""
        from .rewrite import signals
        return signals(self.formula)

    @property
    def nnf(self) -> A.Formula:
        from .rewrite import nnf
        return nnf(self.formula)


# ------------------------------------------------------------------ entry points

def parse_spec(text: str, file: str | None = None, params: Mapping[str, float] | None = None,
               signals: list[str] | None = None) -> Spec:
    """Parse and resolve a spec file's text; `params` override `param` values by name."""
    try:
        tree = _parser().parse(text)
    except lark.exceptions.UnexpectedInput as exc:
        raise _syntax_error(exc, text, file) from None
    try:
        check_tree(tree)
        return _Resolver(text, file, dict(params or {}), signals).resolve(tree)
    except StlsynthError as exc:
        raise exc.located(file, text) from None
    except RecursionError:  # families nest definitions; check_tree bounds each one, not the chain
        raise StlsynthError("nested too deeply: the definitions' bodies, expanded into one another, "
                            "nest too deep", file=file) from None


def load_spec(path: str | Path, params: Mapping[str, float] | None = None,
              signals: list[str] | None = None) -> Spec:
    """Read and resolve a `.stl` file."""
    path = Path(path)
    return parse_spec(read_text(path, "spec"), str(path), params, signals)


def parse_formula(text: str) -> A.Formula:
    """Parse a bare formula (no definitions; every free name is a signal)."""
    return parse_spec(text).formula


def parse_expression(text: str, file: str | None = None, constants: Mapping[str, float] | None = None,
                     names: set[str] | None = None) -> A.Expr:
    """Parse an arithmetic expression (used by model files); `names` restricts free names."""
    try:
        tree = _parser().parse(text)
    except lark.exceptions.UnexpectedInput as exc:
        raise _syntax_error(exc, text, file) from None
    try:
        check_tree(tree)
        if len(tree.children) != 1:
            raise StlsynthError("expected a single expression", span=_span(tree))
        r = _Resolver(text, file, {}, sorted(names) if names is not None else None)
        r.params = dict(constants or {})
        r.unknown_hint = "define it under [parameters], or make it a state, action or input"
        return r.expr(tree.children[0])
    except StlsynthError as exc:
        raise exc.located(file, text) from None


# ---------------------------------------------------------------- syntax errors

_TOKEN_NAMES = {"NAME": "a name", "NUMBER": "a number", "ALWAYS": "`always[a,b]`",
                "EVENTUALLY": "`eventually[a,b]`", "UNTIL": "`until[a,b]`", "RELEASE": "`release[a,b]`",
                "ONCE": "`once[a,b]`", "HISTORICALLY": "`historically[a,b]`", "SINCE": "`since[a,b]`",
                "TRIGGER": "`trigger[a,b]`",
                "$END": "end of input"}


def _describe(term: str) -> str:
    if term in _TOKEN_NAMES:
        return _TOKEN_NAMES[term]
    try:
        pattern = _parser().get_terminal(term).pattern
    except KeyError:
        return term
    if isinstance(pattern, lark.lexer.PatternStr):
        return f"`{pattern.value}`"
    return term.lower()


def _syntax_error(exc: lark.exceptions.UnexpectedInput, text: str, file: str | None) -> StlsynthError:
    line, col = getattr(exc, "line", 1) or 1, getattr(exc, "column", 1) or 1
    hint = None
    if isinstance(exc, lark.exceptions.UnexpectedCharacters):
        msg = f"unexpected character `{text[exc.pos_in_stream]}`"
    elif isinstance(exc, lark.exceptions.UnexpectedEOF) or (
            isinstance(exc, lark.exceptions.UnexpectedToken) and exc.token.type == "$END"):
        msg = "unexpected end of input"
        lines = text.splitlines() or [""]
        line, col = len(lines), len(lines[-1]) + 1
        expected = sorted({_describe(t) for t in getattr(exc, "expected", ())})
        if expected:
            msg += "; expected " + ", ".join(expected[:6])
    elif (exc.token.type != "NAME" and "NAME" in exc.expected
          and re.fullmatch(NAME_PATTERN, exc.token.value)):
        # the lexer reads keywords as keywords everywhere
        return StlsynthError(f"`{exc.token.value}` is reserved and cannot be used as a name",
                             file=file, span=Span(line, col), source=text)
    else:
        tok = exc.token
        msg = f"unexpected `{tok.value}`"
        expected = sorted({_describe(t) for t in exc.expected})
        if "`[`" in expected and len(expected) <= 2:
            msg += "; expected an interval `[a, b]`"
        elif 0 < len(expected) <= 6:
            msg += "; expected " + ", ".join(expected)
        if tok.value == "=":
            hint = "`=` only defines (param/let); for comparisons use >=, <=, > or <"
    return StlsynthError(f"syntax error: {msg}", file=file, span=Span(line, col), source=text, hint=hint)


# --------------------------------------------------------------------- resolver

def _span(node: Tree | Token) -> Span | None:
    if isinstance(node, Token):
        return Span(node.line, node.column) if node.line is not None else None
    meta = node.meta
    return Span(meta.line, meta.column) if not meta.empty else None


def _unparen(t: Tree | Token) -> Tree | Token:
    """What parentheses enclose, in a loop: any number of them costs no recursion (and no limit)."""
    while isinstance(t, Tree) and t.data == "paren":
        t = t.children[0]
    return t


_FORMULA_TREES = {"compare", "within", "not_", "always", "eventually", "until", "release", "conj",
                  "disj", "implies", "true", "false", "once", "historically", "since", "trigger",
                  "next_"}
_PREFIX: dict[str, Callable[..., A.Formula]] = {
    "always": A.Always, "eventually": A.Eventually, "once": A.Once, "historically": A.Historically}
_INFIX: dict[str, Callable[..., A.Formula]] = {
    "until": A.Until, "release": A.Release, "since": A.Since, "trigger": A.Trigger}
_BINOPS = {"add": "+", "sub": "-", "mul": "*", "div": "/", "pow": "^"}


def _define_hint(e: A.Expr) -> str | None:
    from .expr import variables
    free = variables(e)
    return f"`{free[0]}` is not a constant: define one with `param {free[0]} = ...`" if free else None


class _Resolver:
    def __init__(self, text: str, file: str | None, overrides: dict[str, float],
                 signals: list[str] | None):
        self.text, self.file = text, file
        self.overrides = overrides
        self.params: dict[str, float] = {}
        self.lets: dict[str, tuple[str, object]] = {}
        self.lines: dict[str, int] = {}
        self.declared: set[str] | None = set(signals) if signals else None
        self.definitions: list[Definition] = []
        self.warnings: list[Warning_] = []
        self.defining: str | None = None
        self.later: dict[str, int] = {}  # names defined further down the file
        self.measure = Measure()
        self.inlined: dict[str, tuple[int, int]] = {}  # let name -> (depth, size) once inlined
        self.families = Families()
        self.tables: dict[str, tuple[float, ...]] = {}
        self.fns: dict[str, tuple[tuple[str, ...], Tree]] = {}  # let NAME(args) = body
        self.locals: dict[str, float] = {}  # arguments and loop variables in scope
        self.constant_only = False  # resolving a param body or an interval bound
        self.unknown_hint: str | None = None  # what to suggest for an unknown name (models)
        self.file_declares = False  # the file has `signal` statements

    # -- statements
    def resolve(self, tree: Tree) -> Spec:
        items, final = tree.children[:-1], tree.children[-1]
        for item in items:  # declarations apply to the whole file
            if item.data == "signal_decl":
                self.file_declares = True
                self.declared = self.declared or set()
                self.declared.update(str(tok) for tok in item.children)
            else:
                tok = item.children[0]
                self.later.setdefault(str(tok), tok.line)
        for item in items:
            if item.data in ("param_def", "let_def", "let_fn"):
                check_tree(item.children[-1], self.inlined, root=False)
            if item.data == "param_def":
                self._param(item)
            elif item.data == "param_table":
                self._table(item)
            elif item.data == "let_def":
                self._let(item)
            elif item.data == "let_fn":
                self._let_fn(item)
            else:
                for tok in item.children:
                    self._check_name(tok)
                    self.definitions.append(Definition(str(tok), "signal", None, tok.line))
        unknown = sorted(set(self.overrides) - set(self.params) - set(self.tables))
        if unknown:
            known = ", ".join(sorted(self.params)) or "none"
            raise StlsynthError(f"unknown parameter `{unknown[0]}` (the spec defines: {known})")
        check_tree(final, self.inlined, root=False)
        self._collect_warnings(final)
        formula = self.formula(final)
        if self.families.used:
            self.families.check_depth(formula, self.measure, _span(final))
        from .rewrite import horizon
        MAX_STEPS.check(horizon(formula), "the spec's horizon", span=formula.span)
        declared = tuple(sorted(self.declared)) if self.declared is not None else None
        compact = self._source(final) if self.families.used else None
        return Spec(formula, dict(self.params), tuple(self.definitions), declared, self.file,
                    self.text, tuple(self.warnings), compact)

    def _source(self, t: Tree) -> str:
        """The text of a syntax tree, whitespace collapsed, comments dropped."""
        if t.meta.empty:
            return ""
        lines = self.text[t.meta.start_pos:t.meta.end_pos].splitlines()
        return " ".join(" ".join(l.split("#", 1)[0].split()) for l in lines if l.split("#", 1)[0].strip())

    def _check_name(self, tok: Token) -> None:
        name = str(tok)
        if name in RESERVED or name in FUNCTIONS:
            raise StlsynthError(f"`{name}` is reserved and cannot be defined", span=_span(tok))
        if name in self.lines:
            raise StlsynthError(f"`{name}` is already defined on line {self.lines[name]}", span=_span(tok))
        self.lines[name] = tok.line

    def _param(self, item: Tree) -> None:
        tok, body = item.children
        self.later.pop(str(tok), None)
        self._check_name(tok)
        name = str(tok)
        if name in self.overrides:
            value = float(self.overrides[name])
        else:
            e = fold(self._constant(body))
            if not isinstance(e, A.Num):
                raise StlsynthError(f"param `{name}` must be a constant (signals are not allowed)",
                                    span=_span(body), hint=_define_hint(e))
            value = e.value
        self.params[name] = value
        self.definitions.append(Definition(name, "param", value, tok.line))

    def _table(self, item: Tree) -> None:
        tok, *cells = item.children
        self.later.pop(str(tok), None)
        self._check_name(tok)
        name = str(tok)
        if name in self.overrides:
            raise StlsynthError(f"`{name}` is a table: a single value cannot override it", span=_span(tok))
        values = []
        for cell in cells:
            check_tree(cell, self.inlined, root=False)
            e = fold(self._constant(cell))
            if not isinstance(e, A.Num):
                raise StlsynthError(f"table `{name}` must hold constants", span=_span(cell),
                                    hint=_define_hint(e))
            values.append(e.value)
        self.tables[name] = tuple(values)
        self.definitions.append(Definition(name, "table", tuple(values), tok.line))

    def _let_fn(self, item: Tree) -> None:
        tok, *args, body = item.children
        self.later.pop(str(tok), None)
        self._check_name(tok)
        names = tuple(str(a) for a in args)
        for k, a in enumerate(args):
            if str(a) in RESERVED or str(a) in FUNCTIONS:
                raise StlsynthError(f"`{a}` is reserved and cannot be an argument", span=_span(a))
            if str(a) in names[:k]:
                raise StlsynthError(f"argument `{a}` is repeated", span=_span(a))
        self.fns[str(tok)] = (names, body)
        self._collect_warnings(body)
        self.definitions.append(Definition(str(tok), "family", (names, self._source(body)), tok.line))

    def _let(self, item: Tree) -> None:
        tok, body = item.children
        self.later.pop(str(tok), None)
        self._check_name(tok)
        name = str(tok)
        self.defining = name
        self._collect_warnings(body)
        node = self.any(body)
        self.defining = None
        kind = "expression" if isinstance(node, (A.Num, A.Var, A.Neg, A.BinOp, A.Call)) else "formula"
        self.lets[name] = (kind, node)
        self.inlined[name] = self.measure(node)
        self.definitions.append(Definition(name, kind, node, tok.line))

    # -- terms
    def any(self, t: Tree | Token) -> A.Formula | A.Expr:
        t = _unparen(t)
        if isinstance(t, Tree) and t.data == "name":
            return self._name(t.children[0], want=None)
        if isinstance(t, Tree) and t.data == "call" and str(t.children[0]) in self.fns:
            return self._instance(t, want=None)
        if isinstance(t, Tree) and t.data in _FORMULA_TREES:
            return self.formula(t)
        return fold(self.expr(t))

    def formula(self, t: Tree) -> A.Formula:
        t = _unparen(t)
        d, c, sp = t.data, t.children, _span(t)
        if d == "name":
            return self._name(c[0], want="formula")
        if d == "true":
            return A.Const(True, sp)
        if d == "false":
            return A.Const(False, sp)
        if d == "compare":
            return self._compare(c, sp)
        if d == "within":
            return self._within(c, sp)
        if d == "not_":
            return A.Not(self.formula(c[0]), sp)
        if d in _PREFIX:
            a, b = self._interval(c[1])
            return _PREFIX[d](a, b, self.formula(c[2]), sp)
        if d == "next_":  # `next p` is `eventually[1, 1] p`
            return A.Eventually(1, 1, self.formula(c[0]), sp)
        if d in ("q_and", "q_or"):
            return self._quantified(t, d == "q_and")
        if d == "call" and str(c[0]) in self.fns:
            return self._instance(t, want="formula")
        if d in _INFIX:
            a, b = self._interval(c[2])
            return _INFIX[d](a, b, self.formula(c[0]), self.formula(c[3]), sp)
        if d == "conj":
            return A.And(tuple(self.formula(x) for x in c), sp)
        if d == "disj":
            return A.Or(tuple(self.formula(x) for x in c), sp)
        if d == "implies":
            return A.Implies(self.formula(c[0]), self.formula(c[1]), sp)
        raise StlsynthError("expected a formula, found an arithmetic expression", span=sp,
                            hint="compare it with something, e.g. `... > 0`")

    def _compare(self, c, sp) -> A.Pred:
        lhs, op_tree, rhs = c
        op = str(op_tree.children[0])
        if op in ("==", "!="):
            raise StlsynthError(f"`{op}` is not supported: robustness of (in)equality is degenerate",
                                span=_span(op_tree.children[0]),
                                hint="use an interval, e.g. `abs(x - 3) <= 0.01` or `x in [2.99, 3.01]`")
        return A.Pred(fold(self.expr(lhs)), op, fold(self.expr(rhs)), sp)

    def _within(self, c, sp) -> A.And:
        """`x in [lo, hi]` is `x >= lo and x <= hi`."""
        x, lo, hi = (fold(self.expr(e)) for e in c)
        if isinstance(lo, A.Num) and isinstance(hi, A.Num) and lo.value > hi.value:
            raise StlsynthError(f"empty interval [{lo.value:g}, {hi.value:g}]", span=sp)
        return A.And((A.Pred(x, ">=", lo, sp), A.Pred(x, "<=", hi, sp)), sp)

    def expr(self, t: Tree) -> A.Expr:
        t = _unparen(t)
        d, c, sp = t.data, t.children, _span(t)
        if d == "number":
            v = float(c[0])
            if v == float("inf"):
                raise StlsynthError(f"number `{c[0]}` is too large (not a finite float64)", span=sp)
            return A.Num(v, sp)
        if d == "name":
            return self._name(c[0], want="expression")
        if d == "negate":
            return A.Neg(self.expr(c[0]), sp)
        if d in _BINOPS:
            return A.BinOp(_BINOPS[d], self.expr(c[0]), self.expr(c[1]), sp)
        if d == "index":
            return self._index(t)
        if d == "call" and str(c[0]) in self.fns:
            return self._instance(t, want="expression")
        if d == "call":
            fn = str(c[0])
            if fn not in FUNCTIONS:
                self._not_a_function(c[0])
                close = difflib.get_close_matches(fn, FUNCTIONS, n=1)
                raise StlsynthError(f"unknown function `{fn}`", span=_span(c[0]),
                                    hint=f"did you mean `{close[0]}`?" if close else
                                    "available: " + ", ".join(sorted(FUNCTIONS)))
            lo, hi = FUNCTIONS[fn]
            n = len(c) - 1
            if n < lo or (hi is not None and n > hi):
                want = f"{lo}" if lo == hi else f"at least {lo}"
                raise StlsynthError(f"`{fn}` takes {want} argument(s), got {n}", span=_span(c[0]))
            return A.Call(fn, tuple(self.expr(x) for x in c[1:]), sp)
        raise StlsynthError("expected an arithmetic expression, found a formula", span=sp)

    def _constant(self, t: Tree) -> A.Expr:
        """An expression that must be constant: a free name there is an undefined constant."""
        self.constant_only = True
        try:
            return self.expr(t)
        finally:
            self.constant_only = False

    def _unknown(self, name: str, sp: Span | None) -> StlsynthError:
        """An undefined name, with the hint that fits where it is used."""
        pool = list(self.declared or ()) + list(self.params) + list(self.lets)
        close = difflib.get_close_matches(name, pool, n=1)
        if close:
            hint = f"did you mean `{close[0]}`?"
        elif self.constant_only:
            hint = f"define it with `param {name} = ...`"
        elif self.unknown_hint:
            hint = self.unknown_hint
        elif self.file_declares:
            hint = f"declare it with `signal {name}`, or define a constant with `param {name} = ...`"
        else:  # the caller's signals (a model's states): a spec cannot add any
            hint = f"for a constant, define it with `param {name} = ...`"
        what = "constant" if self.constant_only else "name"
        return StlsynthError(f"unknown {what} `{name}`", span=sp, hint=hint)

    def _not_a_function(self, tok: Token) -> None:
        """`NAME(...)` where NAME is a param, a definition or a signal: say so, not `unknown function`."""
        name, sp = str(tok), _span(tok)
        if name in self.params:
            what = "a parameter"
        elif name in self.lets:
            what = "a definition without arguments"
        elif self.declared is not None and name in self.declared:
            what = "a signal"
        else:
            return
        raise StlsynthError(f"`{name}` is {what}, not a function: `{name}(...)` cannot be called",
                            span=sp, hint=f"for a product write `{name} * (...)`; a definition ends "
                                          "at the end of its line, so a formula may start on the next")

    # -- families: tables, indexed signals, parametric definitions, quantifiers
    def _integer(self, t: Tree, what: str) -> int:
        """A constant integer (literals, params, arguments, loop variables)."""
        e = fold(self._constant(t))
        if not isinstance(e, A.Num):
            raise StlsynthError(f"{what} must be a constant integer (signals are not allowed)",
                                span=_span(t), hint=_define_hint(e))
        v = constant_value(e)
        if not float(v).is_integer() or abs(v) > 2 ** 53:
            raise StlsynthError(f"{what} {v:g} is not an integer", span=_span(t))
        return int(v)

    def _index(self, t: Tree) -> A.Expr:
        tok, sub = t.children
        name, sp = str(tok), _span(t)
        i = self._integer(sub, "an index")
        self.families.used = True
        if name in self.tables:
            table = self.tables[name]
            if not 1 <= i <= len(table):
                raise StlsynthError(f"index {i} is out of range: table `{name}` has {len(table)} "
                                    f"entries, numbered 1 to {len(table)}", span=_span(sub))
            return A.Num(table[i - 1], sp)
        if name in self.params or name in self.lets or name in self.fns or name in self.locals:
            raise StlsynthError(f"`{name}` is not a table or a signal family: it cannot be indexed",
                                span=_span(tok))
        if i < 0:
            raise StlsynthError(f"index {i} is negative: `{name}[{i}]` names no signal", span=_span(sub))
        return self._name(Token.new_borrow_pos("NAME", f"{name}{i}", tok), want="expression")

    def _instance(self, t: Tree, want: str | None):
        """`f(a, b)` of `let f(i, j) = body`: the body resolved with i, j bound to integers."""
        tok, *args = t.children
        name, sp = str(tok), _span(tok)
        params, body = self.fns[name]
        if len(args) != len(params):
            raise StlsynthError(f"`{name}` takes {len(params)} argument(s), got {len(args)}", span=sp)
        values = tuple(self._integer(a, f"argument `{p}` of `{name}`") for a, p in zip(args, params, strict=True))
        node = self.families.instance(name, values, sp, lambda: self._resolve_body(name, params, values, body))
        is_expr = isinstance(node, (A.Num, A.Var, A.Neg, A.BinOp, A.Call))
        if want == "formula" and is_expr:
            raise StlsynthError(f"`{name}(...)` is an expression, not a formula", span=sp)
        if want == "expression" and not is_expr:
            raise StlsynthError(f"`{name}(...)` is a formula, not an expression", span=sp)
        return node

    def _resolve_body(self, name: str, params, values, body: Tree):
        outer, self.locals = self.locals, dict(zip(params, map(float, values), strict=True))
        try:
            return self.any(body)
        finally:
            self.locals = outer

    def _quantified(self, t: Tree, conj: bool) -> A.Formula:
        binders, body = t.children[1:-1], t.children[-1]
        sp = _span(t)
        word = "and" if conj else "or"
        self.families.used = True
        parts: list[A.Formula] = []
        outer = dict(self.locals)

        fam = self.families
        fam.quantifiers += 1

        def expand(k: int) -> None:
            if k == len(binders):
                before = fam.quantifiers
                parts.append(self.formula(body))
                if fam.quantifiers == before:  # an innermost body: count what it expands to
                    fam.grow(self.measure(parts[-1])[1], sp)
                return
            var, lo_t, hi_t = binders[k].children
            lo, hi = self._integer(lo_t, "a range bound"), self._integer(hi_t, "a range bound")
            self.families.iterations(max(0, hi - lo + 1), _span(binders[k]))
            for v in range(lo, hi + 1):
                self.locals[str(var)] = float(v)
                expand(k + 1)
            self.locals.pop(str(var), None)

        try:
            expand(0)
        finally:
            self.locals = outer
        if not parts:
            self.warnings.append(Warning_(f"`{word}(...)` ranges over nothing: it is "
                                          f"`{'true' if conj else 'false'}`", sp))
            return A.Const(conj, sp)
        if len(parts) == 1:
            return parts[0]
        return (A.And if conj else A.Or)(tuple(parts), sp)

    def _name(self, tok: Token, want: str | None):
        name, sp = str(tok), _span(tok)
        if name == self.defining:
            raise StlsynthError(f"recursive definition: `{name}` refers to itself", span=sp)
        if name in self.locals:
            node = A.Num(self.locals[name], sp)
            if want == "formula":
                raise StlsynthError(f"`{name}` is an integer, not a formula", span=sp)
            return node
        if name in self.tables:
            raise StlsynthError(f"`{name}` is a table: index it, e.g. `{name}[1]`", span=sp)
        if name in self.fns:
            raise StlsynthError(f"`{name}` takes arguments: `{name}(...)`", span=sp)
        if name in self.params:
            node = A.Num(self.params[name], sp)
        elif name in self.lets:
            kind, node = self.lets[name]
            if want == "formula" and kind == "expression":
                raise StlsynthError(f"`{name}` is an expression, not a formula", span=sp,
                                    hint=f"compare it, e.g. `{name} > 0`")
            if want == "expression" and kind == "formula":
                raise StlsynthError(f"`{name}` is a formula, not an expression", span=sp)
            return node
        elif name in self.later:
            raise StlsynthError(f"`{name}` is used before its definition on line {self.later[name]}",
                                span=sp)
        elif name in CONSTANTS and (self.declared is None or name not in self.declared):
            node = A.Num(CONSTANTS[name], sp)
        else:
            if self.declared is not None and name not in self.declared:
                raise self._unknown(name, sp)
            node = A.Var(name, sp)
        if want == "formula":
            what = "a parameter" if isinstance(node, A.Num) else "a signal"
            raise StlsynthError(f"`{name}` is {what}, not a formula", span=sp,
                                hint=f"compare it, e.g. `{name} > 0`, or define it with `let`")
        return node

    def _interval(self, t: Tree) -> tuple[int, int]:
        bounds = []
        for e in t.children:
            node = fold(self._constant(e))
            sp = _span(e)
            if not isinstance(node, A.Num):
                raise StlsynthError("interval bound must be a constant (numbers and params only)", span=sp,
                                    hint=_define_hint(node))
            v = constant_value(node)
            if v > MAX_STEPS.value:  # before int(): a bound like 1e300 or inf never becomes an index
                MAX_STEPS.check(float(v), "interval bound", span=sp)
            if not float(v).is_integer():
                raise StlsynthError(f"interval bound {v:g} is not an integer number of steps", span=sp,
                                    hint="wrap it in floor(...) or ceil(...)")
            if v < 0:
                raise StlsynthError(f"interval bound {v:g} is negative", span=sp)
            bounds.append(int(v))
        a, b = bounds
        if a > b:
            raise StlsynthError(f"empty interval [{a}, {b}]: the lower bound exceeds the upper",
                                span=_span(t))
        return a, b

    # -- diagnostics
    def _collect_warnings(self, root: Tree | Token) -> None:
        """Warn where a prefix temporal operator's unparenthesised comparison is followed by and/or."""
        stack = [root]
        while stack:  # pre-order, iteratively
            t = stack.pop()
            if isinstance(t, Tree):
                self._warn_operands(t)
                stack.extend(reversed(t.children))

    def _warn_operands(self, t: Tree) -> None:
        if t.data in ("conj", "disj", "implies") or t.data in _INFIX:
            operands = t.children[:-1] if t.data in ("conj", "disj", "implies") else t.children[:1]
            op = {"conj": "and", "disj": "or", "implies": "implies"}.get(t.data) or str(t.children[1])
            for x in operands:
                # The text right before `op` ends with x's rightmost descendant: find whether it
                # is a comparison under a prefix temporal operator, with no parentheses between.
                node, temporal = x, None
                while isinstance(node, Tree):
                    if node.data in _PREFIX:
                        temporal = node
                    elif node.data in ("conj", "disj", "implies") or node.data in _INFIX:
                        temporal = None
                    elif node.data != "not_":
                        break
                    node = node.children[-1]
                if temporal is not None and isinstance(node, Tree) and node.data in ("compare", "within"):
                    word = str(temporal.children[0]).rstrip("_")
                    self.warnings.append(Warning_(
                        f"the operand of `{word}[...]` is not parenthesised and is followed by `{op}`: "
                        f"it is read as `({word}[...] ...) {op} ...`; other tools may differ, "
                        "add parentheses to make the scope explicit", _span(temporal)))
