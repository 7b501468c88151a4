"""Static evaluation: a duration's value from literals, consts and hole values.

The checker evaluates a temporal operator's duration for the holes' grid
values before any engine runs; the engines evaluate it again at run time and
report a bad one with the same :func:`duration_problem` message.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sortsketch.language import ast
from sortsketch.language.limits import MAX_WINDOW_TICKS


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


def show(v: ast.Value) -> str:
    """A hole value as the sketch would write it (``true``, ``0.5``, ``"hi"``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return f'"{v}"'


def static_number(
    e: ast.Expr, consts: Mapping[str, ast.LiteralValue], holes: Mapping[str, ast.Value]
) -> float | None:
    """A static number expression's value under ``holes`` (float64 IEEE), or None.

    None means a form not evaluated here (a list index, say). The nesting of
    ``e`` is bounded by the limits checked after parsing.
    """
    value = static(e, consts, holes)
    return float(value) if isinstance(value, float) else None


def static(
    e: ast.Expr, consts: Mapping[str, ast.LiteralValue], holes: Mapping[str, ast.Value]
) -> ast.Value | None:
    """A static expression's value under ``holes``, or None where it is not known here."""
    if isinstance(e, ast.Number | ast.Bool | ast.String):
        return e.value
    if isinstance(e, ast.Name):
        if e.id in holes:
            return holes[e.id]
        value = consts.get(e.id)
        return None if isinstance(value, tuple) else value
    args = [static(c, consts, holes) for c in ast.children(e)]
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
