"""Repair on an enumerated grid: every point scored, the answer exact.

IterativeRepair (paper Alg. 2, ``method="search"``) sums each point's overlap
over the examples; IterativeBayesRepair (Alg. 3, ``method="bayes"``) multiplies
the prior by each example's likelihood (:func:`~sortsketch.repair.bayes_update`),
optionally after forgetting (λ) and with the feedback-error likelihood (ε,
:mod:`sortsketch.repair.robust`). One compiled engine per sketch and grid is
kept across calls (:func:`engine_for`): parse once, evaluate many.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.vectorized import GridRun, VectorizedEngine
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.repair import Example, RepairError, bayes_update, joint_prior
from sortsketch.repair.decision import (
    DECISION_DEFAULT,
    SHARPNESS_DEFAULT,
    Decision,
    choice_scores,
)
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

__all__ = ["ENGINE_CACHE_SIZE", "engine_for", "repair_exhaustive"]

_ENGINES: OrderedDict[tuple[str, str, HoleGrid], VectorizedEngine] = OrderedDict()
_ENGINES_LOCK = threading.Lock()
ENGINE_CACHE_SIZE = 8
"""Compiled engines kept for callers that pass none (the review page): parse once,
evaluate many, across requests too."""


def engine_for(program: Program) -> VectorizedEngine:
    """A compiled engine for ``program``'s grid, reused across calls (the rewrite and
    the kernel's generated source cost ~3 ms a repair otherwise)."""
    key = (program.content_hash, program.filename, HoleGrid.of(program))
    with _ENGINES_LOCK:
        engine = _ENGINES.get(key)
        if engine is not None:
            _ENGINES.move_to_end(key)
            return engine
    engine = VectorizedEngine(program)
    with _ENGINES_LOCK:
        _ENGINES[key] = engine
        while len(_ENGINES) > ENGINE_CACHE_SIZE:
            _ENGINES.popitem(last=False)
    return engine


def repair_exhaustive(
    program: Program,
    examples: Sequence[Example],
    *,
    method: Method,
    current: Mapping[str, Value] | None,
    prior: AnyPosterior | np.ndarray | None,
    engine: VectorizedEngine | None,
    history: Mapping[str, Any] | None,
    forget: float,
    feedback_error: float,
    clock: Clock,
    decision: Decision = DECISION_DEFAULT,
    sharpness: float = SHARPNESS_DEFAULT,
) -> Outcome:
    """:func:`~sortsketch.repair.pipeline.repair` on an enumerated grid (arguments
    checked there); ``seconds`` is the scoring's time as ``clock`` reads it."""
    old = program.bind_recorded(current) if current is not None else program.initial_holes()
    engine = engine or engine_for(program)
    grid = engine.grid
    current_index = grid.index_of(old)
    started = clock()
    prior_post = _dense_prior(program, prior, method, grid.size)
    runs = [engine.run(ex.inputs, ex.n_ticks) for ex in examples]
    per, like = _overlaps_and_likelihoods(program, runs, examples, feedback_error)
    if current_index is not None:
        before = per[:, current_index].tolist()
    else:
        before = trace_overlaps(engine.source_program, examples, old)
    if all(b == 1.0 for b in before):
        return Outcome(
            method, "nothing to repair", old, dict(old), current_index, before, before,
            None, prior_post if method == "bayes" else None, grid.size, clock() - started,
        )
    posterior: Posterior | None = None
    if method == "search":
        scores = per.sum(axis=0)
    else:
        assert prior_post is not None
        scores, posterior = _bayes_posterior(
            program, grid, prior_post, like, forget, feedback_error, history,
            sharpness if decision == "expected" else None,
        )
    utility = scores
    if decision == "expected" and posterior is not None:
        utility = choice_scores(runs, scores, joint_prior(program), sharpness)
    index, verdict = _chosen(utility, current_index)
    holes = dict(old) if verdict == "kept" else grid.point(index)
    if posterior is not None:
        posterior.history[-1]["holes"] = {k: json_value(v) for k, v in holes.items()}
    seconds = clock() - started
    changed = [n for n in holes if holes[n] != old[n]]
    return Outcome(
        method, verdict, old, holes, index, before, per[:, index].tolist(), scores, posterior,
        grid.size, seconds, changed,
    )


