"""Repair past enumeration: block coordinate ascent over exact conditionals, with restarts.

When a sketch's hole grid is too large to enumerate (20 holes of 10-40 values
each is ~10^21 points), repair searches it instead. The search uses the
structure of the problem: the vectorized engine scores *every* value of one
hole (or of a related pair of holes) exactly in one call, on a
:class:`~sortsketch.engine.grid.HoleGrid` whose other axes are fixed to one
value each. So each step is an exact conditional, not a sample:

1. **Coordinate steps**: for each hole in turn, score all its values with the
   others fixed, move to the best (staying put on a tie).
2. **Pair steps**, when no single hole can improve: pairs of holes that feed
   the same temporal operator or the same ``let`` (a threshold and its
   debounce window, say), whose joint grid is scored in one call. This is
   what gets the search out of the plateaus where a threshold only pays off
   with a different window.
3. **Restarts**: from the current holes, the initial ones, the prior's mode,
   given extra starts (a saved posterior's particles), random draws from the
   prior and perturbations of the best point so far (a few holes re-drawn),
   each ascended to a local optimum; the best one wins.

The objective is the pipeline's: for ``search`` the summed overlap over the
examples, for ``bayes`` the log posterior under a factorized prior,
``sum_h log prior_h(x_h) + sum_e log overlap_e(x)``. Every score is the real
free-running overlap computed by the engine, so what is reported is what the
holes do.

What it guarantees: the result is a *local optimum* of the objective (no
single hole's value and no related pair's values can be changed to score
higher), the best of the starts tried; it is deterministic for a given seed.
It does not guarantee the global optimum; on grids small enough to enumerate
the tests check it against exhaustive search.

Blocks are memoized, so a restart that reaches a known neighbourhood costs
nothing. Memory stays bounded by the largest block (:data:`PAIR_MAX_POINTS`).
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
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.language import Program
from sortsketch.repair import Example

Objective = Literal["search", "bayes"]

NAME = "coordinate"
"""The algorithm's name in output and ``--algorithm``."""

GUARANTEE = (
    "a local optimum: no single hole's value, and no related pair's values, score higher; "
    "best of several restarts; not guaranteed globally optimal"
)

PAIR_MAX_POINTS = 4096
"""Largest joint grid of a pair step (one engine call)."""

DEFAULT_RESTARTS = 8
"""Restarts after the first ascent (random draws and perturbations of the best)."""

MAX_SWEEPS = 50
"""Most sweeps of one ascent (each sweep that moves strictly improves the score)."""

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
        self._fsm: Literal["auto", "numba"] = "numba" if kernel.available() else "auto"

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
        engine = VectorizedEngine(self.program, grid=HoleGrid(self.grid.names, values), fsm=self._fsm)
        per = np.stack([engine.run(ex.inputs, ex.n_ticks).overlap(ex.target) for ex in self.examples])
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
        engine = VectorizedEngine(self.program, grid=HoleGrid(self.grid.names, values), fsm=self._fsm)
        self.calls += len(self.examples)
        return [float(engine.run(ex.inputs, ex.n_ticks).overlap(ex.target)[0]) for ex in self.examples]


def related_pairs(program: Program) -> list[tuple[int, int]]:
    """Pairs of holes that meet in one temporal operator or one ``let``, in declaration order,
    whose joint grid is at most :data:`PAIR_MAX_POINTS`."""
    index = {h.name: i for i, h in enumerate(program.holes)}
    groups = [op.holes for op in program.temporal] + [info.holes for info in program.lets.values()]
    pairs: set[tuple[int, int]] = set()
    for group in groups:
        members = sorted(index[n] for n in group if n in index)
        for a, b in itertools.combinations(members, 2):
            if len(program.holes[a].grid) * len(program.holes[b].grid) <= PAIR_MAX_POINTS:
                pairs.add((a, b))
    return sorted(pairs)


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


def ascend(scorer: Scorer, start: Sequence[int], pairs: Sequence[tuple[int, int]]) -> Ascent:
    """Coordinate and pair steps from ``start`` until none improves (see the module doc)."""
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
        for a, b in pairs:
            scores = scorer.block(x, (a, b))
            current = x[a] * shape[b] + x[b]
            best = _best_move(scores, current)
            if best != current:
                x[a], x[b] = divmod(best, shape[b])
                moved = True
        if not moved:
            break
    return Ascent(tuple(x), scorer.score(x))


def search(
    scorer: Scorer,
    starts: Sequence[Sequence[int]],
    rng: np.random.Generator,
    *,
    restarts: int = DEFAULT_RESTARTS,
    prior: Sequence[np.ndarray] | None = None,
) -> tuple[Ascent, list[Ascent]]:
    """Ascend from each start, then ``restarts`` more times, alternately from a draw of
    the prior and from the best point with a few holes re-drawn.

    Returns the best local optimum (the first start's on ties, so the current
    holes stay when nothing beats them) and every distinct optimum found.
    """
    pairs = related_pairs(scorer.program)
    shape = scorer.grid.shape
    probs = [np.asarray(p, dtype=np.float64) for p in (prior or [np.ones(k) / k for k in shape])]
    found: dict[tuple[int, ...], Ascent] = {}
    best: Ascent | None = None

    def consider(start: Sequence[int]) -> None:
        nonlocal best
        a = ascend(scorer, start, pairs)
        found.setdefault(a.x, a)
        if best is None or a.score > best.score + SCORE_ATOL:
            best = a

    seen: set[tuple[int, ...]] = set()
    for s in starts:
        t = tuple(int(v) for v in s)
        if t not in seen:
            seen.add(t)
            consider(t)
    for r in range(restarts):
        if r % 2 == 0 or best is None:
            start = [int(rng.choice(k, p=p)) for k, p in zip(shape, probs, strict=True)]
        else:
            start = list(best.x)
            k = max(1, len(shape) // 5)
            for h in rng.choice(len(shape), size=min(k, len(shape)), replace=False):
                start[int(h)] = int(rng.choice(shape[int(h)], p=probs[int(h)]))
        consider(start)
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
