"""Holes: a distribution's arguments, its grid and prior, and the initial value.

The grid is built by :func:`~sortsketch.language.distributions.make_grid`; its
errors are placed on the argument they name. All holes together hold at most
:data:`~sortsketch.language.limits.MAX_TOTAL_GRID_VALUES` grid values.
"""

from __future__ import annotations

from sortsketch.errors import Span
from sortsketch.language import ast
from sortsketch.language.checker.context import Context, literal_type, resolve_literal, type_name
from sortsketch.language.distributions import DistError, Grid, default_init, make_grid
from sortsketch.language.limits import MAX_TOTAL_GRID_VALUES
from sortsketch.language.program import HoleSpec, Type


def check_hole(ctx: Context, d: ast.HoleDecl) -> None:
    """A hole: its distribution's grid and prior, and its initial value."""
    args = dist_args(ctx, d.dist)
    if args is None:
        return
    positional, keywords, weights, spans = args
    try:
        grid = make_grid(d.dist.kind, positional, keywords, weights)
    except DistError as e:
        at = spans[e.index] if e.index is not None and e.index < len(spans) else d.dist.span
        ctx.error(str(e), at)
        return
    ctx.grid_values += len(grid.values)
    if ctx.grid_values > MAX_TOTAL_GRID_VALUES:
        ctx.error(
            f"the holes have more than {MAX_TOTAL_GRID_VALUES} grid values in all",
            ast.caret(d.dist),
        )
        return
    hole_type: Type = literal_type(grid.values[0])  # type: ignore[assignment]
    init = default_init(grid) if d.init is None else hole_init(ctx, d, d.init, grid, hole_type)
    if init is None:
        return
    ctx.hole_types[d.name] = hole_type
    ctx.holes.append(
        HoleSpec(
            name=d.name,
            type=hole_type,
            grid=grid.values,
            prior=grid.prior,
            init=init,
            span=d.span,
            low=grid.low,
            high=grid.high,
            dist_text=ast.source_text(d.dist, ctx.sketch.source),
            dist_span=d.dist.span,
        )
    )


def dist_args(
    ctx: Context, dist: ast.Dist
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
        value = resolve_literal(ctx, arg.value)
        if value is None:
            return None
        if arg.keyword is not None:
            if arg.keyword in keywords:
                ctx.error(f"argument '{arg.keyword}' is given twice", ast.caret(arg))
                return None
            keywords[arg.keyword] = value
            continue
        weight = None
        if arg.weight is not None:
            weight = resolve_literal(ctx, arg.weight)
            if weight is None:
                return None
        positional.append(value)
        weights.append(weight)
        spans.append(ast.caret(arg))
    return positional, keywords, weights, spans


def hole_init(
    ctx: Context, d: ast.HoleDecl, lit: ast.Literal, grid: Grid, hole_type: Type
) -> ast.Value | None:
    """A hole's declared initial value, if it is one of its values (else None, reported)."""
    value = resolve_literal(ctx, lit)
    if value is None:
        return None
    if literal_type(value) != hole_type:
        ctx.error(
            f"initial value of hole '{d.name}' must be a {hole_type}, "
            f"not a {type_name(literal_type(value))}",
            ast.caret(lit),
        )
        return None
    assert not isinstance(value, tuple)
    if grid.low is not None and grid.high is not None:
        assert isinstance(value, float)
        if not grid.low <= value <= grid.high:
            ctx.error(
                f"initial value {value:g} of hole '{d.name}' lies outside its range "
                f"[{grid.low:g}, {grid.high:g}]",
                ast.caret(lit),
            )
            return None
    elif value not in grid.values:
        ctx.error(f"initial value of hole '{d.name}' is not one of its values", ast.caret(lit))
        return None
    return value
