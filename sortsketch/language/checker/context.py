"""What the checker's stages share: the names found so far, their types, the errors.

The stages (:mod:`.declarations`, :mod:`.holes`, :mod:`.expressions`,
:mod:`.statements`) are functions that take one :class:`Context`, read what
earlier stages found in it, add what they find and report errors on it; the
entry points in :mod:`sortsketch.language.checker` build it and turn it into a
:class:`~sortsketch.language.program.Program`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sortsketch.errors import SketchError, Span
from sortsketch.language import ast
from sortsketch.language.program import (
    AnyType,
    HoleSpec,
    InputKind,
    LetInfo,
    ListType,
    TemporalOp,
    Type,
)

TEMPORAL = ("average", "delay", "debounce")
FUNCTIONS = ("abs", "min", "max", *TEMPORAL)


def type_name(t: AnyType | None) -> str:
    """A type as error messages name it (``list of number``; ``?`` when unknown)."""
    if isinstance(t, ListType):
        return f"list of {type_name(t.element)}"
    return t or "?"


def literal_type(value: ast.LiteralValue) -> AnyType | None:
    """A literal value's type; None for an empty list or one of mixed types."""
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if not value:
        return None
    first = literal_type(value[0])
    if first is None or any(literal_type(v) != first for v in value):
        return None
    return ListType(first)


@dataclass
class Deps:
    """What an expression's value depends on."""

    holes: set[str] = field(default_factory=set)
    dynamic: bool = False  # curState or a var
    static: bool = True  # literals, consts and holes only

    def add(self, other: Deps) -> None:
        """Depend on what ``other`` depends on too."""
        self.holes |= other.holes
        self.dynamic = self.dynamic or other.dynamic
        self.static = self.static and other.static


@dataclass
class Context:
    """One check's findings so far and its errors, in the order they were found."""

    sketch: ast.Sketch
    errors: list[SketchError] = field(default_factory=list)
    declared: dict[str, tuple[str, Span]] = field(default_factory=dict)
    consts: dict[str, ast.LiteralValue] = field(default_factory=dict)
    const_types: dict[str, AnyType] = field(default_factory=dict)
    vars: dict[str, tuple[Type, ast.Value]] = field(default_factory=dict)
    inputs: dict[str, InputKind] = field(default_factory=dict)
    outputs: dict[str, Type] = field(default_factory=dict)
    feedback: list[tuple[str, str]] = field(default_factory=list)
    holes: list[HoleSpec] = field(default_factory=list)
    hole_types: dict[str, Type] = field(default_factory=dict)
    let_decls: dict[str, ast.LetDecl] = field(default_factory=dict)
    lets: dict[str, LetInfo] = field(default_factory=dict)
    let_order: list[str] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    types: dict[ast.NodeKey, AnyType] = field(default_factory=dict)
    temporal: list[TemporalOp] = field(default_factory=list)
    temporal_keys: set[ast.NodeKey] = field(default_factory=set)
    let_stack: list[str] = field(default_factory=list)
    let_deps: dict[str, Deps] = field(default_factory=dict)
    failed_lets: dict[str, Deps] = field(default_factory=dict)  # lets whose type was not found
    in_init: bool = False
    grid_values: int = 0
    tick_ms: float = 100.0
    check_durations: bool = True  # off when re-typing a checked program (retype)

    def error(self, message: str, span: Span) -> None:
        """Report ``message`` at ``span`` of the sketch being checked."""
        self.errors.append(
            SketchError(message, span.point, self.sketch.filename, self.sketch.source)
        )


def resolve_literal(ctx: Context, lit: ast.Literal) -> ast.LiteralValue | None:
    """A literal's value, or its const's; None (reported) for an unknown const."""
    if lit.const_name is None:
        return lit.value
    if lit.const_name in ctx.consts:
        return ctx.consts[lit.const_name]
    ctx.error(f"unknown constant '{lit.const_name}'", ast.caret(lit))
    return None
