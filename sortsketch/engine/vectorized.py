"""The vectorized engine: a sketch's state trace at every point of the hole grid.

It gives exactly the scalar interpreter's state traces (tests check this), far
faster, by using the structure of the problem:

1. **Signals that do not depend on the state** (inputs, holes, consts, temporal
   operators and the lets built from them) are evaluated once over time in a
   *broadcast layout*: an array of shape ``(s_1, ..., s_H, T)`` where ``s_h``
   is hole h's grid size if the signal depends on hole h and 1 otherwise. So
   ``debounce(abs(faceYawAngle) < minDisengagedAngle, disengagedTimeout)`` is
   computed for the 25 combinations of its two holes, not for the whole grid.
   Temporal operators use run lengths and shifted windows, one pass per
   distinct window length.
2. **Guards**: the transition reads these signals through a few maximal
   state-independent sub-expressions (the *guards*, each bounded in size). A
   grid point's state trace depends only on its guards' traces, so grid points
   whose guard traces are all identical are evaluated once: each guard's
   distinct traces get ids, and a point's key is its tuple of ids.
3. **The FSM** is stepped over time for all distinct keys at once, with masks
   for control flow, in chunks so that memory stays bounded; when there are
   many distinct keys, a numba kernel generated from the program
   (:mod:`sortsketch.engine.kernel`) steps them with scalar code instead.

Axes: ``T`` ticks; ``N`` grid points (holes in declaration order, each hole's
values in grid order, the last hole varying fastest); ``U`` distinct keys.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sortsketch.engine import kernel
from sortsketch.engine.interpreter import run_trace, window_ticks
from sortsketch.engine.rewrite import with_window_bounds
from sortsketch.errors import SketchRuntimeError, UsageError
from sortsketch.language import ast
from sortsketch.language.program import ListType, Program

GUARD_BYTES = 1 << 27
"""The most bytes one guard's table may take before dedupe, reckoned at 1024 ticks."""

CHUNK_POINTS = 1 << 15
"""Distinct keys stepped through the numpy FSM at once."""

KERNEL_MIN_WORK = 1 << 21
"""Distinct keys x ticks from which the compiled kernel beats numpy masks (measured)."""


@dataclass(frozen=True)
class HoleGrid:
    """The grid the engine enumerates: per hole (declaration order) its values."""

    names: tuple[str, ...]
    values: tuple[tuple[ast.Value, ...], ...]

    @classmethod
    def of(cls, program: Program) -> HoleGrid:
        return cls(tuple(h.name for h in program.holes), tuple(h.grid for h in program.holes))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.values)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def point(self, index: int) -> dict[str, ast.Value]:
        """The hole values of grid point ``index``."""
        if not 0 <= index < self.size:
            raise IndexError(f"grid point {index} outside 0..{self.size - 1}")
        coords = np.unravel_index(index, self.shape) if self.names else ()
        return {n: v[int(i)] for n, v, i in zip(self.names, self.values, coords, strict=True)}

    def index_of(self, holes: Mapping[str, ast.Value]) -> int | None:
        """The grid index of an assignment, or None if a value is not a grid point."""
        coords = []
        for n, vals in zip(self.names, self.values, strict=True):
            try:
                coords.append(vals.index(holes[n]))
            except ValueError:
                return None
        return int(np.ravel_multi_index(coords, self.shape)) if coords else 0