def _dense_prior(
    program: Program, prior: AnyPosterior | np.ndarray | None, method: Method, size: int
) -> Posterior | None:
    """The prior as a dense posterior over the grid: a dense one as given, else (bayes)
    the given factored posterior's, array's or the holes' joint prior, keeping a
    factored posterior's history; ``None`` for search without one."""
    if isinstance(prior, Posterior):
        return prior
    if method != "bayes":
        return None
    dense = Posterior.prior_of(program, _prior_probs(program, prior, size))
    if isinstance(prior, FactorPosterior):
        dense.history = list(prior.history)
    return dense


def _prior_probs(
    program: Program, prior: AnyPosterior | np.ndarray | None, size: int
) -> np.ndarray:
    """The prior's mass per grid point, shape ``(N,)``, checked to fit the grid."""
    if isinstance(prior, FactorPosterior):
        probs = prior.dense()
    elif isinstance(prior, Posterior):
        probs = prior.probs
    else:
        probs = joint_prior(program) if prior is None else prior
    probs = np.asarray(probs, dtype=np.float64)
    if probs.shape != (size,):
        raise RepairError(f"the prior has {probs.size} grid points but the grid has {size}")
    return probs


def _overlaps_and_likelihoods(
    program: Program, runs: Sequence[GridRun], examples: Sequence[Example], feedback_error: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each example's overlap at every grid point and its likelihood under the
    feedback-error rate ε (:mod:`sortsketch.repair.robust`), both shape
    ``(n_examples, N)``, from the example's engine run (the same array when ε = 0)."""
    per = np.stack([ex.score(run) for ex, run in zip(examples, runs, strict=True)])
    if feedback_error == FEEDBACK_ERROR_DEFAULT:
        return per, per
    likes = [with_feedback_error(program.states, ex, feedback_error).score(run)
             for ex, run in zip(examples, runs, strict=True)]
    return per, np.stack(likes)


def _bayes_posterior(
    program: Program,
    grid: HoleGrid,
    prior: Posterior,
    likelihoods: np.ndarray,
    forget: float,
    feedback_error: float,
    history: Mapping[str, Any] | None,
    sharpness: float | None = None,
) -> tuple[np.ndarray, Posterior]:
    """Alg. 3 over the grid: ``prior`` (forgotten towards the sketch's prior when λ < 1)
    times each row of ``likelihoods`` (shape ``(n_examples, N)``); the scores, shape
    ``(N,)``, and the posterior with a new history entry recording the settings
    (``sharpness``: the expected-overlap decision's β, ``None`` for the MAP)."""
    scores = _prior_probs(program, prior, grid.size)
    if forget != FORGET_DEFAULT:
        scores = forgotten(scores, joint_prior(program), forget)
    settings = posterior_settings(forget, feedback_error, sharpness)
    for row in likelihoods:
        scores = bayes_update(scores, row)
    posterior = Posterior(
        program.name, program.content_hash, grid, scores,
        [*prior.history, {**dict(history or {}), **settings}], settings,
    )
    return scores, posterior


def _chosen(scores: np.ndarray, current_index: int | None) -> tuple[int, Verdict]:
    """The grid point to run (``scores`` shape ``(N,)``): the current one when it ties
    with the best (``"kept"``), else the first best in grid order (``"repaired"``)."""
    best = int(np.argmax(scores))
    top = float(scores[best])
    if current_index is not None and float(scores[current_index]) >= top * (1 - TIE_RTOL):
        return current_index, "kept"
    return best, "repaired"
