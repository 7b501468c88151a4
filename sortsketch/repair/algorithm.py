"""Which algorithm repairs a sketch, by the size of its hole grid.

A grid of at most ``max_grid`` points (:data:`DEFAULT_MAX_GRID`, ``--max-grid``)
is enumerated (:mod:`sortsketch.repair.exhaustive`): the answer is exact. A
larger one is searched (:mod:`sortsketch.repair.coordinate`): a local optimum,
with a factored posterior (:mod:`sortsketch.repair.particles`).
:func:`initial_posterior` is the matching posterior before any evidence.
"""

from __future__ import annotations

from typing import Literal

from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.language.limits import MAX_GRID_POINTS
from sortsketch.repair import RepairError, joint_prior
from sortsketch.repair.outcome import AnyPosterior
from sortsketch.repair.particles import FactorPosterior
from sortsketch.repair.posterior import Posterior

__all__ = [
    "ALGORITHMS",
    "DEFAULT_MAX_GRID",
    "Algorithm",
    "check_max_grid",
    "choose_algorithm",
    "initial_posterior",
]

Algorithm = Literal["auto", "exhaustive", "coordinate"]
ALGORITHMS: tuple[Algorithm, ...] = ("auto", "exhaustive", "coordinate")

DEFAULT_MAX_GRID = 300_000
"""Largest grid enumerated by default: one update on a few hundred ticks stays
under ~1 s on this machine (see ``benchmarks/README.md``); larger grids are
searched (:mod:`sortsketch.repair.scalable`)."""



def initial_posterior(program: Program, max_grid: int | None = None) -> AnyPosterior:
    """The posterior before any evidence: the holes' joint prior, dense when
    :func:`choose_algorithm` enumerates the grid, else factored (the holes' own
    priors, the initial holes as the one particle). Callers that keep a
    posterior across repairs (the session loop) start from this."""
    if choose_algorithm(program, "auto", max_grid) == "exhaustive":
        return Posterior.prior_of(program, joint_prior(program))
    return FactorPosterior.prior_of(program)


def _sizes(program: Program) -> str:
    return " x ".join(str(len(h.grid)) for h in program.holes)


def check_max_grid(max_grid: int) -> int:
    """``max_grid`` if it is a budget the engine can enumerate, else :class:`UsageError`."""
    if isinstance(max_grid, bool) or not isinstance(max_grid, int) or not (
        1 <= max_grid <= MAX_GRID_POINTS
    ):
        raise UsageError(
            f"--max-grid must be a whole number from 1 to {MAX_GRID_POINTS} (the most points "
            f"the engine enumerates), not {max_grid!r}"
        )
    return max_grid


def choose_algorithm(
    program: Program, algorithm: Algorithm = "auto", max_grid: int | None = None
) -> Literal["exhaustive", "coordinate"]:
    """The algorithm that repairs ``program``: exhaustive when its grid has at most
    ``max_grid`` points (default :data:`DEFAULT_MAX_GRID`), else coordinate ascent
    (:mod:`sortsketch.repair.scalable`); or the one asked for.

    Raises:
        UsageError: an unknown algorithm or a budget out of range.
        RepairError: exhaustive asked for on a grid over the budget.
    """
    if algorithm not in ALGORITHMS:
        raise UsageError(
            f"the algorithm must be {', '.join(ALGORITHMS)}, not {algorithm!r}"
        )
    budget = check_max_grid(DEFAULT_MAX_GRID if max_grid is None else max_grid)
    size = program.grid_size
    if algorithm == "exhaustive" and size > budget:
        raise RepairError(
            f"{program.name}: the hole grid has {size:.3g} points ({_sizes(program)}), more "
            f"than the exhaustive budget of {budget} (--max-grid); use --algorithm auto or "
            f"coordinate, or raise --max-grid (at most {MAX_GRID_POINTS})"
        )
    if algorithm == "auto":
        return "exhaustive" if size <= budget else "coordinate"
    return algorithm