class _Codes:
    """Interning of every string a program can produce, as small ints.

    States come first, so a state's code is its index in ``program.states``.
    """

    def __init__(self, program: Program, grid: HoleGrid):
        self.codes: dict[str, int] = {}
        for s in program.states:
            self.add(s)
        for v in program.consts.values():
            self._walk(v)
        for vals in grid.values:
            for v in vals:
                self._walk(v)
        for _, v in program.vars.values():
            self._walk(v)
        for node in _all_exprs(program):
            if isinstance(node, ast.String):
                self.add(node.value)

    def _walk(self, v: ast.LiteralValue) -> None:
        if isinstance(v, str):
            self.add(v)
        elif isinstance(v, tuple):
            for x in v:
                self._walk(x)

    def add(self, s: str) -> int:
        return self.codes.setdefault(s, len(self.codes))

    def array(self, v: ast.LiteralValue) -> np.ndarray:
        """A literal (or constant list) as a numpy array of its runtime representation."""
        if isinstance(v, tuple):
            return np.array([self.array(x) for x in v])
        if isinstance(v, str):
            return np.array(self.codes[v], dtype=np.int32)
        if isinstance(v, bool):
            return np.array(v)
        return np.array(v, dtype=np.float64)


def _children(e: ast.Expr) -> tuple[ast.Expr, ...]:
    if isinstance(e, ast.Unary):
        return (e.operand,)
    if isinstance(e, ast.Binary):
        return (e.left, e.right)
    if isinstance(e, ast.Ternary):
        return (e.cond, e.then, e.orelse)
    if isinstance(e, ast.Index):
        return (e.target, e.index)
    if isinstance(e, ast.Call):
        return e.args
    return ()


def _stmt_exprs(stmts: Sequence[ast.Stmt]) -> list[ast.Expr]:
    out: list[ast.Expr] = []
    for s in stmts:
        if isinstance(s, ast.Assign | ast.Emit):
            out.append(s.expr)
        elif isinstance(s, ast.If):
            out.append(s.cond)
            out.extend(_stmt_exprs(s.then))
            out.extend(_stmt_exprs(s.orelse))
    return out


def _all_exprs(program: Program) -> list[ast.Expr]:
    roots = [info.expr for info in program.lets.values()]
    roots += _stmt_exprs(program.init) + _stmt_exprs(program.transition)
    out: list[ast.Expr] = []
    stack = list(roots)
    while stack:
        e = stack.pop()
        out.append(e)
        stack.extend(_children(e))
    return out


class _Analysis:
    """Per-node facts: does it depend on the state, and on which holes."""

    def __init__(self, program: Program, grid: HoleGrid):
        self.program = program
        self.axis = {n: i for i, n in enumerate(grid.names)}
        self._dynamic: dict[ast.NodeKey, bool] = {}
        self._holes: dict[ast.NodeKey, frozenset[str]] = {}

    def dynamic(self, e: ast.Expr) -> bool:
        key = ast.node_key(e)
        if key not in self._dynamic:
            if isinstance(e, ast.Name):
                p = self.program
                r = e.id == "curState" or e.id in p.vars or (e.id in p.lets and p.lets[e.id].dynamic)
            else:
                r = any(self.dynamic(c) for c in _children(e))
            self._dynamic[key] = r
        return self._dynamic[key]

    def holes(self, e: ast.Expr) -> frozenset[str]:
        key = ast.node_key(e)
        if key not in self._holes:
            if isinstance(e, ast.Name):
                p = self.program
                if e.id in self.axis:
                    r = frozenset({e.id})
                elif e.id in p.lets:
                    r = p.lets[e.id].holes
                else:
                    r = frozenset()
            else:
                r = frozenset().union(*(self.holes(c) for c in _children(e)))
            self._holes[key] = r
        return self._holes[key]


