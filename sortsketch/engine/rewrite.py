"""Rewrites that keep a program's meaning but make grid evaluation cheaper.

``debounce(x < c, d)`` — "x has stayed below c for d ms" — is, by definition,
"the largest x of the window is below c". When ``c`` does not change over
time (holes and consts only), the vectorized engine would otherwise tabulate
the debounced comparison for every combination of the holes of ``c`` and ``d``
over every tick; rewritten as ``-debounce(-x, d) < c`` (the window maximum,
via the number form of ``debounce``, which is the window minimum) it tabulates
one window maximum per window length and compares per grid point in the FSM.

The equivalence holds tick for tick, NaN included: a NaN in the window makes
the bool debounce false and the window minimum NaN, and any comparison with
NaN is false; while ``t < k`` the bool form is false and the number form NaN.
Only ``<``, ``<=``, ``>``, ``>=`` are rewritten (``==`` has no such bound).
The scalar interpreter never sees rewritten programs: it stays the definition.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator

from sortsketch.errors import Span
from sortsketch.language import ast
from sortsketch.language.program import LetInfo, Program

_FLIP = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}


class _Rewriter:
    def __init__(self, program: Program):
        self.p = program
        # synthetic nodes get lines below zero, so their keys never meet a real node's
        self._lines: Iterator[int] = itertools.count(-1, -1)
        self._invariant_lets: dict[str, bool] = {}

    def span(self) -> Span:
        return Span(next(self._lines), 1)

    def time_invariant(self, e: ast.Expr) -> bool:
        """Built from literals, consts and holes only (the same value every tick)."""
        if isinstance(e, ast.Number | ast.Bool | ast.String):
            return True
        if isinstance(e, ast.Name):
            p = self.p
            if e.id in p.lets:
                if e.id not in self._invariant_lets:  # once per let, not once per use
                    self._invariant_lets[e.id] = self.time_invariant(p.lets[e.id].expr)
                return self._invariant_lets[e.id]
            return e.id in p.consts or any(h.name == e.id for h in p.holes)
        if isinstance(e, ast.Unary):
            return self.time_invariant(e.operand)
        if isinstance(e, ast.Binary):
            return self.time_invariant(e.left) and self.time_invariant(e.right)
        if isinstance(e, ast.Ternary):
            return all(self.time_invariant(c) for c in (e.cond, e.then, e.orelse))
        if isinstance(e, ast.Call) and e.func in ("abs", "min", "max"):
            return all(self.time_invariant(a) for a in e.args)
        return False

    def window_max(self, x: ast.Expr, d: ast.Expr) -> ast.Expr:
        negated = ast.Unary(self.span(), "-", x)
        low = ast.Call(self.span(), "debounce", self.span(), (negated, d))
        return ast.Unary(self.span(), "-", low)

    def window_min(self, x: ast.Expr, d: ast.Expr) -> ast.Expr:
        return ast.Call(self.span(), "debounce", self.span(), (x, d))

    def debounced_comparison(self, e: ast.Call) -> ast.Expr | None:
        arg, d = e.args
        if not (isinstance(arg, ast.Binary) and arg.op in _FLIP):
            return None
        op, left, right = arg.op, self.expr(arg.left), self.expr(arg.right)
        if self.time_invariant(left) and not self.time_invariant(right):
            op, left, right = _FLIP[op], right, left
        elif not self.time_invariant(right) or self.time_invariant(left):
            return None
        bound = self.window_max(left, d) if op in ("<", "<=") else self.window_min(left, d)
        return ast.Binary(self.span(), op, bound, right)

    def expr(self, e: ast.Expr) -> ast.Expr:
        if isinstance(e, ast.Call) and e.func == "debounce":
            rewritten = self.debounced_comparison(e)
            if rewritten is not None:
                return rewritten
        if isinstance(e, ast.Unary):
            return dataclasses.replace(e, operand=self.expr(e.operand))
        if isinstance(e, ast.Binary):
            return dataclasses.replace(e, left=self.expr(e.left), right=self.expr(e.right))
        if isinstance(e, ast.Ternary):
            return dataclasses.replace(
                e, cond=self.expr(e.cond), then=self.expr(e.then), orelse=self.expr(e.orelse)
            )
        if isinstance(e, ast.Index):
            return dataclasses.replace(e, target=self.expr(e.target), index=self.expr(e.index))
        if isinstance(e, ast.Call):
            return dataclasses.replace(e, args=tuple(self.expr(a) for a in e.args))
        return e

    def stmts(self, body: tuple[ast.Stmt, ...]) -> tuple[ast.Stmt, ...]:
        out: list[ast.Stmt] = []
        for s in body:
            if isinstance(s, ast.Assign | ast.Emit):
                out.append(dataclasses.replace(s, expr=self.expr(s.expr)))
            elif isinstance(s, ast.If):
                out.append(
                    dataclasses.replace(
                        s, cond=self.expr(s.cond), then=self.stmts(s.then), orelse=self.stmts(s.orelse)
                    )
                )
            else:
                out.append(s)
        return tuple(out)


def with_window_bounds(program: Program) -> Program:
    """``program`` with every debounced comparison against a constant as a window bound."""
    r = _Rewriter(program)
    lets: dict[str, LetInfo] = {
        name: dataclasses.replace(info, expr=r.expr(info.expr)) for name, info in program.lets.items()
    }
    return dataclasses.replace(
        program, lets=lets, init=r.stmts(program.init), transition=r.stmts(program.transition)
    )
