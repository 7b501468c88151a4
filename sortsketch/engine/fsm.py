"""The transition function stepped with numpy masks for many grid points at once.

Each distinct key (a grid point's tuple of guard traces, see
:mod:`sortsketch.engine.vectorized`) is a lane; control flow is a mask over
lanes, statements update only the lanes they reach, and branches no lane takes
are skipped. This is the engine's FSM for small work and the oracle the numba
kernel (:mod:`sortsketch.engine.kernel`) is tested beside.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from sortsketch.engine.signals import (
    BadIndexError,
    Codes,
    StaticSignals,
    binary,
    minmax,
    valid_index,
)
from sortsketch.language import ast
from sortsketch.language.program import Program


def state_dtype(program: Program) -> type[np.signedinteger]:
    """The smallest integer type that holds the program's state codes (memory: (U, T))."""
    return np.int8 if len(program.states) <= np.iinfo(np.int8).max else np.int16


class MaskedFsm:
    """Steps the transition function for many grid points at once, with masks."""

    def __init__(
        self,
        program: Program,
        codes: Codes,
        static: StaticSignals,
        leaves: Mapping[ast.NodeKey, np.ndarray],
        poisons: Mapping[ast.NodeKey, np.ndarray],
        n: int,
    ):
        self.p = program
        self.codes = codes
        self.static = static
        self.leaves = leaves  # per guard: (n, T or 1)
        self.poisons = poisons  # per guard that can read a bad list index: (n, T or 1)
        self.n = n
        self.t = 0
        self.vars: dict[str, np.ndarray] = {}
        self.lets: dict[str, np.ndarray] = {}
        self.state = np.zeros(n, dtype=state_dtype(program))

    def run(self, n_ticks: int) -> np.ndarray:
        """State codes per point and tick, shape ``(n, T)``."""
        n = self.n
        everyone = np.ones(n, dtype=bool)
        for name, (_, v) in self.p.vars.items():
            self.vars[name] = np.broadcast_to(self.codes.array(v), (n,)).copy()
        self.block(self.p.init, everyone)
        out = np.empty((n, n_ticks), dtype=state_dtype(self.p))
        dynamic_lets = [name for name in self.p.let_order if self.p.lets[name].dynamic]
        for t in range(n_ticks):
            self.t = t
            self.lets = {}
            for name in dynamic_lets:
                self.lets[name] = self.eval(self.p.lets[name].expr, everyone)
            self.next_state = self.state.copy()
            self.block(self.p.transition, everyone)
            self.state = self.next_state
            out[:, t] = self.state
        return out

    def block(self, stmts: Sequence[ast.Stmt], mask: np.ndarray) -> np.ndarray:
        """Run statements for the points in ``mask``; return those that did not return."""
        for s in stmts:
            if not mask.any():
                return mask
            if isinstance(s, ast.Assign):
                value = self.eval(s.expr, mask)
                self.vars[s.name] = np.where(mask, value, self.vars[s.name])
            elif isinstance(s, ast.Emit):
                self.eval(s.expr, mask)  # outputs do not affect states, but errors must show
            elif isinstance(s, ast.Return):
                self.next_state[mask] = self.codes.codes[s.state]
                mask = np.zeros_like(mask)
            else:
                assert isinstance(s, ast.If)
                c = np.broadcast_to(self.eval(s.cond, mask), mask.shape)
                then_mask = mask & c
                else_mask = mask & ~c
                mask = self.block(s.then, then_mask) | self.block(s.orelse, else_mask)
        return mask

    def eval(self, e: ast.Expr, mask: np.ndarray) -> np.ndarray:
        """``e`` for the points in ``mask`` at this tick, shape ``(n,)`` (others: any value)."""
        key = ast.node_key(e)
        leaf = self.leaves.get(key)
        if leaf is not None:
            bad = self.poisons.get(key)
            if bad is not None:
                hit = mask & (bad[:, self.t] if bad.shape[1] > 1 else bad[:, 0])
                if hit.any():
                    raise BadIndexError(row=int(np.argmax(hit)))
            return leaf[:, self.t] if leaf.shape[1] > 1 else leaf[:, 0]
        if isinstance(e, ast.Number | ast.Bool | ast.String):
            return self.codes.array(e.value)
        if isinstance(e, ast.Name):
            p = self.p
            if e.id == "curState":
                return self.state
            if e.id in self.vars:
                return self.vars[e.id]
            if e.id in self.lets:
                return self.lets[e.id]
            if e.id in p.consts:
                return self.codes.array(p.consts[e.id])
            if e.id in p.lets:
                # a let too large to be a guard: evaluated once a tick for every
                # lane, as the interpreter evaluates every let on every tick
                if e.id not in self.lets:
                    self.lets[e.id] = self.eval(p.lets[e.id].expr, np.ones(self.n, dtype=bool))
                return self.lets[e.id]
            raise AssertionError(f"{e.id} should be a guard")
        if isinstance(e, ast.Unary):
            x = self.eval(e.operand, mask)
            return ~x if e.op == "!" else -x
        if isinstance(e, ast.Binary):
            left = self.eval(e.left, mask)
            if e.op == "&&":
                return left & self.eval(e.right, mask & left)
            if e.op == "||":
                return left | self.eval(e.right, mask & ~left)
            return binary(e.op, left, self.eval(e.right, mask))
        if isinstance(e, ast.Ternary):
            c = self.eval(e.cond, mask)
            then_mask, else_mask = mask & c, mask & ~c
            if not then_mask.any():  # a branch no point in the mask takes is not evaluated
                return self.eval(e.orelse, else_mask)
            if not else_mask.any():
                return self.eval(e.then, then_mask)
            return np.where(c, self.eval(e.then, then_mask), self.eval(e.orelse, else_mask))
        if isinstance(e, ast.Index):
            seq = self.static.list_array(e.target)
            idx = np.broadcast_to(self.eval(e.index, mask), mask.shape)
            bad = mask & ~valid_index(idx, len(seq))
            if bad.any():
                raise BadIndexError(row=int(np.argmax(bad)))
            return seq[np.where(bad | ~mask, 0, idx).astype(np.int64)]
        if isinstance(e, ast.Call):
            if e.func == "abs":
                return np.abs(self.eval(e.args[0], mask))
            if e.func in ("min", "max"):
                return minmax(e.func, self.eval(e.args[0], mask), self.eval(e.args[1], mask))
        raise AssertionError(f"unexpected dynamic expression {e!r}")
