"""State-independent signals over all ticks, in the broadcast layout.

A signal is an array of shape ``(s_1, ..., s_H, T)`` (``T`` may be 1 for a
value constant in time), where ``s_h`` is hole h's grid size if the signal
depends on hole h and 1 otherwise; numpy broadcasting then combines signals of
different holes. The operators here have the scalar interpreter's semantics
exactly (``&&``/``||`` on whole arrays are safe: evaluating both sides has no
effect, and bad list indices are tracked as *poison* masks so that errors are
raised only where the interpreter would evaluate them).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Collection, Hashable, Mapping

import numpy as np

from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.interpreter import window_at
from sortsketch.errors import UsageError
from sortsketch.language import ast
from sortsketch.language.ast import children, stmt_exprs, subexprs
from sortsketch.language.program import Program

__all__ = [
    "BadIndexError",
    "Codes",
    "HoleReads",
    "SignalMemo",
    "StaticSignals",
    "all_exprs",
    "binary",
    "minmax",
    "reads_list",
    "temporal_op",
    "union_mask",
    "valid_index",
]


class Codes:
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
        for node in all_exprs(program):
            if isinstance(node, ast.String):
                self.add(node.value)

    def _walk(self, v: ast.LiteralValue) -> None:
        if isinstance(v, str):
            self.add(v)
        elif isinstance(v, tuple):
            for x in v:
                self._walk(x)

    def add(self, s: str) -> int:
        """``s``'s code, given the next one if it has none yet."""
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


def all_exprs(program: Program) -> list[ast.Expr]:
    """Every expression node of the program: its lets', and its blocks' statements'."""
    roots = [info.expr for info in program.lets.values()]
    roots += stmt_exprs(program.init) + stmt_exprs(program.transition)
    return [node for root in roots for node in subexprs(root)]


class BadIndexError(Exception):
    """A grid point reads a list index the interpreter refuses.

    Raised by the vectorized paths, which know where but not the interpreter's
    whole message: the engine runs the interpreter on that point to raise it
    (:meth:`~sortsketch.engine.vectorized.VectorizedEngine.run`), so both
    engines word the error one way. ``point``: per hole axis, the index into
    the broadcast layout (0 on an axis of size 1); ``row``: the point's row
    among the FSM's distinct keys; ``index``: its index in the grid.
    """

    def __init__(
        self,
        point: tuple[int, ...] | None = None,
        row: int | None = None,
        index: int | None = None,
    ):
        super().__init__("a list index is not a whole number in range")
        self.point = point
        self.row = row
        self.index = index


class SignalMemo:
    """Temporal operators' results kept across engine runs on one input trace.

    Repair past enumeration (:mod:`sortsketch.repair.scalable`) scores one
    block of holes after another on the same traces; a temporal operator that
    reads none of the block's holes gives the same array every time, and
    computing it is most of a small run's cost. Entries are keyed by the
    operator's node and the grid values of the holes it reads (its result's
    layout depends on nothing else), so a memo is valid for **one input trace**
    and one :class:`Codes` (the engines :meth:`VectorizedEngine.regrid` makes
    share theirs; another ``Codes`` is refused). The oldest entries are dropped
    past ``max_bytes``.
    """

    def __init__(self, max_bytes: int = 1 << 28):
        self.max_bytes = max_bytes
        self.bytes = 0
        self._codes: Codes | None = None
        self._store: OrderedDict[Hashable, np.ndarray] = OrderedDict()

    def _check(self, codes: Codes) -> None:
        if self._codes is None:
            self._codes = codes
        elif self._codes is not codes:
            raise ValueError("a SignalMemo serves engines that share one Codes (see regrid)")

    def get(self, codes: Codes, key: Hashable) -> np.ndarray | None:
        """The result kept under ``key``, or None (a hit becomes the newest entry)."""
        self._check(codes)
        hit = self._store.get(key)
        if hit is not None:
            self._store.move_to_end(key)
        return hit

    def put(self, codes: Codes, key: Hashable, value: np.ndarray) -> None:
        """Keep ``value`` under ``key``, dropping the oldest entries past ``max_bytes``."""
        self._check(codes)
        if value.nbytes > self.max_bytes:
            return
        self._store[key] = value
        self.bytes += value.nbytes
        while self.bytes > self.max_bytes:
            _, old = self._store.popitem(last=False)
            self.bytes -= old.nbytes


