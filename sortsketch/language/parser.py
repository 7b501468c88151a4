"""Source text → :mod:`sortsketch.language.ast`.

We use lark (LALR(1) with its contextual lexer) rather than a hand-written
parser: the grammar in ``sortsketch.lark`` is the readable definition of the
syntax, lark reports every error with a line and column and the set of tokens
it expected, and the LALR tables are built once per process. This module only
maps lark's parse tree to the typed AST and lark's exceptions to
:class:`~sortsketch.errors.SketchError`.

lark builds its parse tree with positions (``propagate_positions``), and
:class:`_ToAst` turns it into AST nodes bottom-up without recursion
(lark's ``Transformer_NonRecursive``), so no nesting in the input can exhaust
Python's recursion limit here. Nesting is bounded right after parsing by
:func:`sortsketch.language.limits.check_sketch_limits`, before anything walks
the AST recursively. Sizes are bounded before lark sees the text
(:func:`check_source_size`).
"""

from __future__ import annotations

import json
import math
import re
from functools import cache
from importlib import resources
from typing import Any

import lark
from lark import Token, Transformer_NonRecursive, v_args
from lark.tree import Meta

from sortsketch.errors import SketchError, SortsketchError, Span
from sortsketch.language import ast
from sortsketch.language.limits import (
    MAX_LINE_CHARS,
    MAX_LIST_DEPTH,
    MAX_SOURCE_BYTES,
    check_sketch_limits,
)

_TOKEN_NAMES = {
    "NAME": "a name",
    "NUMBER": "a number",
    "STRING": "a string",
    "SIGN": "'-'",
    "$END": "end of file",
}


@cache
def _lark() -> lark.Lark:
    grammar = resources.files("sortsketch.language").joinpath("sortsketch.lark").read_text()
    return lark.Lark(
        grammar, parser="lalr", start="start", maybe_placeholders=True, propagate_positions=True
    )


def _span(item: Any) -> Span:
    """The span of a token, or of a rule's match (its lark ``meta``)."""
    if isinstance(item, Token):
        return Span(
            item.line or 1,
            item.column or 1,
            item.end_line or item.line or 1,
            item.end_column or item.column or 1,
            -1 if item.start_pos is None else item.start_pos,
            -1 if item.end_pos is None else item.end_pos,
        )
    if isinstance(item, Meta):
        return Span(
            item.line, item.column, item.end_line, item.end_column, item.start_pos, item.end_pos
        )
    return item.span


def _number(token: Token) -> float:
    value = float(str(token))
    if not math.isfinite(value):
        raise SketchError(
            f"number {token} is out of range (a number is a finite double, at most 1.8e308)",
            _span(token).point,
        )
    return value


def _string(token: Token) -> str:
    r"""A string literal's value: JSON escapes; other characters (a tab, say) as written.

    A lone UTF-16 surrogate (``"\ud800"``) is refused: such a string cannot be
    written as UTF-8, to a recording or a speech engine.
    """
    value = str(json.loads(str(token), strict=False))
    for i, ch in enumerate(value):
        if 0xD800 <= ord(ch) <= 0xDFFF:
            raise SketchError(
                f"a string may not hold a lone surrogate (\\u{ord(ch):04x}, character {i + 1})",
                _span(token).point,
            )
    return value


