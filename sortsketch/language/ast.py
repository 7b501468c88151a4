"""The typed syntax tree of a SoRTSketch program, and the one traversal over it.

Frozen dataclasses, each carrying the :class:`~sortsketch.errors.Span` of the
source it was parsed from, start and end (lark's ``propagate_positions``): a
``Binary`` node spans from its left operand to its right operand, a statement
or declaration from its first token to its ``;`` or ``}``.
:func:`source_text` cuts a node's text from the source by its span; messages
point at :func:`caret` (a binary node's operator, a declaration's name, else
the first character). The parser builds the nodes of a sketch; the vectorized
engine's rewrite (:mod:`sortsketch.engine.rewrite`) builds a few more, each
with the span of the source it stands for. Expression nodes are hashable and
keyed by their span and kind (:func:`node_key`), which the engines use to keep
per-node state (a temporal operator's history, say).

The traversal: :func:`children` (an expression's sub-expressions),
:func:`with_children` (the same node over new ones), :func:`walk_stmts` and
:func:`stmt_exprs` (a block's statements and the expressions they hold), and
:func:`subexprs` (every node of an expression, without recursion) and
:func:`names` (the names among them).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace

from sortsketch.errors import Span

Value = float | bool | str
"""A runtime value: every number is a float64, plus bools and strings."""

LiteralValue = float | bool | str | tuple["LiteralValue", ...]
"""A literal in a declaration: a value or a constant list of literals."""


NodeKey = tuple[int, int, str]
"""Identifies an expression node within one source: its start and end offsets and its kind.

No two nodes of one kind in a program share both ends (parentheses are not
nodes; a node nested in another of its kind is strictly shorter).
"""


@dataclass(frozen=True)
class Node:
    """A piece of source: ``span`` is where it starts and ends.

    ``at`` is where messages about it point when that is not its first
    character (a binary node's operator, a declaration's name); see :func:`caret`.
    """

    span: Span = field(compare=True)
    at: Span | None = field(default=None, kw_only=True, compare=False)


def node_key(node: Node) -> NodeKey:
    """The node's identity within its source (stable across copies and pickling)."""
    return (node.span.start_pos, node.span.end_pos, type(node).__name__)


def caret(node: Node) -> Span:
    """The position messages about ``node`` point at (a point span, no end)."""
    return (node.at or node.span).point


def source_text(node: Node, source: str) -> str:
    """The source text ``node`` was parsed from (``source`` is its sketch's whole text)."""
    span = node.span
    if not 0 <= span.start_pos <= span.end_pos <= len(source):
        raise ValueError(f"node at {span.line}:{span.column} has no offsets in this source")
    return source[span.start_pos : span.end_pos]


# Expressions ---------------------------------------------------------------


@dataclass(frozen=True)
class Expr(Node):
    """An expression: evaluated to a :data:`Value` each tick."""


@dataclass(frozen=True)
class Number(Expr):
    """A number literal (a float64)."""

    value: float


@dataclass(frozen=True)
class String(Expr):
    """A string literal, its escapes decoded."""

    value: str


@dataclass(frozen=True)
class Bool(Expr):
    """``true`` or ``false``."""

    value: bool


@dataclass(frozen=True)
class Name(Expr):
    """A name: a const, hole, var, input, let, or ``curState``."""

    id: str


@dataclass(frozen=True)
class Unary(Expr):
    """``!x`` or ``-x``; messages point at the operator, where it starts."""

    op: str  # "!" or "-"
    operand: Expr


@dataclass(frozen=True)
class Binary(Expr):
    """``left op right``, spanning from ``left`` to ``right``; messages point at ``op``."""

    op: str  # || && == != < <= > >= + - * / %
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Ternary(Expr):
    """``cond ? then : orelse``; messages point at the ``?``."""

    cond: Expr
    then: Expr
    orelse: Expr


@dataclass(frozen=True)
class Call(Expr):
    """``func(args)``: a built-in or temporal operator (``func_span`` is the name)."""

    func: str
    func_span: Span
    args: tuple[Expr, ...]


@dataclass(frozen=True)
class Index(Expr):
    """``target[index]``, a const list's element; messages point at the ``[``."""

    target: Expr
    index: Expr


def children(e: Expr) -> tuple[Expr, ...]:
    """An expression's sub-expressions, in source order (the one traversal every stage uses)."""
    if isinstance(e, Unary):
        return (e.operand,)
    if isinstance(e, Binary):
        return (e.left, e.right)
    if isinstance(e, Ternary):
        return (e.cond, e.then, e.orelse)
    if isinstance(e, Index):
        return (e.target, e.index)
    if isinstance(e, Call):
        return e.args
    return ()


def with_children(e: Expr, new: Sequence[Expr]) -> Expr:
    """``e`` over the sub-expressions ``new`` (in :func:`children` order), span kept.

    ``e`` itself when they are the same objects, so an unchanged tree is not copied.
    """
    old = children(e)
    if len(new) != len(old):
        raise ValueError(f"{type(e).__name__} has {len(old)} children, not {len(new)}")
    if all(a is b for a, b in zip(old, new, strict=True)):
        return e
    if isinstance(e, Unary):
        return replace(e, operand=new[0])
    if isinstance(e, Binary):
        return replace(e, left=new[0], right=new[1])
    if isinstance(e, Ternary):
        return replace(e, cond=new[0], then=new[1], orelse=new[2])
    if isinstance(e, Index):
        return replace(e, target=new[0], index=new[1])
    assert isinstance(e, Call)
    return replace(e, args=tuple(new))


