"""Where a statement ends: the post-lexer between Lark's lexer and the LALR parser.

Newlines used to be plain whitespace, so `let obstacle = x*x <= R*R` followed by a line
`(always[0, 10] ...)` parsed as the call `R(always ...)`.  The rule now:

* a definition (`param`, `let`, `NAME :=`, `signal`) ends with `;` or at the end of its line,
  unless a bracket is still open, the line ends in an operator that needs a right operand
  (`+`, `and`, `=`, `,`, `always[0, 5]`, a quantifier header ...), or the next line starts with
  `and`, `or` or `implies` (any spelling);
* the final formula may span lines freely (nothing follows it).

The grammar sees the ends of definitions as `_NL` tokens and no other newline.  The post-lexer
also marks the `and` / `or` that open a quantifier (`and(i in 1..N) ...`): an `and` followed by
`( NAME in` and something other than `[` (which would be `x in [lo, hi]`).
"""

from __future__ import annotations

from lark import Token
from lark.lark import PostLex

#: operators after which an expression needs a right operand: a line ending in one continues
_CONTINUES = frozenset({
    "+", "-", "*", "/", "^", "**", ">=", "<=", ">", "<", "==", "!=", "=", ":=", ",", ":", "..",
    "in", "not", "!", "next", "and", "&&", "&", "/\\", "or", "||", "|", "\\/", "implies", "->", "=>",
})
#: operators that may start a continuation line of a definition
_LEADING = frozenset({"and", "&&", "&", "/\\", "or", "||", "|", "\\/", "implies", "->", "=>"})
#: temporal keywords: the interval after one is followed by an operand
_TEMPORAL = frozenset({"ALWAYS", "EVENTUALLY", "UNTIL", "RELEASE", "ONCE", "HISTORICALLY", "SINCE",
                       "TRIGGER"})
_DEFINES = frozenset({"PARAM", "LET", "SIGNAL", "SIGNALS"})
_OPEN, _CLOSE = {"(": ")", "[": "]"}, {")", "]"}
_QUANTIFIER = {"AND": "QAND", "OR": "QOR"}


def _continues(tok: Token) -> bool:
    return tok.type not in ("NAME", "NUMBER") and (tok.value in _CONTINUES or tok.type in _TEMPORAL)


def _is_quantifier(toks: list[Token], i: int) -> bool:
    """`and ( NAME in X` with X not `[`: the header of a quantified and/or."""
    ahead = [t for t in toks[i + 1:i + 8] if t.type != "_NL"][:4]
    return (len(ahead) == 4 and ahead[0].value == "(" and ahead[1].type == "NAME"
            and ahead[2].type == "IN" and ahead[3].value != "[")


class StatementEnds(PostLex):
    """Keep the newlines that end a definition (as `_NL`), drop every other one."""

    always_accept = ("_NL",)

    def process(self, stream):
        toks = list(stream)  # spec files are small; the whole list makes look-ahead trivial
        brackets: list[str] = []  # per open bracket: "interval" / "header" / "plain"
        in_definition = False
        at_start = True  # the next token starts a statement
        last: Token | None = None
        last_continues = False
        for i, tok in enumerate(toks):
            if tok.type == "_NL":
                if (not in_definition or brackets or last_continues
                        or self._next_leads(toks, i)):
                    continue
                in_definition, at_start = False, True
                last, last_continues = tok, False
                yield tok
                continue
            if at_start:
                nxt = toks[i + 1] if i + 1 < len(toks) else None
                in_definition = tok.type in _DEFINES or (
                    tok.type == "NAME" and nxt is not None and nxt.value == ":=")
                at_start = False
            if tok.type in _QUANTIFIER and _is_quantifier(toks, i):
                tok = Token.new_borrow_pos(_QUANTIFIER[tok.type], tok.value, tok)
            continues = _continues(tok)
            if tok.value in _OPEN and tok.type in ("LPAR", "LSQB"):
                kind = ("interval" if last is not None and last.type in _TEMPORAL else
                        "header" if last is not None and last.type in ("QAND", "QOR") else "plain")
                brackets.append(kind)
            elif tok.value in _CLOSE and tok.type in ("RPAR", "RSQB") and brackets:
                continues = brackets.pop() != "plain"
            elif tok.value == ";" and not brackets:
                in_definition, at_start = False, True
            last, last_continues = tok, continues
            yield tok

    @staticmethod
    def _next_leads(toks: list[Token], i: int) -> bool:
        """Whether the next line starts with and/or/implies (not a quantifier): a continuation."""
        for j in range(i + 1, len(toks)):
            if toks[j].type != "_NL":
                return (toks[j].value in _LEADING and toks[j].type not in ("NAME", "NUMBER")
                        and not (toks[j].type in _QUANTIFIER and _is_quantifier(toks, j)))
        return False
