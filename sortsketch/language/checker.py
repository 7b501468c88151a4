"""AST → :class:`~sortsketch.language.program.Program`: names, types and static rules.

The checker resolves every name, infers every expression's type, builds the
holes' grids and priors, orders the ``let`` signals and the temporal operators,
and enforces the rules the engines rely on: a temporal operator's argument does
not depend on ``curState`` or a ``var``; its duration is static (literals,
consts and holes only) and, for the holes' grid values, a finite window of at
most :data:`~sortsketch.language.limits.MAX_WINDOW_TICKS` ticks; a list is
only indexed, by the name of its const (no let or ``?:`` holds a list: the
engines hold one value per grid point and tick). All errors found are reported
together, in source order (at most :data:`~sortsketch.language.limits.MAX_ERRORS`).
Sizes and nesting are bounded before the checker runs
(:mod:`sortsketch.language.limits`), so its recursion stays shallow.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sortsketch.errors import SketchError, SketchErrors, Span
from sortsketch.language import ast
from sortsketch.language.distributions import DistError, Grid, default_init, make_grid
from sortsketch.language.limits import MAX_TOTAL_GRID_VALUES, MAX_WINDOW_TICKS, first_errors
from sortsketch.language.program import (
    AnyType,
    HoleSpec,
    InputKind,
    LetInfo,
    ListType,
    Program,
    TemporalOp,
    Type,
)

TEMPORAL = ("average", "delay", "debounce")
FUNCTIONS = ("abs", "min", "max", *TEMPORAL)
_INPUT_KINDS = ("number", "bool", "event")
_OUTPUT_TYPES = ("number", "bool", "string")
_FEEDBACK_KINDS = ("back", "next")

MAX_DURATION_CHECKS = 10_000
"""Durations that depend on holes are evaluated at check time for every
combination of those holes' grid values, when there are at most this many (the
engines check the rest, at run time, with the same message)."""


def _type_name(t: AnyType | None) -> str:
    if isinstance(t, ListType):
        return f"list of {_type_name(t.element)}"
    return t or "?"


def _literal_type(value: ast.LiteralValue) -> AnyType | None:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    if not value:
        return None
    first = _literal_type(value[0])
    if first is None or any(_literal_type(v) != first for v in value):
        return None
    return ListType(first)


@dataclass
class _Deps:
    """What an expression's value depends on."""

    holes: set[str] = field(default_factory=set)
    dynamic: bool = False  # curState or a var
    static: bool = True  # literals, consts and holes only

    def add(self, other: _Deps) -> None:
        self.holes |= other.holes
        self.dynamic = self.dynamic or other.dynamic
        self.static = self.static and other.static