def subexprs(e: Expr) -> Iterator[Expr]:
    """``e`` and every expression inside it, parents before children, without recursion."""
    stack = [e]
    while stack:
        node = stack.pop()
        yield node
        stack.extend(reversed(children(node)))


def names(e: Expr) -> Iterator[str]:
    """Every name ``e`` mentions, in source order, repeats included."""
    return (node.id for node in subexprs(e) if isinstance(node, Name))


# Literals in declarations ----------------------------------------------------


@dataclass(frozen=True)
class Literal(Node):
    """A literal, or a reference to a const (resolved by the checker)."""

    value: LiteralValue | None
    const_name: str | None = None


# Statements ------------------------------------------------------------------


@dataclass(frozen=True)
class Stmt(Node):
    """A statement of an ``init`` or ``transition`` block, spanning to its ``;`` or ``}``."""


@dataclass(frozen=True)
class Assign(Stmt):
    """``name = expr;`` (a var)."""

    name: str
    expr: Expr


@dataclass(frozen=True)
class Emit(Stmt):
    """``output(expr);``."""

    output: str
    expr: Expr


@dataclass(frozen=True)
class Return(Stmt):
    """``return "state";``; messages point at the state (``state_span``)."""

    state: str
    state_span: Span


@dataclass(frozen=True)
class If(Stmt):
    """``if (cond) { then } else { orelse }`` (``else if`` nests an ``If`` in ``orelse``)."""

    cond: Expr
    then: tuple[Stmt, ...]
    orelse: tuple[Stmt, ...]


def walk_stmts(stmts: Sequence[Stmt]) -> Iterator[Stmt]:
    """Every statement of a block, nested ones included, in source order."""
    for s in stmts:
        yield s
        if isinstance(s, If):
            yield from walk_stmts(s.then)
            yield from walk_stmts(s.orelse)


def stmt_exprs(stmts: Sequence[Stmt]) -> list[Expr]:
    """The expressions a block's statements hold (values, conditions), in source order."""
    out: list[Expr] = []
    for s in walk_stmts(stmts):
        if isinstance(s, Assign | Emit):
            out.append(s.expr)
        elif isinstance(s, If):
            out.append(s.cond)
    return out


def map_stmts(stmts: Sequence[Stmt], fn: Callable[[Expr], Expr]) -> tuple[Stmt, ...]:
    """The block with every expression its statements hold replaced by ``fn(expr)``."""
    out: list[Stmt] = []
    for s in stmts:
        if isinstance(s, Assign | Emit):
            out.append(replace(s, expr=fn(s.expr)))
        elif isinstance(s, If):
            out.append(
                replace(s, cond=fn(s.cond), then=map_stmts(s.then, fn), orelse=map_stmts(s.orelse, fn))
            )
        else:
            out.append(s)
    return tuple(out)


# Declarations ----------------------------------------------------------------


@dataclass(frozen=True)
class Decl(Node):
    """A top-level declaration, spanning from its first token to its ``;`` or ``}``."""


@dataclass(frozen=True)
class NamedDecl(Decl):
    """A declaration of a name; messages point at the name."""

    name: str


@dataclass(frozen=True)
class ProgramDecl(NamedDecl):
    """``program NAME;``."""


@dataclass(frozen=True)
class TickDecl(Decl):
    """``tick MS;`` (``ms_span`` is the number)."""

    ms: float
    ms_span: Span


@dataclass(frozen=True)
class ConstDecl(NamedDecl):
    """``const NAME = LITERAL;``."""

    value: Literal


@dataclass(frozen=True)
class StatesDecl(Decl):
    """``states "a", "b", ...;``: each state with its span; messages point at the first."""

    states: tuple[tuple[str, Span], ...]


@dataclass(frozen=True)
class VarDecl(NamedDecl):
    """``var NAME = LITERAL;``."""

    init: Literal


@dataclass(frozen=True)
class TypedDecl(NamedDecl):
    """``input``, ``output`` and ``feedback``: a name and a kind word."""

    kind: str
    kind_span: Span


@dataclass(frozen=True)
class InputDecl(TypedDecl):
    """``input NAME: KIND;``."""


@dataclass(frozen=True)
class OutputDecl(TypedDecl):
    """``output NAME: TYPE;``."""


@dataclass(frozen=True)
class FeedbackDecl(TypedDecl):
    """``feedback NAME: KIND;``."""


@dataclass(frozen=True)
class DistArg(Node):
    """One argument of a distribution: ``LIT``, ``NAME=LIT`` or ``LIT: WEIGHT``."""

    value: Literal
    keyword: str | None = None
    weight: Literal | None = None


@dataclass(frozen=True)
class Dist(Node):
    """A hole's distribution, ``KIND(ARGS)``, spanning to its ``)``."""

    kind: str
    args: tuple[DistArg, ...]


@dataclass(frozen=True)
class HoleDecl(NamedDecl):
    """``hole NAME ~ DIST [= LITERAL];``."""

    dist: Dist
    init: Literal | None


@dataclass(frozen=True)
class LetDecl(NamedDecl):
    """``let NAME = EXPR;`` (or ``NAME = EXPR;`` at the top level)."""

    expr: Expr


@dataclass(frozen=True)
class BlockDecl(Decl):
    """``init { ... }`` or ``transition { ... }``."""

    keyword: str
    body: tuple[Stmt, ...]


@dataclass(frozen=True)
class Sketch:
    """A parsed source file: its declarations in source order."""

    decls: tuple[Decl, ...]
    filename: str
    source: str
