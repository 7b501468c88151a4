"""Repair past enumeration: annealed Gibbs sweeps and block coordinate ascent over
exact conditionals.

When a sketch's hole grid is too large to enumerate (20 holes of 10-40 values
each is ~10^21 points), repair searches it instead. The search uses the
structure of the problem: the vectorized engine scores *every* value of one
hole (or of a block of related holes) exactly in one call, on a
:class:`~sortsketch.engine.grid.HoleGrid` whose other axes are fixed to one
value each. So each step works on an exact conditional:

1. **Annealing** (:func:`anneal`): from the best-scoring start (the current
   holes first; a saved posterior's particles, the initial holes and the
   prior's mode too), Gibbs sweeps over the holes, each hole's value drawn
   from its exact conditional at a falling temperature
   (:data:`TEMPERATURES`, in ticks of overlap: hot enough at first to cross
   the plateaus where one hole only pays off with another, cold at the end).
   Every conditional scored shows the objective of all its values, so the
   best point ever seen is kept.
2. **Ascent** (:func:`ascend`) from that point: coordinate steps (each hole
   to its best value, staying put on a tie), then *block steps* when no single
   hole improves: the holes that feed the same temporal operator or the same
   ``let`` (a threshold and its debounce window; an operator choice with the
   thresholds of its branches), their joint grid scored in one call (pairs
   of them when the whole group's grid exceeds :data:`BLOCK_MAX_POINTS`).
3. ``restarts`` more anneals from the best point, cooler (from the third
   temperature), each followed by an ascent; the best wins.

Coordinate ascent alone, from the initial holes, stalls: on the 20-hole
benchmark sketch (5 traces) it stops at 0.98 training overlap after 1320
engine runs; annealing then ascending reaches 1.000 in 930
(``benchmarks/README.md``).

Why no library: the costly part is scoring, and here it is an exact
enumeration of one block by our own engine, vectorized over the block's
values. SMC and MCMC libraries (``particles``, BlackJAX, PyMC's SMC) want a
log density evaluated point by point (one engine run per particle, losing the
block vectorization) or gradients (there are none: the grid is discrete and
the overlap piecewise constant); constraint solvers (CP-SAT, z3) would need
the free-running FSM with its debounce windows unrolled into constraints over
every tick. The sampler on top of the engine is a few lines of numpy.

The objective is the pipeline's: for ``search`` the summed overlap over the
examples, for ``bayes`` the log posterior under a factorized prior,
``sum_h log prior_h(x_h) + sum_e log overlap_e(x)``. Every score is the real
free-running overlap computed by the engine, so what is reported is what the
holes do.

What it guarantees: the result is a *local optimum* of the objective (no
single hole's value and no related block's values can be changed to score
higher), at least as good as every start; deterministic for a given seed. It
does not guarantee the global optimum; on grids small enough to enumerate,
the tests check it against exhaustive search.

Blocks are memoized (a conditional already scored costs nothing). Memory
stays bounded by the largest block (:data:`BLOCK_MAX_POINTS`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sortsketch.engine import kernel
from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.vectorized import SignalMemo, VectorizedEngine
from sortsketch.language import Program, ast
from sortsketch.language.ast import children, stmt_exprs
from sortsketch.repair import Example

Objective = Literal["search", "bayes"]

NAME = "coordinate"
"""The algorithm's name in output and ``--algorithm``."""

GUARANTEE = (
    "a local optimum: no single hole's value, and no related block's values, score higher; "
    "reached by annealed Gibbs sweeps from the best start; not guaranteed globally optimal"
)

BLOCK_MAX_POINTS = 32768
"""Largest joint grid of a block step (one engine call per trace)."""

DEFAULT_RESTARTS = 0
"""Cooler anneals after the first anneal and ascent (each costs about as much again)."""

TEMPERATURES = (9.0, 4.5, 1.8, 0.9, 0.45, 0.18)
"""The annealing schedule, in ticks of overlap on one trace (divided by the mean
trace length: 1.8 means a value 1.8 ticks worse is e times less likely)."""

MAX_SWEEPS = 50
"""Most sweeps of one ascent (each sweep that moves strictly improves the score)."""

MEMO_BYTES = 1 << 28
"""Temporal operators' results kept across blocks, over all traces (see SignalMemo)."""

SCORE_ATOL = 1e-12
"""A move must improve the score by more than this (floating-point noise is not a move)."""