class _Checker:
    def __init__(self, sketch: ast.Sketch):
        self.sketch = sketch
        self.errors: list[SketchError] = []
        self.declared: dict[str, tuple[str, Span]] = {}
        self.consts: dict[str, ast.LiteralValue] = {}
        self.const_types: dict[str, AnyType] = {}
        self.vars: dict[str, tuple[Type, ast.Value]] = {}
        self.inputs: dict[str, InputKind] = {}
        self.outputs: dict[str, Type] = {}
        self.feedback: list[tuple[str, str]] = []
        self.holes: list[HoleSpec] = []
        self.hole_types: dict[str, Type] = {}
        self.let_decls: dict[str, ast.LetDecl] = {}
        self.lets: dict[str, LetInfo] = {}
        self.let_order: list[str] = []
        self.states: list[str] = []
        self.types: dict[ast.NodeKey, AnyType] = {}
        self.temporal: list[TemporalOp] = []
        self.temporal_keys: set[ast.NodeKey] = set()
        self.let_stack: list[str] = []
        self.let_deps: dict[str, _Deps] = {}
        self.failed_lets: dict[str, _Deps] = {}  # lets whose type could not be found
        self.in_init = False
        self.grid_values = 0
        self.tick_ms = 100.0
        self.check_durations = True  # off when re-typing a checked program (retype)

    def error(self, message: str, span: Span) -> None:
        self.errors.append(
            SketchError(message, span.point, self.sketch.filename, self.sketch.source)
        )

    # declarations -----------------------------------------------------------

    def declare(self, name: str, what: str, span: Span) -> bool:
        if name == "curState" or name in FUNCTIONS:
            self.error(f"'{name}' is a built-in name and cannot be declared", span)
            return False
        if name in self.declared:
            kind, first = self.declared[name]
            self.error(
                f"duplicate declaration of '{name}' (first declared as {kind} at "
                f"{first.line}:{first.column})",
                span,
            )
            return False
        self.declared[name] = (what, span)
        return True

    def resolve_literal(self, lit: ast.Literal) -> ast.LiteralValue | None:
        if lit.const_name is None:
            return lit.value
        if lit.const_name in self.consts:
            return self.consts[lit.const_name]
        self.error(f"unknown constant '{lit.const_name}'", ast.caret(lit))
        return None

    def run(self) -> Program:
        """Check every declaration, then the lets and blocks; the program, or raise."""
        decls = self.sketch.decls
        name, blocks = self.check_singletons(decls)
        # consts first, in source order (a const may name an earlier const)
        for d in decls:
            if isinstance(d, ast.ConstDecl) and self.declare(d.name, "const", ast.caret(d)):
                self.check_const(d)
        for d in decls:
            self.check_declaration(d)
        for d in decls:
            if isinstance(d, ast.FeedbackDecl):
                self.check_feedback(d)
        for let_name in self.let_decls:
            self.check_let(let_name)
        for kw in ("init", "transition"):
            self.check_block(blocks.get(kw, ()), in_init=kw == "init")
        if self.errors:
            raise SketchErrors(first_errors(self.errors))
        return Program(
            name=name,
            filename=self.sketch.filename,
            source=self.sketch.source,
            content_hash=hashlib.sha256(self.sketch.source.encode()).hexdigest(),
            tick_ms=self.tick_ms,
            states=tuple(self.states),
            consts=dict(self.consts),
            vars=dict(self.vars),
            inputs=dict(self.inputs),
            outputs=dict(self.outputs),
            feedback=tuple(self.feedback),  # type: ignore[arg-type]
            holes=tuple(self.holes),
            lets=dict(self.lets),
            let_order=tuple(self.let_order),
            init=blocks.get("init", ()),
            transition=blocks.get("transition", ()),
            temporal=tuple(self.temporal),
            temporal_index={ast.node_key(t.call): t.index for t in self.temporal},
            types=self.types,
        )

    def check_singletons(
        self, decls: tuple[ast.Decl, ...]
    ) -> tuple[str, dict[str, tuple[ast.Stmt, ...]]]:
        """``program``, ``tick``, ``states`` and the blocks, each at most once.

        Returns the program's name and its blocks by keyword; sets the tick and states.
        """
        name = "sketch"
        seen: dict[str, Span] = {}
        blocks: dict[str, tuple[ast.Stmt, ...]] = {}
        for d in decls:
            kw = _keyword(d)
            if kw in ("program", "tick", "states", "init", "transition"):
                if kw in seen:
                    first = seen[kw]
                    self.error(
                        f"'{kw}' is declared twice (first at {first.line}:{first.column})",
                        ast.caret(d),
                    )
                    continue
                seen[kw] = ast.caret(d)
            if isinstance(d, ast.ProgramDecl):
                name = d.name
            elif isinstance(d, ast.TickDecl):
                if not (d.ms > 0 and math.isfinite(d.ms)):
                    self.error(
                        f"the tick must be a finite positive number of ms, not {d.ms:g}",
                        ast.caret(d),
                    )
                else:
                    self.tick_ms = d.ms
            elif isinstance(d, ast.StatesDecl):
                for state, span in d.states:
                    if state in self.states:
                        self.error(f"state \"{state}\" is listed twice", span)
                    else:
                        self.states.append(state)
            elif isinstance(d, ast.BlockDecl):
                blocks[d.keyword] = d.body
        if "states" not in seen:
            self.error("the program has no 'states' declaration", Span(1, 1))
        if "transition" not in seen:
            self.error("the program has no 'transition' block", Span(1, 1))
        return name, blocks

    def check_const(self, d: ast.ConstDecl) -> None:
        """A const's value: a literal or an earlier const, a list of one type."""
        value = self.resolve_literal(d.value)
        if value is None:
            return
        t = _literal_type(value)
        if t is None:
            self.error("a list constant needs one or more values of one type", ast.caret(d.value))
            return
        self.consts[d.name] = value
        self.const_types[d.name] = t

    def check_declaration(self, d: ast.Decl) -> None:
        """An input, output, var, hole or let declaration (others are checked elsewhere)."""
        if isinstance(d, ast.InputDecl) and self.declare(d.name, "input", ast.caret(d)):
            if d.kind not in _INPUT_KINDS:
                self.error(
                    f"unknown input kind '{d.kind}' (use number, bool or event)", d.kind_span
                )
            else:
                self.inputs[d.name] = d.kind  # type: ignore[assignment]
        elif isinstance(d, ast.OutputDecl) and self.declare(d.name, "output", ast.caret(d)):
            if d.kind not in _OUTPUT_TYPES:
                self.error(
                    f"unknown output type '{d.kind}' (use number, bool or string)", d.kind_span
                )
            else:
                self.outputs[d.name] = d.kind  # type: ignore[assignment]
        elif isinstance(d, ast.VarDecl) and self.declare(d.name, "var", ast.caret(d)):
            value = self.resolve_literal(d.init)
            if value is None:
                return
            if isinstance(value, tuple):
                self.error("a var holds a number, bool or string, not a list", ast.caret(d.init))
                return
            self.vars[d.name] = (_literal_type(value), value)  # type: ignore[assignment]
        elif isinstance(d, ast.HoleDecl) and self.declare(d.name, "hole", ast.caret(d)):
            self.check_hole(d)
        elif isinstance(d, ast.LetDecl) and self.declare(d.name, "let", ast.caret(d)):
            self.let_decls[d.name] = d

    def check_feedback(self, d: ast.FeedbackDecl) -> None:
        if d.kind not in _FEEDBACK_KINDS:
            self.error(f"unknown feedback kind '{d.kind}' (use back or next)", d.kind_span)
            return
        if any(n == d.name for n, _ in self.feedback):
            self.error(f"feedback on '{d.name}' is declared twice", ast.caret(d))
            return
        kind = self.inputs.get(d.name)
        if kind != "event":
            what = self.declared.get(d.name, ("undeclared",))[0]
            if kind:
                detail = f"a {kind} input"
            else:
                detail = "not declared" if what == "undeclared" else f"a {what}"
            self.error(
                f"feedback '{d.name}' must name an event input ('{d.name}' is {detail})", ast.caret(d)
            )
            return
        self.feedback.append((d.name, d.kind))

    def check_hole(self, d: ast.HoleDecl) -> None:
        """A hole: its distribution's grid and prior, and its initial value."""
        args = self.dist_args(d.dist)
        if args is None:
            return
        positional, keywords, weights, spans = args
        try:
            grid = make_grid(d.dist.kind, positional, keywords, weights)
        except DistError as e:
            at = spans[e.index] if e.index is not None and e.index < len(spans) else d.dist.span
            self.error(str(e), at)
            return
        self.grid_values += len(grid.values)
        if self.grid_values > MAX_TOTAL_GRID_VALUES:
            self.error(
                f"the holes have more than {MAX_TOTAL_GRID_VALUES} grid values in all",
                ast.caret(d.dist),
            )
            return
        hole_type: Type = _literal_type(grid.values[0])  # type: ignore[assignment]
        init = default_init(grid) if d.init is None else self.hole_init(d, d.init, grid, hole_type)
        if init is None:
            return
        self.hole_types[d.name] = hole_type
        self.holes.append(
            HoleSpec(
                name=d.name,
                type=hole_type,
                grid=grid.values,
                prior=grid.prior,
                init=init,
                span=d.span,
                low=grid.low,
                high=grid.high,
                dist_text=ast.source_text(d.dist, self.sketch.source),
                dist_span=d.dist.span,
            )
        )

    def dist_args(
        self, dist: ast.Dist
    ) -> (
        tuple[
            list[ast.LiteralValue],
            dict[str, ast.LiteralValue],
            list[ast.LiteralValue | None],
            list[Span],
        ]
        | None
    ):
        """A distribution's positional values, keywords, weights and the positionals' spans.

        None when an argument is in error (reported).
        """
        positional: list[ast.LiteralValue] = []
        keywords: dict[str, ast.LiteralValue] = {}
        weights: list[ast.LiteralValue | None] = []
        spans: list[Span] = []
        for arg in dist.args:
            value = self.resolve_literal(arg.value)
            if value is None:
                return None
            if arg.keyword is not None:
                if arg.keyword in keywords:
                    self.error(f"argument '{arg.keyword}' is given twice", ast.caret(arg))
                    return None
                keywords[arg.keyword] = value
                continue
            weight = None
            if arg.weight is not None:
                weight = self.resolve_literal(arg.weight)
                if weight is None:
                    return None
            positional.append(value)
            weights.append(weight)
            spans.append(ast.caret(arg))
        return positional, keywords, weights, spans

    def hole_init(
        self, d: ast.HoleDecl, lit: ast.Literal, grid: Grid, hole_type: Type
    ) -> ast.Value | None:
        """A hole's declared initial value, if it is one of its values (else None, reported)."""
        value = self.resolve_literal(lit)
        if value is None:
            return None
        if _literal_type(value) != hole_type:
            self.error(
                f"initial value of hole '{d.name}' must be a {hole_type}, "
                f"not a {_type_name(_literal_type(value))}",
                ast.caret(lit),
            )
            return None
        assert not isinstance(value, tuple)
        if grid.low is not None and grid.high is not None:
            assert isinstance(value, float)
            if not grid.low <= value <= grid.high:
                self.error(
                    f"initial value {value:g} of hole '{d.name}' lies outside its range "
                    f"[{grid.low:g}, {grid.high:g}]",
                    ast.caret(lit),
                )
                return None
        elif value not in grid.values:
            self.error(f"initial value of hole '{d.name}' is not one of its values", ast.caret(lit))
            return None
        return value

    # lets -------------------------------------------------------------------

    def check_let(self, name: str) -> tuple[AnyType | None, _Deps]:
        if name in self.lets:
            info = self.lets[name]
            return info.type, self.let_deps[name]
        if name in self.failed_lets:  # its errors are reported once, not at every use
            return None, self.failed_lets[name]
        decl = self.let_decls[name]
        if name in self.let_stack:
            cycle = " -> ".join([*self.let_stack[self.let_stack.index(name) :], name])
            self.error(f"'{name}' is defined in terms of itself ({cycle})", ast.caret(decl))
            return None, _Deps(dynamic=True, static=False)
        self.let_stack.append(name)
        t, deps = self.expr(decl.expr)
        self.let_stack.pop()
        if name in self.lets:  # reported inside a cycle already
            return self.lets[name].type, self.let_deps[name]
        deps.static = False
        if isinstance(t, ListType):
            self.error(
                f"let '{name}' cannot hold a list: index the const where it is used",
                ast.caret(decl.expr),
            )
            t = None
        if t is not None:
            self.lets[name] = LetInfo(
                name, decl.expr, t, frozenset(deps.holes), deps.dynamic, decl.span
            )
            self.let_deps[name] = deps
            self.let_order.append(name)
        else:
            self.failed_lets[name] = deps
        return t, deps

    # statements -------------------------------------------------------------

    def check_block(self, body: tuple[ast.Stmt, ...], in_init: bool) -> None:
        self.in_init = in_init
        for stmt in body:
            self.stmt(stmt, in_init)

    def stmt(self, s: ast.Stmt, in_init: bool) -> None:
        if isinstance(s, ast.Assign):
            t, _ = self.expr(s.expr)
            if s.name not in self.vars:
                what = self.declared.get(s.name, ("undeclared",))[0]
                if s.name == "curState":
                    self.error("cannot assign to 'curState': use return \"STATE\";", ast.caret(s))
                elif what == "undeclared":
                    self.error(f"assignment to undeclared name '{s.name}'", ast.caret(s))
                else:
                    self.error(
                        f"cannot assign to {what} '{s.name}': only a var can be assigned", ast.caret(s)
                    )
                return
            vt = self.vars[s.name][0]
            if t is not None and t != vt:
                self.error(
                    f"cannot assign a {_type_name(t)} to var '{s.name}' of type {vt}", ast.caret(s.expr)
                )
        elif isinstance(s, ast.Emit):
            t, _ = self.expr(s.expr)
            if s.output not in self.outputs:
                what = self.declared.get(s.output, ("undeclared",))[0]
                if s.output in FUNCTIONS:
                    self.error(f"'{s.output}(...)' is a function, not a statement", ast.caret(s))
                elif what == "undeclared":
                    self.error(f"call to undeclared output '{s.output}'", ast.caret(s))
                else:
                    self.error(f"'{s.output}' is a {what}, not an output", ast.caret(s))
                return
            ot = self.outputs[s.output]
            if t is not None and t != ot:
                self.error(
                    f"output '{s.output}' takes a {ot}, not a {_type_name(t)}", ast.caret(s.expr)
                )
        elif isinstance(s, ast.Return):
            if in_init:
                self.error(
                    "'return' is not allowed in init (it runs before the first tick)", ast.caret(s)
                )
            elif s.state not in self.states:
                self.error(f"return of undeclared state \"{s.state}\"", s.state_span)
        elif isinstance(s, ast.If):
            self.expect(s.cond, "bool", "an if condition")
            self.check_block(s.then, in_init)
            self.check_block(s.orelse, in_init)

    # expressions ------------------------------------------------------------

    def expect(self, e: ast.Expr, want: Type, what: str) -> _Deps:
        t, deps = self.expr(e)
        if t is not None and t != want:
            self.error(f"{what} must be a {want}, not a {_type_name(t)}", ast.caret(e))
        return deps

    def expr(self, e: ast.Expr) -> tuple[AnyType | None, _Deps]:
        t, deps = self._expr(e)
        if t is not None:
            self.types[ast.node_key(e)] = t
        return t, deps

    def _expr(self, e: ast.Expr) -> tuple[AnyType | None, _Deps]:
        if isinstance(e, ast.Number):
            return "number", _Deps()
        if isinstance(e, ast.String):
            return "string", _Deps()
        if isinstance(e, ast.Bool):
            return "bool", _Deps()
        if isinstance(e, ast.Name):
            return self.name(e)
        if isinstance(e, ast.Unary):
            want: Type = "bool" if e.op == "!" else "number"
            deps = self.expect(e.operand, want, f"the operand of '{e.op}'")
            return want, deps
        if isinstance(e, ast.Binary):
            return self.binary(e)
        if isinstance(e, ast.Ternary):
            deps = self.expect(e.cond, "bool", "the condition of '?:'")
            t1, d1 = self.expr(e.then)
            t2, d2 = self.expr(e.orelse)
            deps.add(d1)
            deps.add(d2)
            if isinstance(t1, ListType) or isinstance(t2, ListType):
                self.error("'?:' cannot choose a list: index the const in each branch", ast.caret(e))
                return None, deps
            if t1 is not None and t2 is not None and t1 != t2:
                self.error(
                    f"both branches of '?:' must have one type, not {_type_name(t1)} and "
                    f"{_type_name(t2)}",
                    ast.caret(e),
                )
                return None, deps
            return t1 if t1 is not None else t2, deps
        if isinstance(e, ast.Index):
            tt, deps = self.expr(e.target)
            deps.add(self.expect(e.index, "number", "a list index"))
            if tt is None:
                return None, deps
            if not isinstance(tt, ListType):
                self.error(f"only a list can be indexed, not a {_type_name(tt)}", ast.caret(e))
                return None, deps
            if not (isinstance(e.target, ast.Name) and e.target.id in self.consts):
                # the engines hold one value per grid point and tick, never a list
                self.error("a list is indexed by the name of its const, as in NAME[i]", ast.caret(e))
                return None, deps
            return tt.element, deps
        if isinstance(e, ast.Call):
            return self.call(e)
        raise AssertionError(f"unknown expression {e!r}")

    def name(self, e: ast.Name) -> tuple[AnyType | None, _Deps]:
        n = e.id
        if n == "curState":
            return "string", _Deps(dynamic=True, static=False)
        if n in self.consts:
            return self.const_types[n], _Deps()
        if n in self.hole_types:
            return self.hole_types[n], _Deps(holes={n})
        if n in self.vars:
            return self.vars[n][0], _Deps(dynamic=True, static=False)
        if self.in_init and (n in self.inputs or n in self.let_decls):
            what = "input" if n in self.inputs else "let"
            self.error(f"init runs before the first tick: it cannot read {what} '{n}'", ast.caret(e))
            return None, _Deps(static=False)
        if n in self.inputs:
            return ("number" if self.inputs[n] == "number" else "bool"), _Deps(static=False)
        if n in self.let_decls:
            t, deps = self.check_let(n)
            return t, _Deps(set(deps.holes), deps.dynamic, False)
        what = self.declared.get(n, ("undeclared",))[0]
        if what == "output":
            self.error(f"output '{n}' cannot be read; outputs are written with {n}(...)", ast.caret(e))
        elif what == "undeclared":
            self.error(f"unknown name '{n}'", ast.caret(e))
        # names whose declaration was itself in error: stay quiet, it was reported
        return None, _Deps(static=False)

    def binary(self, e: ast.Binary) -> tuple[AnyType | None, _Deps]:
        op = e.op
        if op in ("&&", "||"):
            deps = self.expect(e.left, "bool", f"the left operand of '{op}'")
            deps.add(self.expect(e.right, "bool", f"the right operand of '{op}'"))
            return "bool", deps
        if op in ("==", "!="):
            t1, d1 = self.expr(e.left)
            t2, d2 = self.expr(e.right)
            d1.add(d2)
            if t1 is not None and t2 is not None:
                if t1 != t2:
                    self.error(
                        f"'{op}' compares two values of one type, not {_type_name(t1)} and "
                        f"{_type_name(t2)}",
                        ast.caret(e),
                    )
                elif isinstance(t1, ListType):
                    self.error(f"'{op}' does not compare lists", ast.caret(e))
                else:
                    self.check_state_literal(e)
            return "bool", d1
        want: Type = "number"
        d = self.expect(e.left, want, f"the left operand of '{op}'")
        d.add(self.expect(e.right, want, f"the right operand of '{op}'"))
        return ("bool" if op in ("<", "<=", ">", ">=") else "number"), d

    def check_state_literal(self, e: ast.Binary) -> None:
        for a, b in ((e.left, e.right), (e.right, e.left)):
            if (
                isinstance(a, ast.Name)
                and a.id == "curState"
                and isinstance(b, ast.String)
                and b.value not in self.states
                and self.states
            ):
                self.error(f"curState compared with undeclared state \"{b.value}\"", ast.caret(b))

    def call(self, e: ast.Call) -> tuple[AnyType | None, _Deps]:
        f = e.func
        if f not in FUNCTIONS:
            what = self.declared.get(f, ("undeclared",))[0]
            if what == "output":
                self.error(f"output '{f}(...)' is a statement, not a value", e.func_span)
            else:
                self.error(
                    f"unknown function '{f}' (functions: {', '.join(FUNCTIONS)})", e.func_span
                )
            for a in e.args:
                self.expr(a)
            return None, _Deps(static=False)
        arity = 1 if f == "abs" else 2
        if len(e.args) != arity:
            plural = "s" if arity > 1 else ""
            self.error(f"'{f}' takes {arity} argument{plural}, got {len(e.args)}", e.func_span)
            for a in e.args:
                self.expr(a)
            return None, _Deps(static=False)
        if f == "abs":
            return "number", self.expect(e.args[0], "number", "the argument of 'abs'")
        if f in ("min", "max"):
            d = self.expect(e.args[0], "number", f"the arguments of '{f}'")
            d.add(self.expect(e.args[1], "number", f"the arguments of '{f}'"))
            return "number", d
        return self.temporal_call(e)

    def temporal_call(self, e: ast.Call) -> tuple[AnyType | None, _Deps]:
        f = e.func
        arg, duration = e.args
        if self.in_init:
            self.error(
                f"init runs before the first tick: it cannot use the temporal operator '{f}'",
                e.func_span,
            )
            return None, _Deps(static=False)
        at, ad = self.expr(arg)
        errors_before = len(self.errors)
        dd = self.expect(duration, "number", f"the duration of '{f}'")
        duration_typed = len(self.errors) == errors_before
        if ad.dynamic:
            self.error(
                f"the first argument of '{f}' must not depend on curState or a var "
                "(it is evaluated on every tick)",
                ast.caret(arg),
            )
        if not dd.static:
            self.error(
                f"the duration of '{f}' must be static (literals, consts and holes only)",
                ast.caret(duration),
            )
        if at is None:
            return None, _Deps(static=False)
        if f == "average" and at != "number":
            self.error(f"'average' takes a number, not a {_type_name(at)}", ast.caret(arg))
            return None, _Deps(static=False)
        if at not in ("number", "bool"):
            self.error(f"'{f}' takes a number or a bool, not a {_type_name(at)}", ast.caret(arg))
            return None, _Deps(static=False)
        if dd.static and duration_typed and self.check_durations:  # only a well-typed one
            self.check_duration(e, dd.holes)
        deps = _Deps(set(ad.holes) | dd.holes, ad.dynamic, False)
        key = ast.node_key(e)
        if key not in self.temporal_keys and not ad.dynamic and dd.static:
            self.temporal_keys.add(key)
            self.temporal.append(
                TemporalOp(len(self.temporal), f, e, arg, duration, at, frozenset(deps.holes))
            )
        return at, deps


    def check_duration(self, e: ast.Call, holes: set[str]) -> None:
        """Report a static duration that is not finite or too long, for some hole values.

        Evaluated for every combination of the grid values of the holes it
        uses when there are at most :data:`MAX_DURATION_CHECKS`, with the
        engines' IEEE arithmetic, before any engine sees the program.
        """
        specs = [h for h in self.holes if h.name in holes]
        if math.prod(len(h.grid) for h in specs) > MAX_DURATION_CHECKS:
            return
        duration = e.args[1]
        tick = self.tick_ms
        for combo in itertools.product(*(h.grid for h in specs)):
            binding = {h.name: v for h, v in zip(specs, combo, strict=True)}
            value = _static_number(duration, self.consts, binding)
            if value is None:
                return  # a form this evaluator does not know (the engines check it)
            problem = duration_problem(f"'{e.func}'", value, tick)
            if problem is not None:
                where = "".join(
                    f" when {n} = {_show(v)}" if i == 0 else f", {n} = {_show(v)}"
                    for i, (n, v) in enumerate(binding.items())
                )
                self.error(problem + where, ast.caret(duration))
                return


