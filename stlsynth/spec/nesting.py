"""How deeply a spec or an expression may nest, and how large it may grow through `let`s.

Checked iteratively on the syntax tree before anything recursive runs: the whole file right
after parsing, then each definition body and the final formula again just before the resolver
reads them, counting every `let` they use at its inlined depth and size.  So no later pass has
to be iterative: the resolver, constant folding, NNF, horizon, the printer, the torch semantics,
the compiled evaluator's tables and code generation each recurse at most 3 Python frames per
nesting level (measured), and MAX_DEPTH levels keep them far inside Python's default recursion
limit of 1000 frames.

Sharing through `let` is free in the AST (one node, many uses) but not in the passes, which
walk the expanded tree: MAX_NODES bounds that expansion (`let f2 = f1 and f1` doubling) so a
short file cannot make them run for hours.
"""

from __future__ import annotations

from typing import Mapping

from lark import Tree

from ..errors import Span, StlsynthError
from . import ast as A

MAX_DEPTH = 150
MAX_NODES = 100_000


def _tree_span(node: Tree) -> Span | None:
    return Span(node.meta.line, node.meta.column) if not node.meta.empty else None


def _too_deep(span: Span | None, via_let: bool) -> StlsynthError:
    what = ("levels with the `let` definitions it uses inlined" if via_let else
            "levels of operators and function calls")
    return StlsynthError(f"nested too deeply: more than {MAX_DEPTH} {what}", span=span)


def _too_large(span: Span | None) -> StlsynthError:
    return StlsynthError(f"too large: more than {MAX_NODES:,} operators and operands with the `let` "
                         "definitions it uses inlined", span=span)


def check_tree(tree: Tree, lets: Mapping[str, tuple[int, int]] | None = None, root: bool = True) -> None:
    """The first construct (in source order) nested deeper than MAX_DEPTH is a located error.

    Every operator and function call is a level; names, numbers and parentheses (which the
    resolver unwraps in a loop) are not, and neither is the file's root (`root`, where the size is not checked: definitions are measured one by
    one).  `lets` maps a defined name to its (depth, size) once inlined: a use counts as that
    deep and that large.
    """
    lets = lets or {}
    size = 0
    stack = [(c, 1) for c in reversed(tree.children) if isinstance(c, Tree)] if root else [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        size += 1
        if node.data == "name" and str(node.children[0]) in lets:
            d, n = lets[str(node.children[0])]
            size += n - 1
            if depth - 1 + d > MAX_DEPTH:
                raise _too_deep(_tree_span(node), True)
            if size > MAX_NODES and not root:
                raise _too_large(_tree_span(node))
            continue
        kids = [c for c in node.children if isinstance(c, Tree)]
        if not kids:
            continue
        if node.data in ("interval", "paren"):  # `always[a, b]` is one level; parentheses are free
            stack.extend((c, depth) for c in reversed(kids))
            continue
        if depth > MAX_DEPTH:
            raise _too_deep(_tree_span(node), False)
        stack.extend((c, depth + 1) for c in reversed(kids))
    if size > MAX_NODES and not root:
        raise _too_large(_tree_span(tree))


def _children(n) -> tuple:
    if isinstance(n, A.Pred):
        return (n.lhs, n.rhs)
    if isinstance(n, (A.Num, A.Var, A.Const)):
        return ()
    if isinstance(n, A.Neg):
        return (n.arg,)
    if isinstance(n, A.BinOp):
        return (n.left, n.right)
    if isinstance(n, A.Call):
        return n.args
    return A.children(n)


class Measure:
    """(depth, expanded size) of resolved AST nodes, memoised across calls on shared nodes.

    Depth counts the same levels as `check_tree` (leaves are not levels).  The memo holds the
    nodes themselves, so their ids stay valid.
    """

    def __init__(self):
        self._memo: dict[int, tuple[object, int, int]] = {}

    def __call__(self, root) -> tuple[int, int]:
        memo = self._memo
        stack = [(root, False)]
        while stack:
            node, done = stack.pop()
            if id(node) in memo:
                continue
            kids = _children(node)
            if not done:
                stack.append((node, True))
                stack.extend((k, False) for k in kids if id(k) not in memo)
                continue
            depth = 1 + max((memo[id(k)][1] for k in kids), default=-1)
            size = 1 + sum(memo[id(k)][2] for k in kids)
            memo[id(node)] = (node, depth, min(size, MAX_NODES + 1))
        return memo[id(root)][1:]


#: parametric definitions may call one another at most this deep (they cannot recurse)
MAX_CALL_DEPTH = 32


class Families:
    """Bounds on what indexed families expand to (parser.py's quantifiers and `let f(i) = ...`).

    The expanded formula obeys the same limits as one written out: MAX_NODES operators and
    operands, MAX_DEPTH levels; quantifier iterations count against MAX_NODES as they happen, so
    `and(i in 1..10^9) ...` is refused before it runs, not after.  Instances of a definition are
    resolved once per argument tuple and shared.
    """

    def __init__(self):
        self.used = False
        self.count = 0  # quantifier iterations so far
        self.size = 0  # nodes the innermost quantifier bodies expanded to so far
        self.quantifiers = 0  # quantifiers entered so far
        self.memo: dict[tuple, object] = {}
        self.active: list[str] = []

    def iterations(self, n: int, span: Span | None) -> None:
        self.count += n
        if self.count > MAX_NODES:
            raise StlsynthError(f"too large: the quantifiers expand to more than {MAX_NODES:,} "
                                "terms", span=span)

    def grow(self, nodes: int, span: Span | None) -> None:
        self.size += nodes
        if self.size > MAX_NODES:
            raise StlsynthError(f"too large: the quantifiers expand to more than {MAX_NODES:,} "
                                "operators and operands", span=span)

    def instance(self, name: str, values: tuple, span: Span | None, make):
        if name in self.active:
            raise StlsynthError(f"recursive definition: `{name}` refers to itself", span=span)
        key = (name, values)
        if key not in self.memo:
            if len(self.active) >= MAX_CALL_DEPTH:
                raise StlsynthError(f"nested too deeply: definitions call each other more than "
                                    f"{MAX_CALL_DEPTH} deep", span=span)
            self.active.append(name)
            try:
                self.memo[key] = make()
            finally:
                self.active.pop()
        return self.memo[key]

    @staticmethod
    def check_depth(formula, measure: Measure, span: Span | None) -> None:
        depth, size = measure(formula)
        if depth > MAX_DEPTH:
            raise StlsynthError(f"nested too deeply: more than {MAX_DEPTH} levels with the families "
                                "expanded", span=span)
        if size > MAX_NODES:
            raise StlsynthError(f"too large: more than {MAX_NODES:,} operators and operands with the "
                                "families expanded", span=span)


def predicate_count(formula) -> int:
    """Predicates in the expanded formula (shared nodes counted at every use), iteratively."""
    memo: dict[int, tuple[object, int]] = {}
    stack = [(formula, False)]
    while stack:
        node, done = stack.pop()
        if id(node) in memo:
            continue
        kids = A.children(node) if not isinstance(node, A.Pred) else ()
        if not done:
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in memo)
            continue
        memo[id(node)] = (node, 1 if isinstance(node, A.Pred) else sum(memo[id(k)][1] for k in kids))
    return memo[id(formula)][1]