class HoleReads:
    """The grid's holes an expression reads, directly or through lets, memoised per node.

    ``reads(e)`` is the set of names in ``names`` (a grid's holes) that ``e``
    mentions or that a ``let`` it mentions depends on. The engine sizes guard
    tables by it, and :class:`StaticSignals` keys its temporal memo by it.
    """

    def __init__(self, program: Program, names: Collection[str]):
        self.program = program
        self.names = frozenset(names)
        self._reads: dict[ast.NodeKey, frozenset[str]] = {}

    def __call__(self, e: ast.Expr) -> frozenset[str]:
        """The holes ``e`` reads."""
        key = ast.node_key(e)
        if key not in self._reads:
            if isinstance(e, ast.Name):
                if e.id in self.names:
                    r = frozenset({e.id})
                elif e.id in self.program.lets:
                    r = self.program.lets[e.id].holes
                else:
                    r = frozenset()
            else:
                r = frozenset().union(*(self(c) for c in children(e)))
            self._reads[key] = r
        return self._reads[key]


class StaticSignals:
    """Evaluates state-independent expressions over all ticks in the broadcast layout.

    ``memo`` (optional) keeps temporal operators' results across runs on the
    same input trace (see :class:`SignalMemo`).
    """

    def __init__(
        self,
        program: Program,
        grid: HoleGrid,
        codes: Codes,
        inputs: Mapping[str, np.ndarray],
        n_ticks: int,
        memo: SignalMemo | None = None,
    ):
        self.program = program
        self.grid = grid
        self.codes = codes
        self.n_ticks = n_ticks
        self.memo = memo
        self.holes_read = HoleReads(program, grid.names)
        """The holes an expression reads (see :class:`HoleReads`)."""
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
        """A literal as an array of the layout's rank, every axis of size 1."""
        return self.codes.array(v).reshape((1,) * self.rank)

    def eval(self, e: ast.Expr) -> np.ndarray:
        """``e`` over all ticks in the broadcast layout (computed once per node)."""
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
            ok = valid_index(idx, len(seq))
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
            bad = ~valid_index(self.eval(e.index), len(seq))
            r = union_mask(self.poison(e.index), bad if bad.any() else None)
        elif isinstance(e, ast.Ternary):
            c = self.eval(e.cond)
            pt, pe = self.poison(e.then), self.poison(e.orelse)
            branch = None if pt is None and pe is None else np.where(
                c, False if pt is None else pt, False if pe is None else pe
            )
            r = union_mask(self.poison(e.cond), branch)
        elif isinstance(e, ast.Binary) and e.op in ("&&", "||"):
            left = self.eval(e.left)
            pr = self.poison(e.right)
            reached = None if pr is None else (left if e.op == "&&" else ~left) & pr
            r = union_mask(self.poison(e.left), reached)
        elif isinstance(e, ast.Call) and e.func in ("average", "delay", "debounce"):
            r = None
        else:
            r = None
            for child in children(e):
                r = union_mask(r, self.poison(child))
        self.poisons[key] = r
        return r

    def check_always(self, e: ast.Expr) -> None:
        """Raise if ``e``, evaluated at every tick for every point, ever reads a bad index.

        Raises:
            BadIndexError: naming a grid point that reads one at the earliest such tick.
        """
        if not reads_list(self.program, e):
            return  # nothing to check, and evaluating it whole could be large
        self.eval(e)
        bad = self.poison(e)
        if bad is not None and bad.any():
            holes = tuple(range(bad.ndim - 1))
            tick = int(np.argmax(bad.any(axis=holes)))
            first = np.unravel_index(int(np.argmax(bad[..., tick])), bad.shape[:-1])
            raise BadIndexError(point=tuple(int(i) for i in first))

    def list_array(self, target: ast.Expr) -> np.ndarray:
        """The const list ``target`` names, as an array of its elements' codes."""
        assert isinstance(target, ast.Name) and target.id in self.program.consts
        return self.codes.array(self.program.consts[target.id])

    def temporal(self, e: ast.Call) -> np.ndarray:
        """A temporal operator over all ticks, from the memo when it holds it."""
        if self.memo is None:
            return self._temporal(e)
        axis = {n: i for i, n in enumerate(self.grid.names)}
        key = (ast.node_key(e), tuple(
            (n, self.grid.values[axis[n]]) for n in sorted(self.holes_read(e))
        ))
        hit = self.memo.get(self.codes, key)
        if hit is None:
            hit = self._temporal(e)
            self.memo.put(self.codes, key, hit)
        return hit

    def _temporal(self, e: ast.Call) -> np.ndarray:
        x = self.eval(e.args[0])
        # a constant argument still has a history: give it the time axis
        x = np.broadcast_to(x, x.shape[:-1] + (self.n_ticks,))
        duration = self.eval(e.args[1])
        ks = np.vectorize(lambda d: window_at(self.program, e, float(d)), otypes=[np.int64])(
            duration
        )
        windows = np.unique(ks)
        if len(windows) == 1:  # one window (a fixed duration): nothing to pick
            out = temporal_op(e.func, x, int(windows[0]))
            shape = np.broadcast_shapes(out.shape, ks.shape)
            return out if shape == out.shape else np.broadcast_to(out, shape).copy()
        # one result per distinct window, then each element picks its own window's
        stack = np.stack([temporal_op(e.func, x, int(k)) for k in windows])
        pick = np.asarray(np.searchsorted(windows, ks))
        if pick.ndim == x.ndim and pick.shape[-1] == 1 and all(
            p == 1 or s == 1 for p, s in zip(pick.shape[:-1], x.shape[:-1], strict=True)
        ):
            return _pick_disjoint(stack, pick)
        pick = pick[np.newaxis]
        ndim = max(stack.ndim, pick.ndim)
        stack = stack.reshape((stack.shape[0],) + (1,) * (ndim - stack.ndim) + stack.shape[1:])
        pick = pick.reshape((1,) * (ndim - pick.ndim) + pick.shape)
        return np.take_along_axis(stack, pick, axis=0)[0]


