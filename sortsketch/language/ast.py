"""The typed syntax tree of a SoRTSketch program.

Frozen dataclasses, each carrying the :class:`~sortsketch.errors.Span` of its
first character so that the checker (and runtime errors) can point at the
source. The parser builds these; nothing else constructs them. Expression nodes
are hashable and compared by identity of their position and content, which the
engines use to key per-node state (a temporal operator's history, say).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sortsketch.errors import Span

Value = float | bool | str
"""A runtime value: every number is a float64, plus bools and strings."""

LiteralValue = float | bool | str | tuple["LiteralValue", ...]
"""A literal in a declaration: a value or a constant list of literals."""


NodeKey = tuple[int, int, str]
"""Identifies an expression node within one source: no two share a position and kind."""


@dataclass(frozen=True)
class Node:
    span: Span = field(compare=True)


def node_key(node: Node) -> NodeKey:
    """The node's identity within its source (stable across copies and pickling)."""
    return (node.span.line, node.span.column, type(node).__name__)


# Expressions ---------------------------------------------------------------


@dataclass(frozen=True)
class Expr(Node):
    pass


@dataclass(frozen=True)
class Number(Expr):
    value: float


@dataclass(frozen=True)
class String(Expr):
    value: str


@dataclass(frozen=True)
class Bool(Expr):
    value: bool


@dataclass(frozen=True)
class Name(Expr):
    id: str


@dataclass(frozen=True)
class Unary(Expr):
    op: str  # "!" or "-"
    operand: Expr


@dataclass(frozen=True)
class Binary(Expr):
    op: str  # || && == != < <= > >= + - * / %
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Ternary(Expr):
    cond: Expr
    then: Expr
    orelse: Expr


@dataclass(frozen=True)
class Call(Expr):
    func: str
    func_span: Span
    args: tuple[Expr, ...]


@dataclass(frozen=True)
class Index(Expr):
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


# Literals in declarations ----------------------------------------------------


@dataclass(frozen=True)
class Literal(Node):
    """A literal, or a reference to a const (resolved by the checker)."""

    value: LiteralValue | None
    const_name: str | None = None


# Statements ------------------------------------------------------------------


@dataclass(frozen=True)
class Stmt(Node):
    pass


@dataclass(frozen=True)
class Assign(Stmt):
    name: str
    expr: Expr


@dataclass(frozen=True)
class Emit(Stmt):
    output: str
    expr: Expr


@dataclass(frozen=True)
class Return(Stmt):
    state: str
    state_span: Span


@dataclass(frozen=True)
class If(Stmt):
    cond: Expr
    then: tuple[Stmt, ...]
    orelse: tuple[Stmt, ...]


# Declarations ----------------------------------------------------------------


@dataclass(frozen=True)
class Decl(Node):
    pass


@dataclass(frozen=True)
class NamedDecl(Decl):
    name: str


@dataclass(frozen=True)
class ProgramDecl(NamedDecl):
    pass


@dataclass(frozen=True)
class TickDecl(Decl):
    ms: float
    ms_span: Span


@dataclass(frozen=True)
class ConstDecl(NamedDecl):
    value: Literal


@dataclass(frozen=True)
class StatesDecl(Decl):
    states: tuple[tuple[str, Span], ...]


@dataclass(frozen=True)
class VarDecl(NamedDecl):
    init: Literal


@dataclass(frozen=True)
class TypedDecl(NamedDecl):
    """``input``, ``output`` and ``feedback``: a name and a kind word."""

    kind: str
    kind_span: Span


@dataclass(frozen=True)
class InputDecl(TypedDecl):
    pass


@dataclass(frozen=True)
class OutputDecl(TypedDecl):
    pass


@dataclass(frozen=True)
class FeedbackDecl(TypedDecl):
    pass


@dataclass(frozen=True)
class DistArg(Node):
    """One argument of a distribution: ``LIT``, ``NAME=LIT`` or ``LIT: WEIGHT``."""

    value: Literal
    keyword: str | None = None
    weight: Literal | None = None


@dataclass(frozen=True)
class Dist(Node):
    kind: str
    args: tuple[DistArg, ...]


@dataclass(frozen=True)
class HoleDecl(NamedDecl):
    dist: Dist
    init: Literal | None


@dataclass(frozen=True)
class LetDecl(NamedDecl):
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
