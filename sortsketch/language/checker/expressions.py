"""Expression typing: names, operators, calls, temporal operators and lets.

Every expression's type is recorded in :attr:`Context.types`, with what its
value depends on (:class:`~.context.Deps`). A let is typed where it is first
used (or, if unused, after the declarations), once, and a cycle among lets is
reported. A temporal operator's argument must not depend on ``curState`` or a
var, its duration must be static, and that duration is evaluated for the
holes' grid values (:func:`check_duration`).
"""

from __future__ import annotations

import itertools
import math

from sortsketch.language import ast
from sortsketch.language.checker.context import FUNCTIONS, Context, Deps, type_name
from sortsketch.language.checker.static import duration_problem, show, static_number
from sortsketch.language.program import AnyType, LetInfo, ListType, TemporalOp, Type

MAX_DURATION_CHECKS = 10_000
"""Durations that depend on holes are evaluated at check time for every
combination of those holes' grid values, when there are at most this many (the
engines check the rest, at run time, with the same message)."""


def expect(ctx: Context, e: ast.Expr, want: Type, what: str) -> Deps:
    """The type of ``e`` must be ``want`` (else reported, naming it ``what``); its deps."""
    t, deps = check_expr(ctx, e)
    if t is not None and t != want:
        ctx.error(f"{what} must be a {want}, not a {type_name(t)}", ast.caret(e))
    return deps


def check_expr(ctx: Context, e: ast.Expr) -> tuple[AnyType | None, Deps]:
    """``e``'s type (None when in error, reported) and deps; the type is recorded."""
    t, deps = _infer(ctx, e)
    if t is not None:
        ctx.types[ast.node_key(e)] = t
    return t, deps


def _infer(ctx: Context, e: ast.Expr) -> tuple[AnyType | None, Deps]:
    """``e``'s type and deps, by the form of ``e``."""
    if isinstance(e, ast.Number):
        return "number", Deps()
    if isinstance(e, ast.String):
        return "string", Deps()
    if isinstance(e, ast.Bool):
        return "bool", Deps()
    if isinstance(e, ast.Name):
        return check_name(ctx, e)
    if isinstance(e, ast.Unary):
        want: Type = "bool" if e.op == "!" else "number"
        deps = expect(ctx, e.operand, want, f"the operand of '{e.op}'")
        return want, deps
    if isinstance(e, ast.Binary):
        return check_binary(ctx, e)
    if isinstance(e, ast.Ternary):
        deps = expect(ctx, e.cond, "bool", "the condition of '?:'")
        t1, d1 = check_expr(ctx, e.then)
        t2, d2 = check_expr(ctx, e.orelse)
        deps.add(d1)
        deps.add(d2)
        if isinstance(t1, ListType) or isinstance(t2, ListType):
            ctx.error("'?:' cannot choose a list: index the const in each branch", ast.caret(e))
            return None, deps
        if t1 is not None and t2 is not None and t1 != t2:
            ctx.error(
                f"both branches of '?:' must have one type, not {type_name(t1)} and "
                f"{type_name(t2)}",
                ast.caret(e),
            )
            return None, deps
        return t1 if t1 is not None else t2, deps
    if isinstance(e, ast.Index):
        tt, deps = check_expr(ctx, e.target)
        deps.add(expect(ctx, e.index, "number", "a list index"))
        if tt is None:
            return None, deps
        if not isinstance(tt, ListType):
            ctx.error(f"only a list can be indexed, not a {type_name(tt)}", ast.caret(e))
            return None, deps
        if not (isinstance(e.target, ast.Name) and e.target.id in ctx.consts):
            # the engines hold one value per grid point and tick, never a list
            ctx.error("a list is indexed by the name of its const, as in NAME[i]", ast.caret(e))
            return None, deps
        return tt.element, deps
    if isinstance(e, ast.Call):
        return check_call(ctx, e)
    raise AssertionError(f"unknown expression {e!r}")