def _pick_disjoint(stack: np.ndarray, pick: np.ndarray) -> np.ndarray:
    """Each element's own window's result, when windows vary along hole axes the argument lacks.

    That is, a duration hole that the argument does not read.

    ``stack``: shape ``(W, *x_shape)``, one result per window; ``pick``: the window
    of each duration, shape ``(*d_shape, 1)``, where on every hole axis one of
    ``x_shape`` and ``d_shape`` is 1. The result, shape ``(*broadcast, T)``, is
    ``stack`` gathered once along the window axis and transposed: no element is
    repeated, so no full-size index arrays (``take_along_axis``) are built.
    """
    n = pick.ndim - 1  # hole axes
    x_shape = stack.shape[1:]
    gathered = stack[pick[..., 0]]  # (*d_shape[:-1], *x_shape)
    d_axes = [i for i in range(n) if pick.shape[i] != 1]
    order = [i if i in d_axes else n + i for i in range(n)] + [2 * n]
    order += [n + i if i in d_axes else i for i in range(n)]
    out_shape = tuple(pick.shape[i] if i in d_axes else x_shape[i] for i in range(n))
    return gathered.transpose(order).reshape((*out_shape, x_shape[-1]))


def union_mask(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    """``a | b`` where None means nowhere."""
    if a is None:
        return b
    if b is None:
        return a
    return a | b


def reads_list(program: Program, e: ast.Expr) -> bool:
    """Whether ``e`` (through its lets) indexes a list anywhere.

    Each let is looked into once (lets naming lets twice over would otherwise
    cost time exponential in their chain).
    """
    seen: set[str] = set()
    stack = [e]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Index):
            return True
        if isinstance(node, ast.Name) and node.id in program.lets and node.id not in seen:
            seen.add(node.id)
            stack.append(program.lets[node.id].expr)
        stack.extend(children(node))
    return False


def valid_index(idx: np.ndarray, n: int) -> np.ndarray:
    """Where ``idx`` is a whole number in ``0..n-1`` (NaN and infinities are not)."""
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
