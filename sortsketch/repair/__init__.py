"""Repair of a sketch's holes from desired state traces (paper Alg. 2 and 3).

- :func:`search` (IterativeRepair, Alg. 2): the grid point maximizing the sum
  of overlaps over all traces so far.
- :func:`bayes_update` (IterativeBayesRepair, Alg. 3): posterior over the grid
  proportional to prior x overlap on the newest trace; the MAP point is the
  repaired holes, and the posterior is the next prior.

Ties go to the first grid point in grid order (holes in declaration order,
each hole's values in grid order, the last hole varying fastest).

These enumerate the grid. Past the pipeline's budget
(:func:`sortsketch.repair.algorithm.choose_algorithm`) the grid is searched
instead (:mod:`sortsketch.repair.scalable`) and the posterior is factored
(:mod:`sortsketch.repair.particles`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sortsketch.engine.vectorized import GridRun, HoleGrid, VectorizedEngine
from sortsketch.errors import SortsketchError
from sortsketch.language import Program
from sortsketch.language.ast import Value


class RepairError(SortsketchError):
    """Repair cannot proceed (e.g. every grid point has zero posterior mass)."""


@dataclass(frozen=True)
class Example:
    """One input trace and the state trace the user wanted on it.

    ``soft``, when given, is the desired trace as a distribution per tick,
    shape ``(n_ticks, n_states)`` (credit assignment,
    :mod:`sortsketch.repair.credit`): a point is scored by its expected overlap,
    and ``target`` is the most probable state per tick (for display).

    ``recorded``, when given, is the recorded trace the target was corrected
    from by the taps (``None`` for a target given as it is): what a wrong tap
    leaves standing (:mod:`sortsketch.repair.robust`).
    """

    inputs: dict[str, np.ndarray]
    n_ticks: int
    target: Sequence[str]
    soft: np.ndarray | None = field(default=None, compare=False)
    recorded: Sequence[str] | None = field(default=None, compare=False)

    def score(self, run: GridRun) -> np.ndarray:
        """Every grid point's overlap (or expected overlap) with this example, shape ``(N,)``."""
        if self.soft is None:
            return run.overlap(self.target)
        from sortsketch.repair.credit import expected_overlap

        return expected_overlap(run, self.soft)

    def score_trace(self, program: Program, states: Sequence[str]) -> float:
        """One state trace's overlap (or expected overlap) with this example."""
        from sortsketch.repair.corrections import overlap

        if self.soft is None:
            return overlap(states, self.target)
        from sortsketch.repair.credit import expected_overlap_of_states

        return expected_overlap_of_states(program.states, states, self.soft)


def without_feedback(program: Program, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The inputs with every feedback tap removed.

    A trace corrected from taps wants the program to make the transitions the
    taps asked for *by itself*; evaluated with the taps still in its inputs, a
    candidate that switches on time would be switched again by the tap. So
    candidates are scored on the inputs without them (as the authors'
    implementation does).
    """
    taps = {name for name, _ in program.feedback}
    return {k: (np.zeros_like(v) if k in taps else v) for k, v in inputs.items()}


def joint_prior(program: Program, grid: HoleGrid | None = None) -> np.ndarray:
    """The product of the holes' priors over the grid, shape ``(N,)``, in grid order.

    Raises:
        RepairError: the grid has more points than the engine enumerates
            (:data:`~sortsketch.language.limits.MAX_GRID_POINTS`): a posterior
            past enumeration is factored (:mod:`sortsketch.repair.particles`).
    """
    from sortsketch.language.limits import MAX_GRID_POINTS

    grid = grid or HoleGrid.of(program)
    if grid.size > MAX_GRID_POINTS:
        raise RepairError(
            f"{program.name}: a joint prior over {grid.size:.3g} grid points is not enumerated "
            f"(at most {MAX_GRID_POINTS}); past that the posterior is factored"
        )
    if grid.values != HoleGrid.of(program).values:
        sizes = grid.shape
        return np.full(int(np.prod(sizes)), 1.0 / float(np.prod(sizes)))
    prior = np.ones(1)
    for h in program.holes:
        prior = np.multiply.outer(prior, h.prior).reshape(-1)
    return prior / prior.sum()


def overlaps(engine: VectorizedEngine, examples: Sequence[Example]) -> np.ndarray:
    """Overlap of every grid point on every example, shape ``(len(examples), N)``."""
    rows = [ex.score(engine.run(ex.inputs, ex.n_ticks)) for ex in examples]
    return np.stack(rows) if rows else np.zeros((0, engine.grid.size))


@dataclass(frozen=True)
class Repaired:
    """The repaired holes, the grid point they are, and per-example overlaps there."""

    holes: dict[str, Value]
    index: int
    overlap: list[float]
    scores: np.ndarray  # (N,): summed overlap (search) or posterior (bayes)


def search(engine: VectorizedEngine, examples: Sequence[Example]) -> Repaired:
    """IterativeRepair: maximize the summed overlap over all examples."""
    if not examples:
        raise RepairError("repair needs at least one trace")
    per = overlaps(engine, examples)
    total = per.sum(axis=0)
    best = int(np.argmax(total))
    return Repaired(engine.grid.point(best), best, per[:, best].tolist(), total)


def bayes_update(prior: np.ndarray, likelihood: np.ndarray) -> np.ndarray:
    """Posterior ∝ prior x likelihood, normalized; :class:`RepairError` if it has no mass."""
    if prior.shape != likelihood.shape:
        raise RepairError(
            f"the prior has {prior.shape[0]} grid points but the grid has {likelihood.shape[0]}"
        )
    post = prior * likelihood
    total = float(post.sum())
    if not total > 0:
        raise RepairError(
            "every grid point has zero posterior mass (no hole setting reproduces any tick of "
            "the desired trace where the prior allows it); the prior is kept unchanged"
        )
    return post / total


def bayes(
    engine: VectorizedEngine, examples: Sequence[Example], prior: np.ndarray
) -> tuple[Repaired, np.ndarray]:
    """IterativeBayesRepair over the examples in order; returns the MAP and the posterior."""
    if not examples:
        raise RepairError("repair needs at least one trace")
    per = overlaps(engine, examples)
    post = prior
    for row in per:
        post = bayes_update(post, row)
    best = int(np.argmax(post))
    return Repaired(engine.grid.point(best), best, per[:, best].tolist(), post), post