@v_args(meta=True)
class _ToAst(Transformer_NonRecursive[Token, tuple[ast.Decl, ...]]):
    """lark's tree (with positions) → AST nodes, bottom-up and without recursion.

    Each rule's ``meta`` is the node's span: from its first token to its last,
    the parentheses around an operand included in the enclosing node (lark's
    containers), so ``(a + b) * c`` spans from ``(`` to ``c``. Where messages
    point elsewhere (a binary node's operator, a declaration's name) the node's
    ``at`` says so.
    """

    # literals in declarations
    def signed_number(self, meta: Meta, c: list[Any]) -> ast.Literal:
        sign, num = c
        value = _number(num)
        return ast.Literal(_span(meta), -value if sign == "-" else value)

    def string(self, meta: Meta, c: list[Any]) -> Any:
        return _Lit(c[0], _string(c[0]))

    def true(self, meta: Meta, c: list[Any]) -> Any:
        return _Lit(c[0], True)

    def false(self, meta: Meta, c: list[Any]) -> Any:
        return _Lit(c[0], False)

    def list_literal(self, meta: Meta, c: list[Any]) -> ast.Literal:
        items = [_as_literal(x) for x in c[1:] if x is not None]
        bad = [x for x in items if x.const_name is not None]
        if bad:
            raise SketchError("list literals hold literals only, not names", bad[0].span.point)
        value = tuple(x.value for x in items if x.value is not None)  # no names: all kept
        if _list_depth(value) > MAX_LIST_DEPTH:
            raise SketchError(
                f"list nested too deeply (more than {MAX_LIST_DEPTH} levels)", _span(c[0]).point
            )
        return ast.Literal(_span(meta), value)

    def literal_name(self, meta: Meta, c: list[Any]) -> ast.Literal:
        return ast.Literal(_span(meta), None, const_name=str(c[0]))

    # expressions
    def number(self, meta: Meta, c: list[Any]) -> ast.Number:
        return ast.Number(_span(meta), _number(c[0]))

    def name(self, meta: Meta, c: list[Any]) -> ast.Name:
        return ast.Name(_span(meta), str(c[0]))

    def binary(self, meta: Meta, c: list[Any]) -> ast.Binary:
        left, op, right = c
        return ast.Binary(_span(meta), str(op), _expr(left), _expr(right), at=_span(op))

    def unary(self, meta: Meta, c: list[Any]) -> ast.Unary:
        op, operand = c
        return ast.Unary(_span(meta), str(op), _expr(operand))

    def ternary(self, meta: Meta, c: list[Any]) -> ast.Ternary:
        cond, q, then, orelse = c
        return ast.Ternary(_span(meta), _expr(cond), _expr(then), _expr(orelse), at=_span(q))

    def index(self, meta: Meta, c: list[Any]) -> ast.Index:
        target, bracket, idx = c
        return ast.Index(_span(meta), _expr(target), _expr(idx), at=_span(bracket))

    def call(self, meta: Meta, c: list[Any]) -> ast.Call:
        func, *args = c
        exprs = tuple(_expr(a) for a in args if a is not None)
        return ast.Call(_span(meta), str(func), _span(func), exprs)

    # statements
    def block(self, meta: Meta, c: list[Any]) -> tuple[ast.Stmt, ...]:
        return tuple(c)

    def assign(self, meta: Meta, c: list[Any]) -> ast.Assign:
        return ast.Assign(_span(meta), str(c[0]), _expr(c[1]))

    def emit(self, meta: Meta, c: list[Any]) -> ast.Emit:
        return ast.Emit(_span(meta), str(c[0]), _expr(c[1]))

    def return_stmt(self, meta: Meta, c: list[Any]) -> ast.Return:
        state = _span(c[0])
        return ast.Return(_span(meta), _string(c[0]), state, at=state)

    def if_stmt(self, meta: Meta, c: list[Any]) -> ast.If:
        cond, then, orelse = c
        if orelse is None:
            rest: tuple[ast.Stmt, ...] = ()
        elif isinstance(orelse, ast.If):
            rest = (orelse,)
        else:
            rest = orelse
        return ast.If(_span(meta), _expr(cond), then, rest)

    # declarations: messages point at the declared name (or the tick, the first state)
    def program_decl(self, meta: Meta, c: list[Any]) -> ast.ProgramDecl:
        return ast.ProgramDecl(_span(meta), str(c[0]), at=_span(c[0]))

    def tick_decl(self, meta: Meta, c: list[Any]) -> ast.TickDecl:
        # not _number: an infinite tick is the checker's to report, as a tick
        return ast.TickDecl(_span(meta), float(str(c[0])), _span(c[0]), at=_span(c[0]))

    def const_decl(self, meta: Meta, c: list[Any]) -> ast.ConstDecl:
        return ast.ConstDecl(_span(meta), str(c[0]), _as_literal(c[1]), at=_span(c[0]))

    def states_decl(self, meta: Meta, c: list[Any]) -> ast.StatesDecl:
        states = tuple((_string(t), _span(t)) for t in c)
        return ast.StatesDecl(_span(meta), states, at=_span(c[0]))

    def var_decl(self, meta: Meta, c: list[Any]) -> ast.VarDecl:
        return ast.VarDecl(_span(meta), str(c[0]), _as_literal(c[1]), at=_span(c[0]))

    def input_decl(self, meta: Meta, c: list[Any]) -> ast.InputDecl:
        return ast.InputDecl(_span(meta), str(c[0]), str(c[1]), _span(c[1]), at=_span(c[0]))

    def output_decl(self, meta: Meta, c: list[Any]) -> ast.OutputDecl:
        return ast.OutputDecl(_span(meta), str(c[0]), str(c[1]), _span(c[1]), at=_span(c[0]))

    def feedback_decl(self, meta: Meta, c: list[Any]) -> ast.FeedbackDecl:
        return ast.FeedbackDecl(_span(meta), str(c[0]), str(c[1]), _span(c[1]), at=_span(c[0]))

    def dist(self, meta: Meta, c: list[Any]) -> ast.Dist:
        kind, *args = c
        return ast.Dist(_span(meta), str(kind), tuple(a for a in args if a is not None))

    def dist_pos(self, meta: Meta, c: list[Any]) -> ast.DistArg:
        return ast.DistArg(_span(meta), _as_literal(c[0]))

    def dist_kw(self, meta: Meta, c: list[Any]) -> ast.DistArg:
        return ast.DistArg(_span(meta), _as_literal(c[1]), keyword=str(c[0]))

    def dist_weighted(self, meta: Meta, c: list[Any]) -> ast.DistArg:
        return ast.DistArg(_span(meta), _as_literal(c[0]), weight=_as_literal(c[1]))

    def hole_decl(self, meta: Meta, c: list[Any]) -> ast.HoleDecl:
        name, dist, init = c
        lit = None if init is None else _as_literal(init)
        return ast.HoleDecl(_span(meta), str(name), dist, lit, at=_span(name))

    def let_decl(self, meta: Meta, c: list[Any]) -> ast.LetDecl:
        return ast.LetDecl(_span(meta), str(c[0]), _expr(c[1]), at=_span(c[0]))

    def block_decl(self, meta: Meta, c: list[Any]) -> ast.BlockDecl:
        return ast.BlockDecl(_span(meta), str(c[0]), c[1])

    def start(self, meta: Meta, c: list[Any]) -> tuple[ast.Decl, ...]:
        return tuple(c)


