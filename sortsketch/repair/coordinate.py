"""Repair past the exhaustive budget: the grid searched, the posterior factored.

The objective (summed overlap for search, log prior plus log likelihood for
Bayes) is climbed by annealed Gibbs sweeps and block coordinate ascent over
exact conditionals (:mod:`sortsketch.repair.scalable`) from the current holes,
the prior's particles, the initial holes and the prior's mode: a local optimum.
The posterior is factored (:mod:`sortsketch.repair.particles`): each hole's
conditional at the chosen point, and the distinct optima found as particles.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sortsketch.engine.grid import HoleGrid
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.repair import Example, RepairError, scalable
from sortsketch.repair.outcome import (
    TIE_RTOL,
    AnyPosterior,
    Clock,
    Method,
    Outcome,
    Verdict,
    posterior_settings,
    trace_overlaps,
)
from sortsketch.repair.particles import FactorPosterior
from sortsketch.repair.posterior import FEEDBACK_ERROR_DEFAULT, FORGET_DEFAULT, Posterior, forgotten
from sortsketch.repair.robust import with_feedback_error

__all__ = ["KEPT_PARTICLES", "repair_coordinate"]

KEPT_PARTICLES = 64
"""Most particles (distinct local optima) a factored posterior keeps."""


def repair_coordinate(
    program: Program,
    examples: Sequence[Example],
    *,
    method: Method,
    current: Mapping[str, Value] | None,
    prior: AnyPosterior | np.ndarray | None,
    history: Mapping[str, Any] | None,
    seed: int,
    restarts: int,
    forget: float = FORGET_DEFAULT,
    feedback_error: float = FEEDBACK_ERROR_DEFAULT,
    clock: Clock,
) -> Outcome:
    """:func:`~sortsketch.repair.pipeline.repair` past the exhaustive budget (arguments
    checked there); ``seconds`` is the search's time as ``clock`` reads it."""
    old = program.bind_recorded(current) if current is not None else program.initial_holes()
    started = clock()
    shape = tuple(len(h.grid) for h in program.holes)
    prior_factors, particles, prior_history = _prior_factors(program, prior)
    prior_factors, examples, scorer = _objective(
        program, examples, method, prior_factors, forget, feedback_error
    )
    current_x = _coords(program, old)
    prior_post: FactorPosterior | None = None
    if method == "bayes":
        prior_post = _factored_prior(program, prior, prior_factors, old, prior_history)
    if current_x is not None:
        before = scorer.per_example(current_x)
    else:
        before = trace_overlaps(program, examples, old)
    if all(b == 1.0 for b in before):
        return Outcome(
            method, "nothing to repair", old, dict(old),
            scalable.flat_index(shape, current_x) if current_x is not None else None,
            before, before, None, prior_post, program.grid_size, clock() - started,
            algorithm=scalable.NAME, guarantee=scalable.GUARANTEE, evaluations=scorer.calls,
        )
    best, optima = _searched(program, scorer, method, old, particles, prior_factors, seed,
                             restarts)
    kept = current_x is not None and _ties(scorer.score(current_x), best.score, method)
    x = current_x if kept and current_x is not None else best.x
    verdict: Verdict = "kept" if kept else "repaired"
    holes = dict(old) if kept else {
        h.name: h.grid[i] for h, i in zip(program.holes, x, strict=True)
    }
    after = before if kept else scorer.per_example(x)
    factors = scalable.conditionals(scorer, x)
    posterior: FactorPosterior | None = None
    if method == "bayes":
        settings = posterior_settings(forget, feedback_error)
        entry = {**dict(history or {}), **settings, "algorithm": scalable.NAME,
                 "holes": {k: json_value(v) for k, v in holes.items()}}
        posterior = _factored_posterior(
            program, scorer, x, optima, factors, [*prior_history, entry], settings
        )
    changed = [n for n in holes if holes[n] != old[n]]
    return Outcome(
        method, verdict, old, holes, scalable.flat_index(shape, x), before, after, None,
        posterior, program.grid_size, clock() - started, changed,
        algorithm=scalable.NAME, guarantee=scalable.GUARANTEE, factors=factors,
        evaluations=scorer.calls,
    )


def _prior_factors(
    program: Program, prior: AnyPosterior | np.ndarray | None
) -> tuple[list[np.ndarray], list[tuple[int, ...]], list[dict[str, Any]]]:
    """``(factors, particles, history)`` of the prior: a factored posterior's own, a dense
    one's marginals, or the holes' own priors; each factor shape ``(k_h,)``.

    Raises:
        RepairError: a dense prior array (too large to give on such a grid), or a prior
            over another hole grid.
    """
    factors: list[np.ndarray]
    particles: list[tuple[int, ...]] = []
    history: list[dict[str, Any]] = []
    if isinstance(prior, FactorPosterior):
        factors = [np.asarray(f, dtype=np.float64) for f in prior.factors]
        particles = [tuple(int(v) for v in row) for row in prior.particles]
        history = list(prior.history)
    elif isinstance(prior, Posterior):
        factors = [prior.marginal(n) for n in prior.grid.names]
        history = list(prior.history)
    elif prior is not None:
        raise RepairError(
            f"{program.name}: a dense prior array cannot be given for a grid of "
            f"{program.grid_size:.3g} points; give a posterior"
        )
    else:
        factors = [np.asarray(h.prior, dtype=np.float64) for h in program.holes]
    if [len(f) for f in factors] != [len(h.grid) for h in program.holes]:
        raise RepairError("the prior's hole grid differs from the sketch's")
    return factors, particles, history