def check_name(ctx: Context, e: ast.Name) -> tuple[AnyType | None, Deps]:
    """A name's type and deps: curState, a const, hole, var, input or let."""
    n = e.id
    if n == "curState":
        return "string", Deps(dynamic=True, static=False)
    if n in ctx.consts:
        return ctx.const_types[n], Deps()
    if n in ctx.hole_types:
        return ctx.hole_types[n], Deps(holes={n})
    if n in ctx.vars:
        return ctx.vars[n][0], Deps(dynamic=True, static=False)
    if ctx.in_init and (n in ctx.inputs or n in ctx.let_decls):
        what = "input" if n in ctx.inputs else "let"
        ctx.error(f"init runs before the first tick: it cannot read {what} '{n}'", ast.caret(e))
        return None, Deps(static=False)
    if n in ctx.inputs:
        return ("number" if ctx.inputs[n] == "number" else "bool"), Deps(static=False)
    if n in ctx.let_decls:
        t, deps = check_let(ctx, n)
        return t, Deps(set(deps.holes), deps.dynamic, False)
    what = ctx.declared.get(n, ("undeclared",))[0]
    if what == "output":
        ctx.error(f"output '{n}' cannot be read; outputs are written with {n}(...)", ast.caret(e))
    elif what == "undeclared":
        ctx.error(f"unknown name '{n}'", ast.caret(e))
    # names whose declaration was itself in error: stay quiet, it was reported
    return None, Deps(static=False)


def check_binary(ctx: Context, e: ast.Binary) -> tuple[AnyType | None, Deps]:
    """A binary operator: bool for logic and comparisons, number for arithmetic."""
    op = e.op
    if op in ("&&", "||"):
        deps = expect(ctx, e.left, "bool", f"the left operand of '{op}'")
        deps.add(expect(ctx, e.right, "bool", f"the right operand of '{op}'"))
        return "bool", deps
    if op in ("==", "!="):
        t1, d1 = check_expr(ctx, e.left)
        t2, d2 = check_expr(ctx, e.right)
        d1.add(d2)
        if t1 is not None and t2 is not None:
            if t1 != t2:
                ctx.error(
                    f"'{op}' compares two values of one type, not {type_name(t1)} and "
                    f"{type_name(t2)}",
                    ast.caret(e),
                )
            elif isinstance(t1, ListType):
                ctx.error(f"'{op}' does not compare lists", ast.caret(e))
            else:
                check_state_literal(ctx, e)
        return "bool", d1
    want: Type = "number"
    d = expect(ctx, e.left, want, f"the left operand of '{op}'")
    d.add(expect(ctx, e.right, want, f"the right operand of '{op}'"))
    return ("bool" if op in ("<", "<=", ">", ">=") else "number"), d


def check_state_literal(ctx: Context, e: ast.Binary) -> None:
    """``curState == "S"``: ``S`` must be a declared state."""
    for a, b in ((e.left, e.right), (e.right, e.left)):
        if (
            isinstance(a, ast.Name)
            and a.id == "curState"
            and isinstance(b, ast.String)
            and b.value not in ctx.states
            and ctx.states
        ):
            ctx.error(f'curState compared with undeclared state "{b.value}"', ast.caret(b))


def check_call(ctx: Context, e: ast.Call) -> tuple[AnyType | None, Deps]:
    """A call of a built-in function: its name, arity and argument types."""
    f = e.func
    if f not in FUNCTIONS:
        what = ctx.declared.get(f, ("undeclared",))[0]
        if what == "output":
            ctx.error(f"output '{f}(...)' is a statement, not a value", e.func_span)
        else:
            ctx.error(f"unknown function '{f}' (functions: {', '.join(FUNCTIONS)})", e.func_span)
        for a in e.args:
            check_expr(ctx, a)
        return None, Deps(static=False)
    arity = 1 if f == "abs" else 2
    if len(e.args) != arity:
        plural = "s" if arity > 1 else ""
        ctx.error(f"'{f}' takes {arity} argument{plural}, got {len(e.args)}", e.func_span)
        for a in e.args:
            check_expr(ctx, a)
        return None, Deps(static=False)
    if f == "abs":
        return "number", expect(ctx, e.args[0], "number", "the argument of 'abs'")
    if f in ("min", "max"):
        d = expect(ctx, e.args[0], "number", f"the arguments of '{f}'")
        d.add(expect(ctx, e.args[1], "number", f"the arguments of '{f}'"))
        return "number", d
    return check_temporal_call(ctx, e)