def _list_depth(value: tuple[ast.LiteralValue, ...]) -> int:
    """How deeply ``value``'s lists nest, counting at most ``MAX_LIST_DEPTH + 1`` levels.

    Called for every list as it is reduced, so its items are at most
    ``MAX_LIST_DEPTH`` deep already: the loop is bounded, and never recursive.
    """
    depth = 1
    level = [x for x in value if isinstance(x, tuple)]
    while level and depth <= MAX_LIST_DEPTH:
        depth += 1
        level = [x for item in level for x in item if isinstance(x, tuple)]
    return depth


class _Lit:
    """A string/bool token that is an expression or a declaration literal by context."""

    def __init__(self, token: Token, value: str | bool):
        self.span = _span(token)
        self.value = value


def _expr(item: Any) -> ast.Expr:
    if isinstance(item, _Lit):
        if isinstance(item.value, bool):
            return ast.Bool(item.span, item.value)
        return ast.String(item.span, item.value)
    if isinstance(item, ast.Literal):
        # a signed number literal where an expression was expected cannot occur:
        # the grammar only builds signed_number inside declarations.
        raise AssertionError("literal in expression position")
    return item


def _as_literal(item: Any) -> ast.Literal:
    if isinstance(item, ast.Literal):
        return item
    if isinstance(item, _Lit):
        return ast.Literal(item.span, item.value)
    raise AssertionError(f"not a literal: {item!r}")