def duration_problem(what: str, duration_ms: float, tick_ms: float) -> str | None:
    """Why ``duration_ms`` cannot be the window of ``what`` (``'debounce'``), or None.

    Shared by the checker and the engines so that both say the same thing.
    """
    if not math.isfinite(duration_ms):
        return f"the duration of {what} is {duration_ms:g} ms, not a finite number"
    ticks = duration_ms / tick_ms + 0.5
    if not ticks <= MAX_WINDOW_TICKS:
        return (
            f"the duration of {what} is too long ({duration_ms:g} ms is more than "
            f"{MAX_WINDOW_TICKS} ticks)"
        )
    return None


def _show(v: ast.Value) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return f'"{v}"'


def _static_number(
    e: ast.Expr, consts: Mapping[str, ast.LiteralValue], holes: Mapping[str, ast.Value]
) -> float | None:
    """A static number expression's value under ``holes`` (float64 IEEE), or None.

    None means a form not evaluated here (a list index, say). The nesting of
    ``e`` is bounded by the limits checked after parsing.
    """
    value = _static(e, consts, holes)
    return float(value) if isinstance(value, float) else None


def _static(
    e: ast.Expr, consts: Mapping[str, ast.LiteralValue], holes: Mapping[str, ast.Value]
) -> ast.Value | None:
    if isinstance(e, ast.Number | ast.Bool | ast.String):
        return e.value
    if isinstance(e, ast.Name):
        if e.id in holes:
            return holes[e.id]
        value = consts.get(e.id)
        return None if isinstance(value, tuple) else value
    args = [_static(c, consts, holes) for c in ast.children(e)]
    if any(a is None for a in args):
        return None
    with np.errstate(all="ignore"):
        if isinstance(e, ast.Unary):
            (x,) = args
            return (not x) if e.op == "!" else float(-np.float64(x))
        if isinstance(e, ast.Ternary):
            cond, then, orelse = args
            return then if cond else orelse
        if isinstance(e, ast.Binary):
            a, b = args
            if e.op in ("&&", "||", "==", "!="):
                return {"&&": bool(a and b), "||": bool(a or b), "==": a == b, "!=": a != b}[e.op]
            x, y = np.float64(a), np.float64(b)
            ops = {
                "+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "%": np.fmod,
                "<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal,
            }  # fmt: skip
            r = ops[e.op](x, y)
            return bool(r) if isinstance(r, np.bool_) else float(r)
        if isinstance(e, ast.Call) and e.func == "abs":
            return float(abs(args[0]))  # type: ignore[arg-type]
        if isinstance(e, ast.Call) and e.func in ("min", "max"):
            a, b = (float(x) for x in args)  # type: ignore[arg-type]
            if math.isnan(a) or math.isnan(b):
                return math.nan
            return (b if b < a else a) if e.func == "min" else (b if b > a else a)
    return None


