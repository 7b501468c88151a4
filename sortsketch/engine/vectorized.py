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
   (:mod:`sortsketch.engine.kernel`) steps them with scalar code instead
   (unless the kernel's source would nest deeper than Python parses or be too
   long for numba to compile in seconds: then numpy masks, even with
   ``fsm="numba"``).

Axes: ``T`` ticks; ``N`` grid points (holes in declaration order, each hole's
values in grid order, the last hole varying fastest); ``U`` distinct keys.

Modules: :mod:`~sortsketch.engine.grid` (the grid), :mod:`~sortsketch.engine.rewrite`
(equivalent cheaper programs), :mod:`~sortsketch.engine.signals` (step 1),
this module (step 2 and the engine), :mod:`~sortsketch.engine.fsm` and
:mod:`~sortsketch.engine.kernel` (step 3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sortsketch.engine import kernel
from sortsketch.engine.fsm import MaskedFsm, state_dtype
from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.rewrite import with_window_bounds
from sortsketch.engine.signals import BadIndexError, Codes, HoleReads, SignalMemo, StaticSignals
from sortsketch.errors import UsageError
from sortsketch.language import ast
from sortsketch.language.ast import children, stmt_exprs
from sortsketch.language.program import ListType, Program

__all__ = ["GridRun", "HoleGrid", "SignalMemo", "VectorizedEngine", "encode_states", "state_dtype"]

GUARD_BYTES = 1 << 27
"""The most bytes one guard's table may take before dedupe, reckoned at 1024 ticks."""

CHUNK_POINTS = 1 << 15
"""Distinct keys stepped through the numpy FSM at once."""

KERNEL_MIN_WORK = 1 << 21
"""Distinct keys x ticks from which the compiled kernel beats numpy masks (measured)."""


class _Analysis:
    """Per-node facts: does it depend on the state, and on which holes."""

    def __init__(self, program: Program, grid: HoleGrid):
        self.program = program
        self.axis = {n: i for i, n in enumerate(grid.names)}
        self._dynamic: dict[ast.NodeKey, bool] = {}
        self.holes = HoleReads(program, grid.names)
        """The grid's holes an expression reads (see :class:`HoleReads`)."""

    def dynamic(self, e: ast.Expr) -> bool:
        key = ast.node_key(e)
        if key not in self._dynamic:
            if isinstance(e, ast.Name):
                p = self.program
                r = e.id == "curState" or e.id in p.vars or (e.id in p.lets and p.lets[e.id].dynamic)
            else:
                r = any(self.dynamic(c) for c in children(e))
            self._dynamic[key] = r
        return self._dynamic[key]


@dataclass
class _Guard:
    """A state-independent sub-expression read by the FSM, tabulated per distinct trace."""

    expr: ast.Expr
    ids: np.ndarray  # (N,) per grid point: which distinct trace
    table: np.ndarray  # (n_distinct, T or 1)
    poison: np.ndarray | None = None  # (n_distinct, T or 1): reads a bad list index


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
        """The number of distinct keys ``U``."""
        return int(self.states.shape[0])

    def state_codes(self, points: np.ndarray | Sequence[int]) -> np.ndarray:
        """State codes of the given grid points, shape ``(len(points), T)``."""
        return self.states[self.inverse[np.asarray(points)]]

    def states_of(self, point: int) -> list[str]:
        """Grid point ``point``'s state after every tick."""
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


def encode_states(program: Program, states: Sequence[str]) -> np.ndarray:
    """A state trace as state codes (see :func:`state_dtype`), shape ``(T,)``."""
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
        self.codes = Codes(self.program, self.grid)
        self.analysis = _Analysis(self.program, self.grid)
        self._guards = self._find_guards()
        self._kernels: dict[tuple[tuple[ast.NodeKey, bool], ...], tuple[object, list[str]]] = {}

    def regrid(self, grid: HoleGrid) -> VectorizedEngine:
        """This engine on another grid of the same holes, each axis a subset of this one's.

        For repair past enumeration, which scores many small blocks of one big
        grid: the program is not rewritten again, and the string codes and
        compiled kernels are shared, so one :class:`SignalMemo` per input
        trace serves every engine made this way.

        Raises:
            UsageError: another set of holes, or a value this grid lacks.
        """
        if grid.names != self.grid.names or any(
            not set(v) <= set(mine) for v, mine in zip(grid.values, self.grid.values, strict=True)
        ):
            raise UsageError("regrid needs the same holes with values from this engine's grid")
        other = object.__new__(VectorizedEngine)
        other.source_program, other.program, other.fsm = self.source_program, self.program, self.fsm
        other.grid = grid
        other.codes = self.codes
        other.analysis = _Analysis(self.program, grid)
        other._guards = other._find_guards()
        other._kernels = self._kernels
        return other

    def _find_guards(self) -> list[ast.Expr]:
        """Maximal state-independent sub-expressions read by the FSM, bounded in size."""
        guards: dict[ast.NodeKey, ast.Expr] = {}
        visited_lets: set[str] = set()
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
                atom = not children(e) and not (
                    isinstance(e, ast.Name) and e.id in self.program.lets
                )
                itemsize = 1 if _is_bool(self.program, e) else 8
                if combos * 1024 * itemsize <= GUARD_BYTES or temporal or atom:
                    guards[ast.node_key(e)] = e
                    return
            if isinstance(e, ast.Name) and e.id in self.program.lets:
                if e.id not in visited_lets:  # its guards are found on the first visit
                    visited_lets.add(e.id)
                    visit(self.program.lets[e.id].expr)
                return
            if isinstance(e, ast.Index):
                visit(e.index)
                return
            for c in children(e):
                visit(c)

        for name in self.program.let_order:
            if self.program.lets[name].dynamic:
                visit(self.program.lets[name].expr)
        for e in stmt_exprs(self.program.init) + stmt_exprs(self.program.transition):
            visit(e)
        return list(guards.values())

    def run(
        self, inputs: Mapping[str, np.ndarray], n_ticks: int, memo: SignalMemo | None = None
    ) -> GridRun:
        """Evaluate every grid point on one input trace.

        ``memo``: temporal operators' results kept across runs on this same
        trace by engines sharing these codes (see :meth:`regrid`).
        """
        try:
            return self._run(inputs, n_ticks, memo)
        except BadIndexError as e:
            # the interpreter raises its own error (one wording) for a point that reads it
            if e.index is not None:
                index = e.index
            else:
                assert e.point is not None
                index = int(np.ravel_multi_index(e.point, self.grid.shape)) if e.point else 0
            run_trace(self.source_program, inputs, n_ticks, self.grid.point(index))
            raise AssertionError("the engine saw a bad list index the interpreter did not") from e

    def _run(
        self, inputs: Mapping[str, np.ndarray], n_ticks: int, memo: SignalMemo | None
    ) -> GridRun:
        """:meth:`run`, a bad list index raised as :class:`BadIndexError` (its grid point)."""
        static = StaticSignals(self.program, self.grid, self.codes, inputs, n_ticks, memo)
        n_points = self.grid.size
        # the interpreter evaluates every let and every temporal argument at every tick
        for name in self.program.let_order:
            if not self.program.lets[name].dynamic:
                static.check_always(self.program.lets[name].expr)
        for op in self.program.temporal:
            static.check_always(op.arg)
        guards = [self._tabulate(static, e) for e in self._guards]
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
            try:
                states = self._run_kernel(guards, first, inputs, n_ticks)
                return GridRun(self.program, self.grid, inverse.reshape(-1), states)
            except kernel.KernelTooLargeError:
                pass  # too deep for Python or too long for numba: numpy masks below
        states = np.empty((len(first), n_ticks), dtype=state_dtype(self.program))
        for lo in range(0, len(first), CHUNK_POINTS):
            reps = first[lo : lo + CHUNK_POINTS]
            leaves = {ast.node_key(g.expr): _rows(g.table, g.ids[reps]) for g in guards}
            poisons = {
                ast.node_key(g.expr): _rows(g.poison, g.ids[reps])
                for g in guards if g.poison is not None
            }
            fsm = MaskedFsm(self.program, self.codes, static, leaves, poisons, len(reps))
            try:
                states[lo : lo + len(reps)] = fsm.run(n_ticks)
            except BadIndexError as e:
                assert e.row is not None
                raise BadIndexError(index=int(reps[e.row])) from None
        return GridRun(self.program, self.grid, inverse.reshape(-1), states)

    def _tabulate(self, static: StaticSignals, e: ast.Expr) -> _Guard:
        """Guard ``e``'s distinct traces (with where each reads a bad index) and each point's."""
        full = self.grid.shape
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
        return _Guard(e, ids_full, table, poison_table)

    def _use_kernel(self, guards: Sequence[_Guard], work: int) -> bool:
        if self.fsm == "numpy" or any(g.poison is not None for g in guards):
            return False
        if self.fsm == "numba":
            return True
        # once numba is loaded (a long-running process that has used it), the kernel
        # beats numpy masks at any size; loading it (~0.7 s) pays only for big grids
        return (work >= KERNEL_MIN_WORK or kernel.loaded()) and kernel.available()

    def _run_kernel(
        self,
        guards: Sequence[_Guard],
        first: np.ndarray,
        inputs: Mapping[str, np.ndarray],
        n_ticks: int,
    ) -> np.ndarray:
        """The FSM over the distinct keys with the compiled kernel, shape ``(U, T)``."""
        leaves = [(ast.node_key(g.expr), g.table.shape[1] > 1) for g in guards]
        compiled = self._kernels.get(tuple(leaves))
        if compiled is None:  # generating the source costs ~1 ms: once per guard set
            compiled = self._kernels[tuple(leaves)] = kernel.compile_kernel(
                self.program, self.codes.codes, leaves
            )
        run, lists = compiled
        assert callable(run)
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
            raise BadIndexError(index=int(first[u]))
        return states


def _rows(table: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """``table[ids]``; a read-only broadcast view when the table has one row (a guard
    no hole moves: an input alone, say), which would otherwise be copied per point."""
    if len(table) == 1:
        return np.broadcast_to(table[0], (len(ids), *table.shape[1:]))
    return table[ids]


def _is_bool(program: Program, e: ast.Expr) -> bool:
    """Whether ``e`` is bool-valued (every node of a checked program has its type)."""
    return program.type_of(e) == "bool"


def _is_list(program: Program, e: ast.Expr) -> bool:
    return isinstance(program.type_of(e), ListType)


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