def _describe(names: set[str] | frozenset[str], parser: lark.Lark) -> str:
    by_name = {t.name: t for t in parser.terminals}
    shown = set()
    for name in names:
        term = by_name.get(name)
        if name in _TOKEN_NAMES:
            shown.add(_TOKEN_NAMES[name])
        elif term is not None and term.pattern.type == "str":
            shown.add(f"'{term.pattern.value}'")
        elif term is not None and name in ("EQOP", "RELOP", "ADDOP", "MULOP", "UNOP"):
            shown.add("an operator")
        else:
            shown.add(name.lower())
    ordered = sorted(shown)
    if len(ordered) == 1:
        return ordered[0]
    return "one of " + ", ".join(ordered)


def _token_text(token: Token) -> str:
    if token.type == "$END":
        return "end of file"
    return f"'{token}'"


def check_source_size(source: str, filename: str = "<sketch>") -> None:
    r"""Raise if ``source`` is too large, has too long a line or a line break but \n.

    The line error shows no source line (it would be the over-long line).
    Windows line ends (\r\n) are accepted.
    """
    if len(source) > MAX_SOURCE_BYTES or len(source.encode("utf-8", "replace")) > MAX_SOURCE_BYTES:
        raise SortsketchError(
            f"{filename}: error: the sketch is larger than {MAX_SOURCE_BYTES} bytes"
        )
    for number, line in enumerate(source.split("\n"), start=1):
        if len(line) > MAX_LINE_CHARS:
            raise SketchError(
                f"line too long (more than {MAX_LINE_CHARS} characters)",
                Span(number, MAX_LINE_CHARS + 1),
                filename,
            )
        found = _OTHER_BREAKS.search(line)
        if found is not None:
            # lark counts lines by \n only; str.splitlines, which messages and
            # rewrites use, also breaks at these: the two would disagree
            raise SketchError(
                f"a line break other than \\n ({_show_char(found.group()[0])}) is not allowed",
                Span(number, found.start() + 1),
                filename,
                source,
            )


_OTHER_BREAKS = re.compile("\r(?!$)|[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")
"""Characters ``str.splitlines`` breaks lines at, besides \\n (and \\r\\n)."""


def _show_char(char: str) -> str:
    return f"'{char}'" if char.isprintable() else f"U+{ord(char):04X}"


def parse(source: str, filename: str = "<sketch>") -> ast.Sketch:
    """Parse SoRTSketch source into an AST; raise :class:`SketchError` on a syntax error.

    Also raises (:class:`~sortsketch.errors.SortsketchError` subclasses) when
    the source or the parsed sketch exceeds a limit of
    :mod:`sortsketch.language.limits`.
    """
    check_source_size(source, filename)
    parser = _lark()
    try:
        tree = parser.parse(source)
    except lark.exceptions.UnexpectedCharacters as e:
        pos = e.pos_in_stream
        char = source[pos] if pos is not None and pos < len(source) else "?"
        raise SketchError(
            f"unexpected character {_show_char(char)}", Span(e.line, e.column), filename, source
        ) from None
    except lark.exceptions.UnexpectedToken as e:
        token = e.token
        # lark gives the end-of-file token the position of the last real token
        at_end = token.type == "$END" or token.line is None or token.column is None
        line = _last_line(source) if at_end else token.line
        col = _end_column(source) if at_end else token.column
        # `accepts` is the full set; `expected` drops keywords that also match NAME
        expected = _describe(e.accepts or e.expected, parser)
        raise SketchError(
            f"unexpected {_token_text(token)}, expected {expected}",
            Span(line, col),
            filename,
            source,
        ) from None
    except lark.exceptions.UnexpectedEOF as e:
        expected = _describe(set(e.expected), parser)
        raise SketchError(
            f"unexpected end of file, expected {expected}",
            Span(_last_line(source), _end_column(source)),
            filename,
            source,
        ) from None
    try:
        decls = _ToAst().transform(tree)
    except lark.exceptions.VisitError as e:  # lark wraps what a rule raises
        if not isinstance(e.orig_exc, SketchError):
            raise
        raise e.orig_exc.located(filename, source) from None
    sketch = ast.Sketch(decls, filename, source)
    check_sketch_limits(sketch)
    return sketch


def _last_line(source: str) -> int:
    return max(1, len(source.rstrip("\n").splitlines()))


def _end_column(source: str) -> int:
    lines = source.rstrip("\n").splitlines()
    return len(lines[-1]) + 1 if lines else 1
