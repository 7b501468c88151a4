"""Statements: assignments to vars, outputs, ``return`` of a state and ``if``.

Checked in the ``init`` block (which runs before the first tick, so it
cannot return or read inputs and lets) and the ``transition`` block.
"""

from __future__ import annotations

from sortsketch.language import ast
from sortsketch.language.checker.context import FUNCTIONS, Context, type_name
from sortsketch.language.checker.expressions import check_expr, expect


def check_block(ctx: Context, body: tuple[ast.Stmt, ...], in_init: bool) -> None:
    """Every statement of a block, in order."""
    ctx.in_init = in_init
    for stmt in body:
        check_stmt(ctx, stmt, in_init)


def check_stmt(ctx: Context, s: ast.Stmt, in_init: bool) -> None:
    """One statement; ``in_init`` forbids ``return``."""
    if isinstance(s, ast.Assign):
        t, _ = check_expr(ctx, s.expr)
        if s.name not in ctx.vars:
            what = ctx.declared.get(s.name, ("undeclared",))[0]
            if s.name == "curState":
                ctx.error("cannot assign to 'curState': use return \"STATE\";", ast.caret(s))
            elif what == "undeclared":
                ctx.error(f"assignment to undeclared name '{s.name}'", ast.caret(s))
            else:
                ctx.error(
                    f"cannot assign to {what} '{s.name}': only a var can be assigned", ast.caret(s)
                )
            return
        vt = ctx.vars[s.name][0]
        if t is not None and t != vt:
            ctx.error(
                f"cannot assign a {type_name(t)} to var '{s.name}' of type {vt}", ast.caret(s.expr)
            )
    elif isinstance(s, ast.Emit):
        t, _ = check_expr(ctx, s.expr)
        if s.output not in ctx.outputs:
            what = ctx.declared.get(s.output, ("undeclared",))[0]
            if s.output in FUNCTIONS:
                ctx.error(f"'{s.output}(...)' is a function, not a statement", ast.caret(s))
            elif what == "undeclared":
                ctx.error(f"call to undeclared output '{s.output}'", ast.caret(s))
            else:
                ctx.error(f"'{s.output}' is a {what}, not an output", ast.caret(s))
            return
        ot = ctx.outputs[s.output]
        if t is not None and t != ot:
            ctx.error(f"output '{s.output}' takes a {ot}, not a {type_name(t)}", ast.caret(s.expr))
    elif isinstance(s, ast.Return):
        if in_init:
            ctx.error(
                "'return' is not allowed in init (it runs before the first tick)", ast.caret(s)
            )
        elif s.state not in ctx.states:
            ctx.error(f'return of undeclared state "{s.state}"', s.state_span)
    elif isinstance(s, ast.If):
        expect(ctx, s.cond, "bool", "an if condition")
        check_block(ctx, s.then, in_init)
        check_block(ctx, s.orelse, in_init)
