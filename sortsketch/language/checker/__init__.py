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

The stages, each a module of functions over one shared
:class:`~.context.Context`: :mod:`.declarations` and :mod:`.holes`, then
:mod:`.expressions` (lets and temporal operators included) and
:mod:`.statements`; :mod:`.static` evaluates durations, for the checker and
the engines alike. This module holds the two entry points, :func:`check` and
:func:`retype`.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from typing import TypedDict

from sortsketch.errors import SketchErrors
from sortsketch.language import ast
from sortsketch.language.checker.context import FUNCTIONS, TEMPORAL, Context, literal_type
from sortsketch.language.checker.declarations import (
    check_const,
    check_declaration,
    check_feedback,
    check_singletons,
    declare,
)
from sortsketch.language.checker.expressions import MAX_DURATION_CHECKS, check_let
from sortsketch.language.checker.statements import check_block
from sortsketch.language.checker.static import duration_problem
from sortsketch.language.limits import first_errors
from sortsketch.language.program import AnyType, LetInfo, Program, TemporalOp

__all__ = ["FUNCTIONS", "MAX_DURATION_CHECKS", "TEMPORAL", "check", "duration_problem", "retype"]


class _Body(TypedDict):
    """The :class:`Program` fields that come from checking its lets and blocks."""

    lets: Mapping[str, LetInfo]
    let_order: tuple[str, ...]
    init: tuple[ast.Stmt, ...]
    transition: tuple[ast.Stmt, ...]
    temporal: tuple[TemporalOp, ...]
    temporal_index: Mapping[ast.NodeKey, int]
    types: Mapping[ast.NodeKey, AnyType]


def _check_body(
    ctx: Context, init: tuple[ast.Stmt, ...], transition: tuple[ast.Stmt, ...]
) -> _Body:
    """Check ``ctx``'s lets, then ``init`` and ``transition``; the fields they give.

    The one place :func:`check` and :func:`retype` both build a program's
    expressions from, so the two cannot drift. Errors are left in
    ``ctx.errors`` for the caller, which reports them its own way.
    """
    for let_name in ctx.let_decls:
        check_let(ctx, let_name)
    check_block(ctx, init, in_init=True)
    check_block(ctx, transition, in_init=False)
    return _Body(
        lets=dict(ctx.lets),
        let_order=tuple(ctx.let_order),
        init=init,
        transition=transition,
        temporal=tuple(ctx.temporal),
        temporal_index={ast.node_key(t.call): t.index for t in ctx.temporal},
        types=ctx.types,
    )


def check(sketch: ast.Sketch) -> Program:
    """Check a parsed sketch; raise :class:`SketchErrors` listing every error found."""
    ctx = Context(sketch)
    decls = sketch.decls
    name, blocks = check_singletons(ctx, decls)
    # consts first, in source order (a const may name an earlier const)
    for d in decls:
        if isinstance(d, ast.ConstDecl) and declare(ctx, d.name, "const", ast.caret(d)):
            check_const(ctx, d)
    for d in decls:
        check_declaration(ctx, d)
    for d in decls:
        if isinstance(d, ast.FeedbackDecl):
            check_feedback(ctx, d)
    body = _check_body(ctx, blocks.get("init", ()), blocks.get("transition", ()))
    if ctx.errors:
        raise SketchErrors(first_errors(ctx.errors))
    return Program(
        name=name,
        filename=sketch.filename,
        source=sketch.source,
        content_hash=hashlib.sha256(sketch.source.encode()).hexdigest(),
        tick_ms=ctx.tick_ms,
        states=tuple(ctx.states),
        consts=dict(ctx.consts),
        vars=dict(ctx.vars),
        inputs=dict(ctx.inputs),
        outputs=dict(ctx.outputs),
        feedback=tuple(ctx.feedback),  # type: ignore[arg-type]
        holes=tuple(ctx.holes),
        **body,
    )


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
    c = Context(ast.Sketch((), program.filename, program.source))
    c.tick_ms = program.tick_ms
    c.states = list(program.states)
    c.consts = dict(program.consts)
    c.const_types = {n: t for n, v in program.consts.items() if (t := literal_type(v))}
    c.vars = dict(program.vars)
    c.inputs = dict(program.inputs)
    c.outputs = dict(program.outputs)
    c.holes = list(program.holes)
    c.hole_types = {h.name: h.type for h in program.holes}
    c.let_decls = {
        name: ast.LetDecl(program.lets[name].span, name, lets[name]) for name in program.let_order
    }
    c.check_durations = False
    body = _check_body(c, init, transition)
    if c.errors:
        raise AssertionError(f"a rewrite broke {program.filename}: {c.errors[0]}")
    return dataclasses.replace(program, **body)
