"""The checked program: what the checker hands to the engines.

A :class:`Program` is immutable and holds everything the engines need: the
declarations resolved into tables, each expression's type, each ``let``'s
dependencies, and the temporal operators in evaluation order. Holes are not
bound here: a program is compiled once and evaluated under many hole
assignments ("parse once, evaluate many").
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sortsketch.errors import Span, UsageError
from sortsketch.kinds import FeedbackKind, InputKind
from sortsketch.language import ast

Type = Literal["number", "bool", "string"]


@dataclass(frozen=True)
class ListType:
    """The type of a constant list: its element type."""

    element: Type | ListType


AnyType = Type | ListType


@dataclass(frozen=True)
class HoleSpec:
    """A hole: its value grid, prior over that grid and initial value.

    ``grid`` has the values the repair enumerates, in grid order; ``prior``
    has shape ``(len(grid),)`` and sums to 1. ``low``/``high`` bound a number
    hole's admissible values (for ``--set`` and initial values). ``span`` is
    the whole declaration (``hole`` to ``;``), ``dist_span`` its distribution
    and ``dist_text`` that distribution as written.
    """

    name: str
    type: Type
    grid: tuple[ast.Value, ...]
    prior: np.ndarray = field(compare=False)
    init: ast.Value
    span: Span
    low: float | None = None
    high: float | None = None
    dist_text: str = ""
    dist_span: Span | None = None

    def check_value(self, value: ast.Value) -> ast.Value:
        """Return ``value`` if it is admissible for this hole, else raise :class:`UsageError`."""
        if self.type == "number":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise UsageError(f"hole '{self.name}' takes a number, not {value!r}")
            value = float(value)
        if self.type == "number" and self.low is not None and self.high is not None:
            v = float(value)
            if math.isnan(v) or not self.low <= v <= self.high:
                raise UsageError(
                    f"value {_fmt(v)} for hole '{self.name}' is outside its range "
                    f"[{_fmt(self.low)}, {_fmt(self.high)}]"
                )
            return v
        if self.type == "bool" and not isinstance(value, bool):
            raise UsageError(f"hole '{self.name}' takes true or false, not {value!r}")
        if value not in self.grid or type(value) is not type(self.grid[0]):
            choices = ", ".join(_fmt(v) for v in self.grid)
            raise UsageError(f"hole '{self.name}' takes one of {choices}, not {_fmt(value)}")
        return value

    def parse_value(self, text: str) -> ast.Value:
        """Parse a command-line value (``--set NAME=TEXT``) for this hole."""
        if self.type == "number":
            try:
                value: ast.Value = float(text)
            except ValueError:
                raise UsageError(f"hole '{self.name}' takes a number, not '{text}'") from None
        elif self.type == "bool":
            if text not in ("true", "false"):
                raise UsageError(f"hole '{self.name}' takes true or false, not '{text}'")
            value = text == "true"
        else:
            value = text[1:-1] if len(text) >= 2 and text[0] == text[-1] == '"' else text
        return self.check_value(value)


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


@dataclass(frozen=True)
class LetInfo:
    """A named signal, with what it depends on.

    ``holes``: the holes its value depends on (transitively). ``dynamic``: it
    depends on ``curState`` or a ``var`` (so it cannot feed a temporal operator).
    """

    name: str
    expr: ast.Expr
    type: AnyType
    holes: frozenset[str]
    dynamic: bool
    span: Span


@dataclass(frozen=True)
class TemporalOp:
    """One ``average``/``delay``/``debounce`` call site, evaluated every tick.

    ``index`` is the call's position in :attr:`Program.temporal`, which lists
    call sites so that every operator comes after the ones nested in its
    argument. ``holes`` are the holes its value depends on (argument and
    duration).
    """

    index: int
    op: str
    call: ast.Call
    arg: ast.Expr
    duration: ast.Expr
    arg_type: Type
    holes: frozenset[str]


@dataclass(frozen=True)
class Program:
    """A checked SoRTSketch program, ready for the interpreter and the vectorized engine."""

    name: str
    filename: str
    source: str
    content_hash: str
    tick_ms: float
    states: tuple[str, ...]
    consts: Mapping[str, ast.LiteralValue]
    vars: Mapping[str, tuple[Type, ast.Value]]
    inputs: Mapping[str, InputKind]
    outputs: Mapping[str, Type]
    feedback: tuple[tuple[str, FeedbackKind], ...]
    holes: tuple[HoleSpec, ...]
    lets: Mapping[str, LetInfo]
    let_order: tuple[str, ...]
    init: tuple[ast.Stmt, ...]
    transition: tuple[ast.Stmt, ...]
    temporal: tuple[TemporalOp, ...]
    temporal_index: Mapping[ast.NodeKey, int] = field(compare=False)
    types: Mapping[ast.NodeKey, AnyType] = field(compare=False)

    def hole(self, name: str) -> HoleSpec:
        """The hole named ``name``; an unknown name is a :class:`UsageError`."""
        for h in self.holes:
            if h.name == name:
                return h
        known = ", ".join(h.name for h in self.holes) or "none"
        raise UsageError(f"unknown hole '{name}' (holes: {known})")

    def initial_holes(self) -> dict[str, ast.Value]:
        """The holes at their initial values, in declaration order."""
        return {h.name: h.init for h in self.holes}

    def bind(self, overrides: Mapping[str, ast.Value] | None = None) -> dict[str, ast.Value]:
        """Initial hole values overridden by ``overrides`` (checked), in declaration order."""
        holes = self.initial_holes()
        for name, value in (overrides or {}).items():
            holes[name] = self.hole(name).check_value(value)
        return holes

    def bind_recorded(self, values: Mapping[str, ast.Value]) -> dict[str, ast.Value]:
        """Initial hole values overridden by the values a recording says it ran with.

        Lenient where :meth:`bind` is strict, because a recording states what
        ran, not what a user asks for: a number hole takes any number but NaN
        (in its range and grid or not, infinities included), e.g. the
        ``±Number.MAX_VALUE`` sentinels of the authors' JS recordings; a string
        hole takes any string. Only a value of the wrong type is refused. A
        name the sketch lacks is ignored: a recording made before a hole was
        removed or renamed still replays (its ``sketch_hash`` says the sketch
        changed), as the review page does.

        Raises:
            UsageError: a value of the wrong type for its hole (or NaN).
        """
        holes = self.initial_holes()
        specs = {h.name: h for h in self.holes}
        for name, value in values.items():
            spec = specs.get(name)
            if spec is None:
                continue
            shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
            if spec.type == "number":
                number = math.nan
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    try:
                        number = float(value)
                    except OverflowError:  # an int beyond a double's range
                        number = math.nan
                if math.isnan(number):
                    raise UsageError(f"recorded value {shown} for hole '{name}' is not a number")
                holes[name] = number
            elif spec.type == "bool":
                if not isinstance(value, bool):
                    raise UsageError(f"recorded value {shown} for hole '{name}' is not a bool")
                holes[name] = value
            else:
                if not isinstance(value, str):
                    raise UsageError(f"recorded value {shown} for hole '{name}' is not a string")
                holes[name] = value
        return holes

    def admitting(self, holes: Mapping[str, ast.Value]) -> Program:
        """This program with hole specs that admit ``holes`` as they are.

        It is the program to run a recording's own holes on (see :meth:`bind_recorded`).

        A recording may hold values outside a hole's range or grid (an imported JS
        recording's ``±Number.MAX_VALUE``, a sketch whose grid changed since); the
        engines run any value of the right type, but :meth:`bind` (which the
        runtime and the interpreter call) checks ranges and grids, as it must for
        user input. Here each number hole's range is widened to every number but
        NaN, and a string hole's grid gains the value given; names, types,
        statements and the content hash are unchanged, so the run is the sketch's.
        """
        specs = []
        for spec in self.holes:
            value = holes.get(spec.name, spec.init)
            if spec.type == "number":
                spec = dataclasses.replace(spec, low=-math.inf, high=math.inf)
            elif spec.type == "string" and isinstance(value, str) and value not in spec.grid:
                spec = dataclasses.replace(spec, grid=(*spec.grid, value))
            specs.append(spec)
        return dataclasses.replace(self, holes=tuple(specs))

    def type_of(self, expr: ast.Expr) -> AnyType:
        """``expr``'s type (every expression of a checked program has one)."""
        return self.types[ast.node_key(expr)]

    @property
    def grid_size(self) -> int:
        """The number of points of the holes' joint grid."""
        return math.prod(len(h.grid) for h in self.holes)