@dataclass
class Scorer:
    """Scores blocks of the grid: every value of some holes, the others fixed.

    Attributes:
        program: the sketch.
        examples: the traces scored on.
        objective: ``"search"`` (summed overlap) or ``"bayes"`` (log posterior).
        log_prior: per hole, the log prior of each grid value, shape ``(k_h,)``
            (used by ``bayes`` only).
        calls: engine calls made so far (for the benchmark).
    """

    program: Program
    examples: Sequence[Example]
    objective: Objective
    log_prior: list[np.ndarray]
    grid: HoleGrid = field(init=False)
    calls: int = 0
    _memo: dict[tuple[tuple[int, ...], tuple[int, ...]], np.ndarray] = field(
        default_factory=dict, repr=False
    )

    def __post_init__(self) -> None:
        self.grid = HoleGrid.of(self.program)
        fsm: Literal["auto", "numba"] = "numba" if kernel.available() else "auto"
        # one engine family (shared codes and kernels) and one memo per trace: a block
        # recomputes only the temporal operators that read its own holes
        self._engine = VectorizedEngine(self.program, fsm=fsm)
        self._memos = [SignalMemo(MEMO_BYTES // max(1, len(self.examples))) for _ in self.examples]

    def block(self, x: Sequence[int], axes: tuple[int, ...]) -> np.ndarray:
        """Scores of every combination of the ``axes`` holes' values, the others at ``x``.

        Returns shape ``(k_a1 * k_a2 * ...,)`` in C order of ``axes`` (sorted).
        """
        fixed = tuple(-1 if i in axes else int(v) for i, v in enumerate(x))
        key = (axes, fixed)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        values = tuple(
            vals if i in axes else (vals[int(x[i])],) for i, vals in enumerate(self.grid.values)
        )
        engine = self._engine.regrid(HoleGrid(self.grid.names, values))
        per = np.stack([
            ex.score(engine.run(ex.inputs, ex.n_ticks, memo))
            for ex, memo in zip(self.examples, self._memos, strict=True)
        ])
        self.calls += len(self.examples)
        if self.objective == "search":
            scores = per.sum(axis=0)
        else:
            with np.errstate(divide="ignore"):
                scores = np.log(per).sum(axis=0)
            prior = np.zeros(())
            for i in axes:
                shape = [1] * len(axes)
                shape[axes.index(i)] = -1
                prior = prior + self.log_prior[i].reshape(shape)
            others = sum(float(self.log_prior[i][int(x[i])]) for i in range(len(x)) if i not in axes)
            block_shape = tuple(len(values[i]) for i in axes)
            scores = scores + np.broadcast_to(prior, block_shape).reshape(-1) + others
        self._memo[key] = scores
        return scores

    def score(self, x: Sequence[int]) -> float:
        """The objective at one grid point."""
        if not x:
            return float(self.block(x, ())[0])
        return float(self.block(x, (0,))[int(x[0])])

    def per_example(self, x: Sequence[int]) -> list[float]:
        """Each example's overlap at one grid point."""
        values = tuple((vals[int(x[i])],) for i, vals in enumerate(self.grid.values))
        engine = self._engine.regrid(HoleGrid(self.grid.names, values))
        self.calls += len(self.examples)
        return [
            float(ex.score(engine.run(ex.inputs, ex.n_ticks, memo))[0])
            for ex, memo in zip(self.examples, self._memos, strict=True)
        ]


def _groups(program: Program) -> list[frozenset[str]]:
    """Hole sets that act together: each temporal operator's and each ``let``'s holes;
    for each condition, assignment or ``let`` expression, the holes it reads directly
    with those of all the lets it names, and with those of each one of them (an
    operator choice with the thresholds of one branch)."""
    holes = {h.name for h in program.holes}
    groups = [op.holes for op in program.temporal] + [info.holes for info in program.lets.values()]
    roots = stmt_exprs(program.init) + stmt_exprs(program.transition)
    roots += [info.expr for info in program.lets.values()]
    for root in roots:
        direct: set[str] = set()
        lets: set[str] = set()
        stack = [root]
        while stack:
            e = stack.pop()
            if isinstance(e, ast.Name):
                if e.id in holes:
                    direct.add(e.id)
                elif e.id in program.lets:
                    lets.add(e.id)
            stack.extend(children(e))
        reached = [program.lets[n].holes for n in sorted(lets)]
        groups.append(frozenset(direct).union(*reached))
        if direct:
            groups += [frozenset(direct) | r for r in reached]
    return groups


def related_blocks(program: Program) -> list[tuple[int, ...]]:
    """Groups of holes that act together (:func:`_groups`): each group whole if its
    joint grid has at most :data:`BLOCK_MAX_POINTS` points, else its pairs that fit;
    no block inside another; sorted."""
    index = {h.name: i for i, h in enumerate(program.holes)}
    shape = [len(h.grid) for h in program.holes]
    blocks: set[tuple[int, ...]] = set()
    for group in _groups(program):
        members = tuple(sorted(index[n] for n in group if n in index))
        if len(members) < 2:
            continue
        if math.prod(shape[i] for i in members) <= BLOCK_MAX_POINTS:
            blocks.add(members)
            continue
        for pair in itertools.combinations(members, 2):
            if shape[pair[0]] * shape[pair[1]] <= BLOCK_MAX_POINTS:
                blocks.add(pair)
    kept = [b for b in blocks if not any(set(b) < set(c) for c in blocks)]
    return sorted(kept)


@dataclass
class Ascent:
    """One local optimum: its grid coordinates and objective."""

    x: tuple[int, ...]
    score: float


def _best_move(scores: np.ndarray, current: int) -> int:
    """The best index, the current one when it ties with the best."""
    best = int(np.argmax(scores))
    if scores[current] >= scores[best] - SCORE_ATOL:
        return current
    return best


def ascend(scorer: Scorer, start: Sequence[int], blocks: Sequence[tuple[int, ...]]) -> Ascent:
    """Coordinate and block steps from ``start`` until none improves (see the module doc)."""
    x = list(int(v) for v in start)
    n = len(x)
    shape = scorer.grid.shape
    for _ in range(MAX_SWEEPS):
        moved = False
        for h in range(n):
            if shape[h] < 2:
                continue
            scores = scorer.block(x, (h,))
            best = _best_move(scores, x[h])
            if best != x[h]:
                x[h], moved = best, True
        if moved:
            continue
        for block in blocks:
            scores = scorer.block(x, block)
            sizes = tuple(shape[i] for i in block)
            current = flat_index(sizes, [x[i] for i in block])
            best = _best_move(scores, current)
            if best != current:
                for i, v in zip(block, np.unravel_index(best, sizes), strict=True):
                    x[i] = int(v)
                moved = True
        if not moved:
            break
    return Ascent(tuple(x), scorer.score(x))


def anneal(
    scorer: Scorer, start: Sequence[int], rng: np.random.Generator, temperatures: Sequence[float]
) -> tuple[tuple[int, ...], float]:
    """Gibbs sweeps from ``start``, one per temperature (in the objective's units): each
    hole's value drawn from its exact conditional ``∝ exp(score / t)``. Returns the
    best point any conditional showed and its score (``start``'s on ties)."""
    x = [int(v) for v in start]
    best, best_score = tuple(x), scorer.score(x)
    shape = scorer.grid.shape
    for t in temperatures:
        for h in range(len(x)):
            if shape[h] < 2:
                continue
            scores = scorer.block(x, (h,))
            top = int(np.argmax(scores))
            if not math.isfinite(float(scores[top])):
                continue  # every value scores zero here: nothing to draw from
            if scores[top] > best_score + SCORE_ATOL:
                best_score = float(scores[top])
                best = (*x[:h], top, *x[h + 1 :])
            w = np.exp((scores - scores[top]) / t)
            x[h] = int(rng.choice(len(w), p=w / w.sum()))
    return best, best_score


def search(
    scorer: Scorer,
    starts: Sequence[Sequence[int]],
    rng: np.random.Generator,
    *,
    restarts: int = DEFAULT_RESTARTS,
) -> tuple[Ascent, list[Ascent]]:
    """Anneal from the best-scoring start (the first on ties), ascend; then ``restarts``
    cooler anneals from the best point so far, each ascended (see the module doc).

    Returns the best local optimum and every distinct optimum found, best first.
    """
    blocks = related_blocks(scorer.program)
    ticks = float(np.mean([ex.n_ticks for ex in scorer.examples])) if scorer.examples else 1.0
    temperatures = [t / max(ticks, 1.0) for t in TEMPERATURES]
    unique: list[tuple[int, ...]] = []
    for s in starts:
        t = tuple(int(v) for v in s)
        if t not in unique:
            unique.append(t)
    scores = [scorer.score(s) for s in unique]
    first = unique[int(np.argmax(scores))]  # the first of the best on ties
    found: dict[tuple[int, ...], Ascent] = {}
    best: Ascent | None = None
    for r in range(restarts + 1):
        origin = first if best is None else best.x
        point, _ = anneal(scorer, origin, rng, temperatures if r == 0 else temperatures[2:])
        a = ascend(scorer, point, blocks)
        found.setdefault(a.x, a)
        if best is None or a.score > best.score + SCORE_ATOL:
            best = a
    assert best is not None
    return best, sorted(found.values(), key=lambda a: -a.score)


def conditionals(scorer: Scorer, x: Sequence[int]) -> list[np.ndarray]:
    """Per hole, its normalized conditional at ``x``: for ``bayes`` the posterior of
    the hole's value with the others fixed at ``x``; for ``search`` the summed
    overlap normalized. This is the factorized posterior past enumeration."""
    out = []
    for h in range(len(x)):
        scores = scorer.block(x, (h,))
        if scorer.objective == "bayes":
            top = float(np.max(scores))
            w = np.exp(scores - top) if math.isfinite(top) else np.ones_like(scores)
        else:
            w = np.maximum(scores, 0.0)
        total = float(w.sum())
        out.append(w / total if total > 0 else np.full(len(w), 1.0 / len(w)))
    return out


def flat_index(shape: Sequence[int], x: Sequence[int]) -> int:
    """The grid index of coordinates ``x`` (C order), as an exact Python int."""
    index = 0
    for k, v in zip(shape, x, strict=True):
        index = index * k + int(v)
    return index