class _Static:
    """Evaluates state-independent expressions over all ticks in the broadcast layout."""

    def __init__(
        self,
        program: Program,
        grid: HoleGrid,
        codes: _Codes,
        inputs: Mapping[str, np.ndarray],
        n_ticks: int,
    ):
        self.program = program
        self.grid = grid
        self.codes = codes
        self.n_ticks = n_ticks
        self.rank = len(grid.names) + 1
        self.cache: dict[ast.NodeKey, np.ndarray] = {}
        self.poisons: dict[ast.NodeKey, np.ndarray | None] = {}
        self.inputs = {}
        for name, kind in program.inputs.items():
            arr = np.asarray(inputs[name], dtype=np.float64 if kind == "number" else bool)
            if arr.shape != (n_ticks,):
                raise UsageError(f"input '{name}' has shape {arr.shape}, expected ({n_ticks},)")
            self.inputs[name] = arr.reshape((1,) * (self.rank - 1) + (n_ticks,))
        self.holes = {}
        for axis, (name, vals) in enumerate(zip(grid.names, grid.values, strict=True)):
            shape = [1] * self.rank
            shape[axis] = len(vals)
            self.holes[name] = np.stack([codes.array(v) for v in vals]).reshape(shape)

    def scalar(self, v: ast.LiteralValue) -> np.ndarray:
        return self.codes.array(v).reshape((1,) * self.rank)

    def eval(self, e: ast.Expr) -> np.ndarray:
        key = ast.node_key(e)
        if key not in self.cache:
            self.cache[key] = self._eval(e)
        return self.cache[key]

    def _eval(self, e: ast.Expr) -> np.ndarray:
        if isinstance(e, ast.Number | ast.Bool | ast.String):
            return self.scalar(e.value)
        if isinstance(e, ast.Name):
            p = self.program
            if e.id in self.holes:
                return self.holes[e.id]
            if e.id in self.inputs:
                return self.inputs[e.id]
            if e.id in p.consts:
                return self.scalar(p.consts[e.id])
            if e.id in p.lets:
                return self.eval(p.lets[e.id].expr)
            raise AssertionError(f"{e.id} is not static")
        if isinstance(e, ast.Unary):
            x = self.eval(e.operand)
            return ~x if e.op == "!" else -x
        if isinstance(e, ast.Binary):
            return binary(e.op, self.eval(e.left), self.eval(e.right))
        if isinstance(e, ast.Ternary):
            return np.where(self.eval(e.cond), self.eval(e.then), self.eval(e.orelse))
        if isinstance(e, ast.Index):
            seq = self.list_array(e.target)
            idx = self.eval(e.index)
            # invalid indices read element 0 here; poison() marks them, and the
            # error is raised only where the interpreter would evaluate them
            ok = _valid_index(idx, len(seq))
            return seq[np.where(ok, idx, 0).astype(np.int64)]
        if isinstance(e, ast.Call):
            if e.func == "abs":
                return np.abs(self.eval(e.args[0]))
            if e.func in ("min", "max"):
                return minmax(e.func, self.eval(e.args[0]), self.eval(e.args[1]))
            return self.temporal(e)
        raise AssertionError(f"unknown expression {e!r}")

    def poison(self, e: ast.Expr) -> np.ndarray | None:
        """Where evaluating ``e`` (lazily, as the interpreter does) reads a bad list index.

        Broadcast layout like :meth:`eval`, or None when it never does. The
        arguments of temporal operators are excluded: they are evaluated every
        tick whatever the control flow, and :meth:`check_always` covers them.
        """
        key = ast.node_key(e)
        if key in self.poisons:
            return self.poisons[key]
        r: np.ndarray | None
        if isinstance(e, ast.Name):
            p = self.program
            r = self.poison(p.lets[e.id].expr) if e.id in p.lets else None
        elif isinstance(e, ast.Index):
            seq = self.list_array(e.target)
            bad = ~_valid_index(self.eval(e.index), len(seq))
            r = _union(self.poison(e.index), bad if bad.any() else None)
        elif isinstance(e, ast.Ternary):
            c = self.eval(e.cond)
            pt, pe = self.poison(e.then), self.poison(e.orelse)
            branch = None if pt is None and pe is None else np.where(
                c, False if pt is None else pt, False if pe is None else pe
            )
            r = _union(self.poison(e.cond), branch)
        elif isinstance(e, ast.Binary) and e.op in ("&&", "||"):
            left = self.eval(e.left)
            pr = self.poison(e.right)
            reached = None if pr is None else (left if e.op == "&&" else ~left) & pr
            r = _union(self.poison(e.left), reached)
        elif isinstance(e, ast.Call) and e.func in ("average", "delay", "debounce"):
            r = None
        else:
            r = None
            for child in _children(e):
                r = _union(r, self.poison(child))
        self.poisons[key] = r
        return r

    def check_always(self, e: ast.Expr) -> None:
        """Raise if ``e``, evaluated at every tick for every point, ever reads a bad index."""
        if not _reads_list(self.program, e):
            return  # nothing to check, and evaluating it whole could be large
        self.eval(e)
        bad = self.poison(e)
        if bad is not None and bad.any():
            tick = int(np.argwhere(bad)[0][-1]) if bad.shape[-1] > 1 else 0
            raise SketchRuntimeError(
                f"{self.program.filename}:{e.span.line}:{e.span.column}: error: at tick "
                f"{tick}: a list index is not a whole number in range"
            )

    def list_array(self, target: ast.Expr) -> np.ndarray:
        assert isinstance(target, ast.Name) and target.id in self.program.consts
        return self.codes.array(self.program.consts[target.id])

    def temporal(self, e: ast.Call) -> np.ndarray:
        x = self.eval(e.args[0])
        # a constant argument still has a history: give it the time axis
        x = np.broadcast_to(x, x.shape[:-1] + (self.n_ticks,))
        duration = self.eval(e.args[1])
        tick = self.program.tick_ms
        ks = np.vectorize(lambda d: window_ticks(float(d), tick), otypes=[np.int64])(duration)
        windows = np.unique(ks)
        # one result per distinct window, then each element picks its own window's
        stack = np.stack([temporal_op(e.func, x, int(k)) for k in windows])
        pick = np.asarray(np.searchsorted(windows, ks))[np.newaxis]
        ndim = max(stack.ndim, pick.ndim)
        stack = stack.reshape((stack.shape[0],) + (1,) * (ndim - stack.ndim) + stack.shape[1:])
        pick = pick.reshape((1,) * (ndim - pick.ndim) + pick.shape)
        return np.take_along_axis(stack, pick, axis=0)[0]