def _keyword(d: ast.Decl) -> str:
    if isinstance(d, ast.ProgramDecl):
        return "program"
    if isinstance(d, ast.TickDecl):
        return "tick"
    if isinstance(d, ast.StatesDecl):
        return "states"
    if isinstance(d, ast.BlockDecl):
        return d.keyword
    return ""


def retype(
    program: Program,
    lets: Mapping[str, ast.Expr],
    init: tuple[ast.Stmt, ...],
    transition: tuple[ast.Stmt, ...],
) -> Program:
    """``program`` with new expressions for its lets and blocks, checked again.

    For rewrites of a checked program (:mod:`sortsketch.engine.rewrite`): the
    declarations stay as they were checked; the new expressions are typed and
    their temporal operators and the lets' dependencies found by the checker's
    own rules, so the result is as complete as :func:`check`'s. Durations were
    evaluated when ``program`` was checked and are not again. A rewrite that
    breaks a rule is a bug: :class:`AssertionError`.
    """
    c = _Checker(ast.Sketch((), program.filename, program.source))
    c.tick_ms = program.tick_ms
    c.states = list(program.states)
    c.consts = dict(program.consts)
    c.const_types = {n: t for n, v in program.consts.items() if (t := _literal_type(v))}
    c.vars = dict(program.vars)
    c.inputs = dict(program.inputs)
    c.outputs = dict(program.outputs)
    c.holes = list(program.holes)
    c.hole_types = {h.name: h.type for h in program.holes}
    c.let_decls = {
        name: ast.LetDecl(program.lets[name].span, name, lets[name]) for name in program.let_order
    }
    c.check_durations = False
    for name in program.let_order:
        c.check_let(name)
    c.check_block(init, in_init=True)
    c.check_block(transition, in_init=False)
    if c.errors:
        raise AssertionError(f"a rewrite broke {program.filename}: {c.errors[0]}")
    return dataclasses.replace(
        program,
        lets=dict(c.lets),
        let_order=tuple(c.let_order),
        init=init,
        transition=transition,
        temporal=tuple(c.temporal),
        temporal_index={ast.node_key(t.call): t.index for t in c.temporal},
        types=c.types,
    )


def check(sketch: ast.Sketch) -> Program:
    """Check a parsed sketch; raise :class:`SketchErrors` listing every error found."""
    return _Checker(sketch).run()
