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

from sortsketch.language import ast
from sortsketch.language.checker import retype
from sortsketch.language.program import Program

_FLIP = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}


class _Rewriter:
    """Rewrites the debounced comparisons of one program's expressions.

    A node it makes spans the source it stands for: the comparison
    ``-debounce(-x, d) < c``, its bound and its ``debounce`` span the call
    ``debounce(x < c, d)`` they replace, ``-x`` the comparison ``x < c``; each
    kind once per extent, so their keys (:func:`~sortsketch.language.ast.node_key`)
    meet no other node's.
    """

    def __init__(self, program: Program):
        self.p = program
        self._invariant_lets: dict[str, bool] = {}

    def time_invariant(self, e: ast.Expr) -> bool:
        """Built from literals, consts and holes only (the same value every tick)."""
        if isinstance(e, ast.Name):
            p = self.p
            if e.id in p.lets:
                if e.id not in self._invariant_lets:  # once per let, not once per use
                    self._invariant_lets[e.id] = self.time_invariant(p.lets[e.id].expr)
                return self._invariant_lets[e.id]
            return e.id in p.consts or any(h.name == e.id for h in p.holes)
        if isinstance(e, ast.Index) or (isinstance(e, ast.Call) and e.func not in _PURE):
            return False  # a temporal operator, or a list element (kept out of bounds)
        return all(self.time_invariant(c) for c in ast.children(e))

    def debounced_comparison(self, e: ast.Call) -> ast.Expr | None:
        """``e`` as a window bound compared with its constant side, or None."""
        arg, d = e.args
        if not (isinstance(arg, ast.Binary) and arg.op in _FLIP):
            return None
        op, left, right = arg.op, self.expr(arg.left), self.expr(arg.right)
        if self.time_invariant(left) and not self.time_invariant(right):
            op, left, right = _FLIP[op], right, left
        elif not self.time_invariant(right) or self.time_invariant(left):
            return None
        if op in ("<", "<="):  # the window's maximum, -(minimum of -x)
            negated = ast.Unary(arg.span, "-", left)
            low = ast.Call(e.span, "debounce", e.func_span, (negated, d))
            bound: ast.Expr = ast.Unary(e.span, "-", low)
        else:  # the window's minimum
            bound = ast.Call(e.span, "debounce", e.func_span, (left, d))
        return ast.Binary(e.span, op, bound, right, at=arg.at)

    def expr(self, e: ast.Expr) -> ast.Expr:
        """``e`` with every debounced comparison below it rewritten (``e`` if none is)."""
        if isinstance(e, ast.Call) and e.func == "debounce":
            rewritten = self.debounced_comparison(e)
            if rewritten is not None:
                return rewritten
        return ast.with_children(e, [self.expr(c) for c in ast.children(e)])


_PURE = ("abs", "min", "max")


def with_window_bounds(program: Program) -> Program:
    """``program`` with every debounced comparison against a constant as a window bound.

    The result is a checked program (:func:`~sortsketch.language.checker.retype`):
    every node, the rewritten ones included, has its type, and its temporal
    operators are the ones it runs. ``program`` itself when nothing is rewritten.
    """
    r = _Rewriter(program)
    lets = {name: r.expr(info.expr) for name, info in program.lets.items()}
    init = ast.map_stmts(program.init, r.expr)
    transition = ast.map_stmts(program.transition, r.expr)
    unchanged = all(lets[n] is info.expr for n, info in program.lets.items()) and all(
        a is b
        for a, b in zip(
            ast.stmt_exprs(init) + ast.stmt_exprs(transition),
            ast.stmt_exprs(program.init) + ast.stmt_exprs(program.transition),
            strict=True,
        )
    )
    if unchanged:
        return program
    return retype(program, lets, init, transition)
