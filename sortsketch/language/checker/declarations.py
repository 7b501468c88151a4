"""Declarations: the singletons, consts, inputs, outputs, vars, lets and feedback.

Each name is declared once and is not a built-in; a const holds a literal or
an earlier const; inputs, outputs and feedback have known kinds. Holes are
checked in :mod:`.holes`, lets' expressions in :mod:`.expressions`.
"""

from __future__ import annotations

import math

from sortsketch.errors import Span
from sortsketch.language import ast
from sortsketch.language.checker.context import FUNCTIONS, Context, literal_type, resolve_literal
from sortsketch.language.checker.holes import check_hole

_INPUT_KINDS = ("number", "bool", "event")
_OUTPUT_TYPES = ("number", "bool", "string")
_FEEDBACK_KINDS = ("back", "next")


def declare(ctx: Context, name: str, what: str, span: Span) -> bool:
    """Record ``name`` as a ``what``; False (reported) for a built-in or a second declaration."""
    if name == "curState" or name in FUNCTIONS:
        ctx.error(f"'{name}' is a built-in name and cannot be declared", span)
        return False
    if name in ctx.declared:
        kind, first = ctx.declared[name]
        ctx.error(
            f"duplicate declaration of '{name}' (first declared as {kind} at "
            f"{first.line}:{first.column})",
            span,
        )
        return False
    ctx.declared[name] = (what, span)
    return True


def check_singletons(
    ctx: Context, decls: tuple[ast.Decl, ...]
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
                ctx.error(
                    f"'{kw}' is declared twice (first at {first.line}:{first.column})",
                    ast.caret(d),
                )
                continue
            seen[kw] = ast.caret(d)
        if isinstance(d, ast.ProgramDecl):
            name = d.name
        elif isinstance(d, ast.TickDecl):
            if not (d.ms > 0 and math.isfinite(d.ms)):
                ctx.error(
                    f"the tick must be a finite positive number of ms, not {d.ms:g}",
                    ast.caret(d),
                )
            else:
                ctx.tick_ms = d.ms
        elif isinstance(d, ast.StatesDecl):
            for state, span in d.states:
                if state in ctx.states:
                    ctx.error(f'state "{state}" is listed twice', span)
                else:
                    ctx.states.append(state)
        elif isinstance(d, ast.BlockDecl):
            blocks[d.keyword] = d.body
    if "states" not in seen:
        ctx.error("the program has no 'states' declaration", Span(1, 1))
    if "transition" not in seen:
        ctx.error("the program has no 'transition' block", Span(1, 1))
    return name, blocks


def check_const(ctx: Context, d: ast.ConstDecl) -> None:
    """A const's value: a literal or an earlier const, a list of one type."""
    value = resolve_literal(ctx, d.value)
    if value is None:
        return
    t = literal_type(value)
    if t is None:
        ctx.error("a list constant needs one or more values of one type", ast.caret(d.value))
        return
    ctx.consts[d.name] = value
    ctx.const_types[d.name] = t


def check_declaration(ctx: Context, d: ast.Decl) -> None:
    """An input, output, var, hole or let declaration (others are checked elsewhere)."""
    if isinstance(d, ast.InputDecl) and declare(ctx, d.name, "input", ast.caret(d)):
        if d.kind not in _INPUT_KINDS:
            ctx.error(f"unknown input kind '{d.kind}' (use number, bool or event)", d.kind_span)
        else:
            ctx.inputs[d.name] = d.kind  # type: ignore[assignment]
    elif isinstance(d, ast.OutputDecl) and declare(ctx, d.name, "output", ast.caret(d)):
        if d.kind not in _OUTPUT_TYPES:
            ctx.error(f"unknown output type '{d.kind}' (use number, bool or string)", d.kind_span)
        else:
            ctx.outputs[d.name] = d.kind  # type: ignore[assignment]
    elif isinstance(d, ast.VarDecl) and declare(ctx, d.name, "var", ast.caret(d)):
        value = resolve_literal(ctx, d.init)
        if value is None:
            return
        if isinstance(value, tuple):
            ctx.error("a var holds a number, bool or string, not a list", ast.caret(d.init))
            return
        ctx.vars[d.name] = (literal_type(value), value)  # type: ignore[assignment]
    elif isinstance(d, ast.HoleDecl) and declare(ctx, d.name, "hole", ast.caret(d)):
        check_hole(ctx, d)
    elif isinstance(d, ast.LetDecl) and declare(ctx, d.name, "let", ast.caret(d)):
        ctx.let_decls[d.name] = d


def check_feedback(ctx: Context, d: ast.FeedbackDecl) -> None:
    """A ``feedback`` line: a known kind, on an event input, once per input."""
    if d.kind not in _FEEDBACK_KINDS:
        ctx.error(f"unknown feedback kind '{d.kind}' (use back or next)", d.kind_span)
        return
    if any(n == d.name for n, _ in ctx.feedback):
        ctx.error(f"feedback on '{d.name}' is declared twice", ast.caret(d))
        return
    kind = ctx.inputs.get(d.name)
    if kind != "event":
        what = ctx.declared.get(d.name, ("undeclared",))[0]
        if kind:
            detail = f"a {kind} input"
        else:
            detail = "not declared" if what == "undeclared" else f"a {what}"
        ctx.error(
            f"feedback '{d.name}' must name an event input ('{d.name}' is {detail})", ast.caret(d)
        )
        return
    ctx.feedback.append((d.name, d.kind))


def _keyword(d: ast.Decl) -> str:
    """The keyword of a singleton declaration or block; empty for the others."""
    if isinstance(d, ast.ProgramDecl):
        return "program"
    if isinstance(d, ast.TickDecl):
        return "tick"
    if isinstance(d, ast.StatesDecl):
        return "states"
    if isinstance(d, ast.BlockDecl):
        return d.keyword
    return ""