def _union(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """``a | b`` where None means nowhere."""
    if a is None:
        return b
    if b is None:
        return a
    return a | b


def _reads_list(program: Program, e: ast.Expr, seen: frozenset[str] = frozenset()) -> bool:
    """Whether ``e`` (through its lets) indexes a list anywhere."""
    if isinstance(e, ast.Index):
        return True
    if isinstance(e, ast.Name) and e.id in program.lets and e.id not in seen:
        return _reads_list(program, program.lets[e.id].expr, seen | {e.id})
    return any(_reads_list(program, c, seen) for c in _children(e))


def _valid_index(idx: np.ndarray, n: int) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(idx) & (np.floor(idx) == idx) & (idx >= 0) & (idx < n)


def binary(op: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A binary operator on broadcastable arrays, with the interpreter's semantics."""
    with np.errstate(all="ignore"):
        if op == "&&":
            return a & b
        if op == "||":
            return a | b
        if op == "+":
            return a + b
        if op == "-":
            return a - b
        if op == "*":
            return a * b
        if op == "/":
            return np.divide(a, b)
        if op == "%":
            return np.fmod(a, b)
        if op == "<":
            return a < b
        if op == "<=":
            return a <= b
        if op == ">":
            return a > b
        if op == ">=":
            return a >= b
        if op == "==":
            return a == b
        if op == "!=":
            return a != b
    raise AssertionError(op)


def minmax(func: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``min``/``max`` propagating NaN, the first argument on ties (as the interpreter)."""
    with np.errstate(invalid="ignore"):
        pick_b = (b < a) if func == "min" else (b > a)
        r = np.where(pick_b, b, a)
        return np.where(np.isnan(a) | np.isnan(b), np.nan, r)


def temporal_op(op: str, x: np.ndarray, k: int) -> np.ndarray:
    """``average``/``delay``/``debounce`` over the last axis (time), window k ticks.

    ``x`` has shape ``(..., T)`` (T may be 1 for a constant); the result has
    shape ``(..., T)`` with the same T.
    """
    n = x.shape[-1]
    t = np.arange(n)
    if op == "delay":
        return x[..., np.where(t >= k, t - k, 0)]
    if op == "average":
        # summed oldest first from -0.0, as the interpreter does, so results agree to
        # the bit; ticks before 0 add -0.0, which leaves any sum unchanged
        total = np.full(x.shape, -0.0)
        with np.errstate(all="ignore"):
            for j in range(min(k, n - 1), -1, -1):
                shifted = np.full(x.shape, -0.0)
                shifted[..., j:] = x[..., : n - j]
                total += shifted
            return total / (np.minimum(t, k) + 1)
    # debounce
    if x.dtype == bool:
        # run length of trues ending at t
        last_false = np.maximum.accumulate(np.where(x, -1, t), axis=-1)
        return (t >= k) & (t - last_false >= k + 1)
    low = np.array(x, dtype=np.float64, copy=True)
    for j in range(1, min(k, n - 1) + 1):
        shifted = np.full(x.shape, np.inf)
        shifted[..., j:] = x[..., : n - j]
        with np.errstate(invalid="ignore"):
            low = np.where(shifted < low, shifted, low)
        low = np.where(np.isnan(shifted), np.nan, low)
    low = np.where(np.isnan(x), np.nan, low)
    return np.where(t >= k, low, np.nan)


@dataclass
class _Guard:
    """A state-independent sub-expression read by the FSM, tabulated per distinct trace."""

    expr: ast.Expr
    ids: np.ndarray  # (N,) per grid point: which distinct trace
    table: np.ndarray  # (n_distinct, T or 1)
    poison: np.ndarray | None = None  # (n_distinct, T or 1): reads a bad list index


class _Fsm:
    """Steps the transition function for many grid points at once, with masks."""

    def __init__(
        self,
        program: Program,
        codes: _Codes,
        static: _Static,
        leaves: Mapping[ast.NodeKey, np.ndarray],
        poisons: Mapping[ast.NodeKey, np.ndarray],
        analysis: _Analysis,
        n: int,
    ):
        self.p = program
        self.codes = codes
        self.static = static
        self.leaves = leaves  # per guard: (n, T or 1)
        self.poisons = poisons  # per guard that can read a bad list index: (n, T or 1)
        self.analysis = analysis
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
        key = ast.node_key(e)
        leaf = self.leaves.get(key)
        if leaf is not None:
            bad = self.poisons.get(key)
            if bad is not None:
                hit = mask & (bad[:, self.t] if bad.shape[1] > 1 else bad[:, 0])
                if hit.any():
                    raise SketchRuntimeError(
                        f"{self.p.filename}:{e.span.line}:{e.span.column}: error: at tick "
                        f"{self.t}: a list index is not a whole number in range"
                    )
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
                return self.eval(p.lets[e.id].expr, mask)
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
            return np.where(c, self.eval(e.then, mask & c), self.eval(e.orelse, mask & ~c))
        if isinstance(e, ast.Index):
            seq = self.static.list_array(e.target)
            idx = np.broadcast_to(self.eval(e.index, mask), mask.shape)
            bad = mask & ~_valid_index(idx, len(seq))
            if bad.any():
                i = float(idx[np.argmax(bad)])
                raise SketchRuntimeError(
                    f"{self.p.filename}:{e.span.line}:{e.span.column}: error: at tick {self.t}: "
                    f"list index {i:g} is not a whole number in 0..{len(seq) - 1}"
                )
            return seq[np.where(bad | ~mask, 0, idx).astype(np.int64)]
        if isinstance(e, ast.Call):
            if e.func == "abs":
                return np.abs(self.eval(e.args[0], mask))
            if e.func in ("min", "max"):
                return minmax(e.func, self.eval(e.args[0], mask), self.eval(e.args[1], mask))
        raise AssertionError(f"unexpected dynamic expression {e!r}")


@dataclass
class GridRun:
    """The distinct behaviours of a program over a hole grid on one input trace.

    ``inverse[i]`` is grid point i's distinct key; ``states`` has the state
    codes of each key, shape ``(U, T)``.
    """

    program: Program
    grid: HoleGrid
    inverse: np.ndarray  # (N,)
    states: np.ndarray  # (U, T) state codes (see state_dtype)

    @property
    def n_distinct(self) -> int:
        return int(self.states.shape[0])

    def state_codes(self, points: np.ndarray | Sequence[int]) -> np.ndarray:
        """State codes of the given grid points, shape ``(len(points), T)``."""
        return self.states[self.inverse[np.asarray(points)]]

    def states_of(self, point: int) -> list[str]:
        return [self.program.states[c] for c in self.states[self.inverse[point]]]

    def overlap(self, target: Sequence[str]) -> np.ndarray:
        """Overlap (paper Eq. 3) of every grid point's trace with ``target``, shape ``(N,)``."""
        codes = encode_states(self.program, target)
        if codes.shape[0] != self.states.shape[1]:
            raise UsageError(
                f"the target has {codes.shape[0]} ticks but the input has {self.states.shape[1]}"
            )
        if not codes.size:
            return np.ones(len(self.inverse))
        per_key = np.empty(len(self.states))
        for lo in range(0, len(self.states), CHUNK_POINTS):  # bounded temporaries
            hits = np.count_nonzero(self.states[lo : lo + CHUNK_POINTS] == codes, axis=1)
            per_key[lo : lo + CHUNK_POINTS] = hits / codes.shape[0]
        return per_key[self.inverse]


def state_dtype(program: Program) -> type[np.signedinteger]:
    """The smallest integer type that holds the program's state codes (memory: (U, T))."""
    return np.int8 if len(program.states) <= np.iinfo(np.int8).max else np.int16


def encode_states(program: Program, states: Sequence[str]) -> np.ndarray:
    index = {s: i for i, s in enumerate(program.states)}
    try:
        return np.array([index[s] for s in states], dtype=state_dtype(program))
    except KeyError as e:
        raise UsageError(f"state \"{e.args[0]}\" is not a state of {program.name}") from None


class VectorizedEngine:
    """Runs one program over a hole grid, many input traces.

    Construction analyses the program (no I/O) and rewrites it into an
    equivalent one that is cheaper over a grid
    (:func:`~sortsketch.engine.rewrite.with_window_bounds`); :meth:`run`
    evaluates one input trace over the whole grid.
    """

    def __init__(
        self,
        program: Program,
        grid: HoleGrid | None = None,
        fsm: Literal["auto", "numpy", "numba"] = "auto",
    ):
        self.source_program = program
        self.program = with_window_bounds(program)
        self.fsm = fsm
        self.grid = grid or HoleGrid.of(program)
        if len(self.program.states) >= np.iinfo(np.int16).max:
            raise UsageError("too many states for the vectorized engine")
        self.codes = _Codes(self.program, self.grid)
        self.analysis = _Analysis(self.program, self.grid)
        self._guards = self._find_guards()

    def _find_guards(self) -> list[ast.Expr]:
        """Maximal state-independent sub-expressions read by the FSM, bounded in size."""
        guards: dict[ast.NodeKey, ast.Expr] = {}
        shape = self.grid.shape
        axis = self.analysis.axis

        def visit(e: ast.Expr) -> None:
            if isinstance(e, ast.Number | ast.Bool | ast.String):
                return
            if isinstance(e, ast.Name) and (e.id in self.program.consts or e.id == "curState"):
                return
            if isinstance(e, ast.Name) and e.id in self.program.vars:
                return
            if not self.analysis.dynamic(e) and not _is_list(self.program, e):
                combos = math.prod(shape[axis[h]] for h in self.analysis.holes(e))
                temporal = isinstance(e, ast.Call) and e.func in ("average", "delay", "debounce")
                atom = not _children(e) and not (
                    isinstance(e, ast.Name) and e.id in self.program.lets
                )
                itemsize = 1 if _is_bool(self.program, e) else 8
                if combos * 1024 * itemsize <= GUARD_BYTES or temporal or atom:
                    guards[ast.node_key(e)] = e
                    return
            if isinstance(e, ast.Name) and e.id in self.program.lets:
                visit(self.program.lets[e.id].expr)
                return
            if isinstance(e, ast.Index):
                visit(e.index)
                return
            for c in _children(e):
                visit(c)

        for name in self.program.let_order:
            if self.program.lets[name].dynamic:
                visit(self.program.lets[name].expr)
        for e in _stmt_exprs(self.program.init) + _stmt_exprs(self.program.transition):
            visit(e)
        return list(guards.values())

    def run(self, inputs: Mapping[str, np.ndarray], n_ticks: int) -> GridRun:
        """Evaluate every grid point on one input trace."""
        static = _Static(self.program, self.grid, self.codes, inputs, n_ticks)
        n_points = self.grid.size
        full = self.grid.shape
        # the interpreter evaluates every let and every temporal argument at every tick
        for name in self.program.let_order:
            if not self.program.lets[name].dynamic:
                static.check_always(self.program.lets[name].expr)
        for op in self.program.temporal:
            static.check_always(op.arg)
        guards: list[_Guard] = []
        for e in self._guards:
            arr = static.eval(e)
            bad = static.poison(e)
            if bad is not None:
                shape = np.broadcast_shapes(arr.shape, bad.shape)
                arr, bad = np.broadcast_to(arr, shape), np.broadcast_to(bad, shape)
            hole_axes = self.analysis.holes(e) and arr.ndim > 1
            axes = arr.shape[:-1] if hole_axes else (1,) * len(full)
            flat = arr.reshape(-1, arr.shape[-1]) if arr.ndim > 1 else arr.reshape(1, -1)
            table, ids = _unique_rows(flat)
            poison_table = None
            if bad is not None:
                flat_bad = bad.reshape(flat.shape)
                _, bad_ids = _unique_rows(flat_bad)
                _, first, ids = np.unique(
                    ids * (int(bad_ids.max()) + 1) + bad_ids, return_index=True, return_inverse=True
                )
                ids = ids.reshape(-1)
                table, poison_table = flat[first], flat_bad[first]
            ids_full = np.broadcast_to(ids.reshape(axes), full).reshape(-1) if full else ids
            guards.append(_Guard(e, ids_full, table, poison_table))
        key = np.zeros(n_points, dtype=np.int64)
        radix = 1
        for g in guards:
            m = len(g.table)
            if m == 1:
                continue
            if radix * m >= (1 << 62):
                _, key = np.unique(key, return_inverse=True)
                radix = int(key.max()) + 1
            key = key * m + g.ids
            radix *= m
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        if self._use_kernel(guards, len(first) * n_ticks):
            states = self._run_kernel(guards, first, inputs, n_ticks)
            return GridRun(self.program, self.grid, inverse.reshape(-1), states)
        states = np.empty((len(first), n_ticks), dtype=state_dtype(self.program))
        for lo in range(0, len(first), CHUNK_POINTS):
            reps = first[lo : lo + CHUNK_POINTS]
            leaves = {ast.node_key(g.expr): g.table[g.ids[reps]] for g in guards}
            poisons = {
                ast.node_key(g.expr): g.poison[g.ids[reps]] for g in guards if g.poison is not None
            }
            fsm = _Fsm(self.program, self.codes, static, leaves, poisons, self.analysis, len(reps))
            states[lo : lo + len(reps)] = fsm.run(n_ticks)
        return GridRun(self.program, self.grid, inverse.reshape(-1), states)

    def _use_kernel(self, guards: Sequence[_Guard], work: int) -> bool:
        if self.fsm == "numpy" or any(g.poison is not None for g in guards):
            return False
        if self.fsm == "numba":
            return True
        return work >= KERNEL_MIN_WORK and kernel.available()

    def _run_kernel(
        self,
        guards: Sequence[_Guard],
        first: np.ndarray,
        inputs: Mapping[str, np.ndarray],
        n_ticks: int,
    ) -> np.ndarray:
        """The FSM over the distinct keys with the compiled kernel, shape ``(U, T)``."""
        leaves = [(ast.node_key(g.expr), g.table.shape[1] > 1) for g in guards]
        run, lists = kernel.compile_kernel(self.program, self.codes.codes, leaves)
        args: list[np.ndarray] = []
        for g in guards:
            args += [np.ascontiguousarray(g.table), np.ascontiguousarray(g.ids[first])]
        for name in lists:
            args.append(np.ascontiguousarray(self.codes.array(self.program.consts[name])))
        states = np.zeros((len(first), n_ticks), dtype=state_dtype(self.program))
        err = np.zeros(len(first), dtype=np.int64)
        run(*args, states, err)
        if err.any():
            # the interpreter raises its own error for the point that fails first
            bad = np.flatnonzero(err)
            u = int(bad[np.argmin(err[bad])])
            run_trace(self.source_program, inputs, n_ticks, self.grid.point(int(first[u])))
            raise AssertionError("the kernel saw a bad list index the interpreter did not")
        return states


def _is_bool(program: Program, e: ast.Expr) -> bool:
    """Whether ``e`` is bool-valued (rewritten nodes carry no type: judged by their form)."""
    key = ast.node_key(e)
    if key in program.types:
        return program.types[key] == "bool"
    if isinstance(e, ast.Unary):
        return e.op == "!"
    return isinstance(e, ast.Bool) or (
        isinstance(e, ast.Binary) and e.op not in ("+", "-", "*", "/", "%")
    )


def _is_list(program: Program, e: ast.Expr) -> bool:
    return isinstance(program.type_of(e), ListType) if ast.node_key(e) in program.types else False


def _unique_rows(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of a 2-D array (NaNs equal to each other) and each row's id.

    Rows are hashed to 64-bit words and grouped by hash, then checked equal to
    their group's first row, so a hash collision can only cost the exact (and
    slower) path, never a wrong answer. -0.0 and 0.0 stay distinct: ``1/x``
    tells them apart.
    """
    if flat.shape[0] == 1:
        return flat, np.zeros(1, dtype=np.int64)
    words = _row_words(flat)
    weights = np.random.default_rng(20200712).integers(
        1, 2**63, size=words.shape[1], dtype=np.uint64
    )
    hashes = (words * weights).sum(axis=1, dtype=np.uint64)
    _, first, ids = np.unique(hashes, return_index=True, return_inverse=True)
    ids = ids.reshape(-1)
    if not np.array_equal(words[first][ids], words):
        raw = np.ascontiguousarray(words).view(np.dtype((np.void, 8 * words.shape[1])))
        _, first, ids = np.unique(raw.reshape(-1), return_index=True, return_inverse=True)
        ids = ids.reshape(-1)
    return flat[first], ids


def _row_words(flat: np.ndarray) -> np.ndarray:
    """Each row's bits as 64-bit words, shape ``(n, W)``; NaNs made one pattern."""
    if flat.dtype == bool:
        raw = np.packbits(flat, axis=1)
    else:
        view = flat
        if view.dtype == np.float64:
            view = np.where(np.isnan(view), np.nan, view)
        raw = np.ascontiguousarray(view).view(np.uint8).reshape(flat.shape[0], -1)
    pad = (-raw.shape[1]) % 8
    if pad:
        raw = np.concatenate([raw, np.zeros((raw.shape[0], pad), dtype=np.uint8)], axis=1)
    return np.ascontiguousarray(raw).view(np.uint64)