def _objective(
    program: Program,
    examples: Sequence[Example],
    method: Method,
    prior_factors: list[np.ndarray],
    forget: float,
    feedback_error: float,
) -> tuple[list[np.ndarray], list[Example], scalable.Scorer]:
    """What the search climbs: ``(factors, examples, scorer)``, the prior's factors
    forgotten towards the holes' own priors when λ < 1 (bayes), the examples under the
    feedback-error likelihood when ε > 0 (bayes), and the scorer over both."""
    if method == "bayes" and forget != FORGET_DEFAULT:
        prior_factors = [
            forgotten(f, np.asarray(h.prior, dtype=np.float64), forget)
            for f, h in zip(prior_factors, program.holes, strict=True)
        ]
    with np.errstate(divide="ignore"):
        log_prior = [np.log(f) for f in prior_factors]
    scored = list(examples)
    if method == "bayes" and feedback_error != FEEDBACK_ERROR_DEFAULT:
        # the objective is the robust likelihood; the overlaps shown are its expected ones
        scored = [with_feedback_error(program.states, ex, feedback_error) for ex in scored]
    return prior_factors, scored, scalable.Scorer(program, scored, method, log_prior)


def _factored_prior(
    program: Program,
    prior: AnyPosterior | np.ndarray | None,
    factors: Sequence[np.ndarray],
    old: Mapping[str, Value],
    history: list[dict[str, Any]],
) -> FactorPosterior:
    """The prior as a factored posterior: as given, or ``factors`` with the grid point
    nearest the current holes as its one particle."""
    if isinstance(prior, FactorPosterior):
        return prior
    return FactorPosterior(
        program.name, program.content_hash, HoleGrid.of(program), list(factors),
        np.array([_snapped(program, old)], dtype=np.int64), np.ones(1), history,
    )


def _searched(
    program: Program,
    scorer: scalable.Scorer,
    method: Method,
    old: Mapping[str, Value],
    particles: Sequence[tuple[int, ...]],
    prior_factors: Sequence[np.ndarray],
    seed: int,
    restarts: int,
) -> tuple[scalable.Ascent, list[scalable.Ascent]]:
    """The search's best optimum and every distinct one, from the current holes, the
    prior's particles, the initial holes and the prior's mode (deterministic per seed).

    Raises:
        RepairError: (bayes) no point reached has a finite score.
    """
    mode = tuple(int(np.argmax(f)) for f in prior_factors)
    starts = [_snapped(program, old), *particles, _snapped(program, program.initial_holes()), mode]
    rng = np.random.default_rng(seed)
    best, optima = scalable.search(scorer, starts, rng, restarts=restarts)
    if method == "bayes" and not np.isfinite(best.score):
        raise RepairError(
            "no hole setting the search reached reproduces any tick of the desired trace "
            "where the prior allows it; the prior is kept unchanged"
        )
    return best, optima


def _ties(here: float, best: float, method: Method) -> bool:
    """Whether the current point's score ``here`` ties with the ``best`` one: relative to
    a summed overlap (search), absolute on a log scale of at least 1 (bayes)."""
    if method == "search":
        return here >= best * (1 - TIE_RTOL)
    return here >= best - max(1.0, abs(best)) * TIE_RTOL


def _factored_posterior(
    program: Program,
    scorer: scalable.Scorer,
    x: tuple[int, ...],
    optima: Sequence[scalable.Ascent],
    factors: list[np.ndarray],
    history: list[dict[str, Any]],
    settings: dict[str, float],
) -> FactorPosterior:
    """The new factored posterior: ``factors`` (each hole's conditional at ``x``), the
    chosen point and the other optima (at most :data:`KEPT_PARTICLES`) as particles
    weighted by their posterior score."""
    points = [x, *(a.x for a in optima if a.x != x)][:KEPT_PARTICLES]
    scores = np.array([scorer.score(p) for p in points])
    w = np.exp(scores - scores.max())
    return FactorPosterior(
        program.name, program.content_hash, HoleGrid.of(program), factors,
        np.array(points, dtype=np.int64).reshape(len(points), len(program.holes)), w / w.sum(),
        history, settings,
    )


def _coords(program: Program, holes: Mapping[str, Value]) -> tuple[int, ...] | None:
    """Grid coordinates of an assignment, or ``None`` if a value is off the grid."""
    out = []
    for h in program.holes:
        try:
            out.append(h.grid.index(holes[h.name]))
        except ValueError:
            return None
    return tuple(out)


def _snapped(program: Program, holes: Mapping[str, Value]) -> tuple[int, ...]:
    """The grid point nearest an assignment: each off-grid number to its nearest grid
    value, any other off-grid value to the hole's initial one."""
    out = []
    for h in program.holes:
        v = holes[h.name]
        if v in h.grid:
            out.append(h.grid.index(v))
        elif h.type == "number" and isinstance(v, int | float) and not isinstance(v, bool):
            out.append(int(np.argmin([abs(float(g) - float(v)) for g in h.grid])))
        else:
            out.append(h.grid.index(h.init) if h.init in h.grid else 0)
    return tuple(out)