def check_temporal_call(ctx: Context, e: ast.Call) -> tuple[AnyType | None, Deps]:
    """``average``, ``delay`` or ``debounce``: recorded as a temporal operator once per node."""
    f = e.func
    arg, duration = e.args
    if ctx.in_init:
        ctx.error(
            f"init runs before the first tick: it cannot use the temporal operator '{f}'",
            e.func_span,
        )
        return None, Deps(static=False)
    at, ad = check_expr(ctx, arg)
    errors_before = len(ctx.errors)
    dd = expect(ctx, duration, "number", f"the duration of '{f}'")
    duration_typed = len(ctx.errors) == errors_before
    if ad.dynamic:
        ctx.error(
            f"the first argument of '{f}' must not depend on curState or a var "
            "(it is evaluated on every tick)",
            ast.caret(arg),
        )
    if not dd.static:
        ctx.error(
            f"the duration of '{f}' must be static (literals, consts and holes only)",
            ast.caret(duration),
        )
    if at is None:
        return None, Deps(static=False)
    if f == "average" and at != "number":
        ctx.error(f"'average' takes a number, not a {type_name(at)}", ast.caret(arg))
        return None, Deps(static=False)
    if at not in ("number", "bool"):
        ctx.error(f"'{f}' takes a number or a bool, not a {type_name(at)}", ast.caret(arg))
        return None, Deps(static=False)
    if dd.static and duration_typed and ctx.check_durations:  # only a well-typed one
        check_duration(ctx, e, dd.holes)
    deps = Deps(set(ad.holes) | dd.holes, ad.dynamic, False)
    key = ast.node_key(e)
    if key not in ctx.temporal_keys and not ad.dynamic and dd.static:
        ctx.temporal_keys.add(key)
        ctx.temporal.append(
            TemporalOp(len(ctx.temporal), f, e, arg, duration, at, frozenset(deps.holes))
        )
    return at, deps


def check_duration(ctx: Context, e: ast.Call, holes: set[str]) -> None:
    """Report a static duration that is not finite or too long, for some hole values.

    Evaluated for every combination of the grid values of the holes it
    uses when there are at most :data:`MAX_DURATION_CHECKS`, with the
    engines' IEEE arithmetic, before any engine sees the program.
    """
    specs = [h for h in ctx.holes if h.name in holes]
    if math.prod(len(h.grid) for h in specs) > MAX_DURATION_CHECKS:
        return
    duration = e.args[1]
    tick = ctx.tick_ms
    for combo in itertools.product(*(h.grid for h in specs)):
        binding = {h.name: v for h, v in zip(specs, combo, strict=True)}
        value = static_number(duration, ctx.consts, binding)
        if value is None:
            return  # a form this evaluator does not know (the engines check it)
        problem = duration_problem(f"'{e.func}'", value, tick)
        if problem is not None:
            where = "".join(
                f" when {n} = {show(v)}" if i == 0 else f", {n} = {show(v)}"
                for i, (n, v) in enumerate(binding.items())
            )
            ctx.error(problem + where, ast.caret(duration))
            return


def check_let(ctx: Context, name: str) -> tuple[AnyType | None, Deps]:
    """A let's type and deps, found once (a cycle is reported at the let that closes it)."""
    if name in ctx.lets:
        info = ctx.lets[name]
        return info.type, ctx.let_deps[name]
    if name in ctx.failed_lets:  # its errors are reported once, not at every use
        return None, ctx.failed_lets[name]
    decl = ctx.let_decls[name]
    if name in ctx.let_stack:
        cycle = " -> ".join([*ctx.let_stack[ctx.let_stack.index(name) :], name])
        ctx.error(f"'{name}' is defined in terms of itself ({cycle})", ast.caret(decl))
        return None, Deps(dynamic=True, static=False)
    ctx.let_stack.append(name)
    t, deps = check_expr(ctx, decl.expr)
    ctx.let_stack.pop()
    if name in ctx.lets:  # reported inside a cycle already
        return ctx.lets[name].type, ctx.let_deps[name]
    deps.static = False
    if isinstance(t, ListType):
        ctx.error(
            f"let '{name}' cannot hold a list: index the const where it is used",
            ast.caret(decl.expr),
        )
        t = None
    if t is not None:
        ctx.lets[name] = LetInfo(name, decl.expr, t, frozenset(deps.holes), deps.dynamic, decl.span)
        ctx.let_deps[name] = deps
        ctx.let_order.append(name)
    else:
        ctx.failed_lets[name] = deps
    return t, deps
