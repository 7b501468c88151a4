"""The one repair pipeline: traces and feedback in, repaired holes and a posterior out.

Every command that repairs (``sortsketch repair``, the review page, the session
loop, the experiments) goes through here, so that they cannot drift apart. Each
stage has its own module; this one composes them and re-exports their names:

1. **Evidence** (:mod:`sortsketch.repair.evidence`: :func:`evidence_of`,
   :func:`load_evidence`): one trace becomes an
   :class:`~sortsketch.repair.Example`, the inputs candidates are scored on
   (feedback taps removed unless asked to keep them) and the desired state
   trace, which is either given (``--target``, a simulator's truth) or derived
   from the recorded trace by the implicit correction (paper Alg. 1) with the
   programmer's corrections on top.
2. **Repair** (:func:`repair`): the holes are scored over the grid
   (IterativeRepair, Alg. 2, or IterativeBayesRepair, Alg. 3) and the point is
   chosen by two rules (:mod:`sortsketch.repair.outcome`):

   - *no evidence, no change*: when the current holes already produce every
     desired trace (no taps, no corrections, or corrections that ask for what
     the robot did anyway) the outcome is "nothing to repair": the holes and
     the posterior stay as they were;
   - *ties keep the current holes*: when the current holes are among the
     best-scoring points they are kept; other ties go to the first point in
     grid order.
3. **Algorithm** (:mod:`sortsketch.repair.algorithm`: :func:`choose_algorithm`):
   a grid of at most ``max_grid`` points (:data:`DEFAULT_MAX_GRID`,
   ``--max-grid``) is enumerated (:mod:`sortsketch.repair.exhaustive`): the
   answer is exact. A larger one is searched by annealed Gibbs sweeps and
   block coordinate ascent over exact conditionals
   (:mod:`sortsketch.repair.coordinate`, :mod:`sortsketch.repair.scalable`): a
   local optimum, and its posterior is factorized
   (:mod:`sortsketch.repair.particles`). The outcome names the algorithm and
   what it guarantees.
4. **Files** (:func:`repair_files`; :mod:`sortsketch.repair.posterior_files`:
   :func:`holes_from_posterior`, :func:`load_prior`): a saved posterior (dense
   or factored) is the prior; the new one replaces it atomically, under a lock.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sortsketch.atomic import check_replaceable, locked
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.repair import Example, RepairError, scalable
from sortsketch.repair.algorithm import (
    ALGORITHMS,
    DEFAULT_MAX_GRID,
    Algorithm,
    check_max_grid,
    choose_algorithm,
    initial_posterior,
)
from sortsketch.repair.coordinate import KEPT_PARTICLES, repair_coordinate
from sortsketch.repair.decision import (
    DECISIONS,
    SHARPNESS_DEFAULT,
    Decision,
    check_decision,
    check_sharpness,
    default_decision,
)
from sortsketch.repair.evidence import (
    FEEDBACK_MODELS,
    Evidence,
    FeedbackModel,
    check_states,
    correct,
    correct_credit,
    evidence_of,
    feedback_of,
    load_evidence,
    refine_delays,
    session_delays,
)
from sortsketch.repair.exhaustive import ENGINE_CACHE_SIZE, engine_for, repair_exhaustive
from sortsketch.repair.outcome import (
    EXHAUSTIVE_GUARANTEE,
    METHODS,
    TIE_RTOL,
    AnyPosterior,
    Clock,
    Method,
    Outcome,
    Verdict,
)
from sortsketch.repair.posterior import (
    FEEDBACK_ERROR_DEFAULT,
    FORGET_DEFAULT,
    check_feedback_error,
    check_forget,
)
from sortsketch.repair.posterior_files import (
    decision_for,
    holes_from_posterior,
    load_any_posterior,
    load_prior,
    save_any_posterior,
    settings_for,
)
from sortsketch.repair.speech import Speech, check_speech, speaker_for

__all__ = [
    "ALGORITHMS",
    "DECISIONS",
    "DEFAULT_MAX_GRID",
    "ENGINE_CACHE_SIZE",
    "EXHAUSTIVE_GUARANTEE",
    "FEEDBACK_MODELS",
    "KEPT_PARTICLES",
    "METHODS",
    "TIE_RTOL",
    "Algorithm",
    "AnyPosterior",
    "Clock",
    "Decision",
    "Evidence",
    "FeedbackModel",
    "Method",
    "Outcome",
    "Verdict",
    "check_max_grid",
    "check_states",
    "choose_algorithm",
    "correct",
    "correct_credit",
    "decision_for",
    "engine_for",
    "evidence_of",
    "feedback_of",
    "holes_from_posterior",
    "initial_posterior",
    "load_any_posterior",
    "load_evidence",
    "load_prior",
    "refine_delays",
    "repair",
    "repair_files",
    "resolved_decision",
    "save_any_posterior",
    "session_delays",
    "settings_for",
]


def repair(
    program: Program,
    examples: Sequence[Example],
    *,
    method: Method = "bayes",
    current: Mapping[str, Value] | None = None,
    prior: AnyPosterior | np.ndarray | None = None,
    engine: VectorizedEngine | None = None,
    history: Mapping[str, Any] | None = None,
    algorithm: Algorithm = "auto",
    max_grid: int | None = None,
    seed: int = 0,
    restarts: int = scalable.DEFAULT_RESTARTS,
    forget: float = FORGET_DEFAULT,
    feedback_error: float = FEEDBACK_ERROR_DEFAULT,
    clock: Clock | None = None,
    speech: Speech = "recorded",
    decision: Decision | None = None,
    sharpness: float = SHARPNESS_DEFAULT,
) -> Outcome:
    """Repair the holes on ``examples``: search or a Bayes update from ``prior``.

    Args:
        current: the holes the robot runs now (default: the sketch's initial
            ones); they stay on ties and when there is nothing to repair, and
            may lie outside the grid (a recording's own values).
        prior: a posterior to update (bayes; default the holes' joint prior).
        engine: a compiled engine to reuse across calls (parse once, evaluate
            many); used when the grid is enumerated.
        history: an entry appended to the posterior's history (bayes).
        algorithm, max_grid: see :func:`choose_algorithm`.
        seed, restarts: the searched grid's restarts (deterministic per seed).
        forget: the forgetting factor λ in [0, 1] (bayes): before the update the
            prior is flattened towards the sketch's own prior,
            ``prior^λ · base^(1-λ)`` (:func:`~sortsketch.repair.posterior.forgotten`;
            on a searched grid, per hole factor), so old traces fade. 1 (the
            default) is the paper's Alg. 3; nothing is forgotten when there is
            nothing to repair. The new posterior records λ in its settings.
        feedback_error: the rate ε in [0, 1) at which a tap is taken to be wrong
            (bayes): the likelihood is ``(1 - ε) Overlap(θ, Ô) + ε Overlap(θ, O)``,
            ``O`` the recorded trace a wrong tap leaves standing
            (:mod:`sortsketch.repair.robust`), instead of the overlap with the
            corrected trace ``Ô``; examples with a given target are scored as
            they are. 0 (the default) is the paper's Eq. 3. Recorded like λ;
            the overlaps reported (before, after) stay the plain overlaps on
            an enumerated grid (a searched one reports the expected ones).
        clock: the clock ``seconds`` is read from (default ``time.perf_counter``),
            so a test can pass a fake one.
        speech: ``"model"`` re-runs each candidate with ``sayFinished`` from its
            own speech (:mod:`sortsketch.repair.speech`) on examples read with
            the same setting (:func:`evidence_of`); the default engine is then
            the rewritten sketch's, and the grid must be enumerable.
        decision, sharpness: which point to run (bayes;
            :mod:`sortsketch.repair.decision`): ``"map"`` (the paper's) the
            posterior's mode; ``"expected"``, of the posterior's
            most probable points, the one with the highest overlap in
            expectation over the posterior sharpened by β = ``sharpness``,
            summed over ``examples``' inputs; ``None`` (the default)
            :func:`resolved_decision`: the expected overlap for a Bayes repair
            over an enumerated grid, else the mode. The posterior is
            the same either way; an expected-overlap update records β in its
            settings, and the holes it chose are those a saved posterior names
            (:func:`holes_from_posterior`).

    Raises:
        RepairError: no examples, every grid point has zero posterior mass, or
            exhaustive asked for on a grid over the budget.
    """
    if method not in METHODS:
        raise UsageError(f"the method must be bayes or search, not {method!r}")
    if not examples:
        raise RepairError("repair needs at least one trace")
    chosen = choose_algorithm(program, algorithm, max_grid)
    forget = check_forget(forget)
    feedback_error = check_feedback_error(feedback_error)
    if decision is None:
        decision = default_decision(method, chosen == "exhaustive")
    if check_decision(decision) == "expected":
        sharpness = check_sharpness(sharpness)
        if method != "bayes":
            raise UsageError("the expected-overlap decision needs --method bayes (a posterior)")
        if chosen == "coordinate":
            raise UsageError("the expected-overlap decision needs a grid small enough to "
                             "enumerate (--max-grid)")
    clock = clock or time.perf_counter
    if check_speech(speech) == "model":
        if chosen == "coordinate":
            raise UsageError("the speech model needs a grid small enough to enumerate")
        speaker = speaker_for(program)
        if any(name not in ex.inputs for ex in examples for name in speaker.texts):
            raise UsageError("the traces were read without the speech model (speech='model')")
        engine = engine or engine_for(speaker.program)
    if chosen == "coordinate":
        return repair_coordinate(
            program, examples, method=method, current=current, prior=prior,
            history=history, seed=seed, restarts=restarts, forget=forget,
            feedback_error=feedback_error, clock=clock,
        )
    return repair_exhaustive(
        program, examples, method=method, current=current, prior=prior, engine=engine,
        history=history, forget=forget, feedback_error=feedback_error, clock=clock,
        decision=decision, sharpness=sharpness,
    )


def resolved_decision(
    program: Program,
    method: Method,
    decision: Decision | None,
    algorithm: Algorithm = "auto",
    max_grid: int | None = None,
) -> Decision:
    """The decision :func:`repair` takes for ``decision`` (``None``: the grid's default,
    :func:`~sortsketch.repair.decision.default_decision`), for showing it before or
    beside the repair."""
    if decision is not None:
        return check_decision(decision)
    return default_decision(method, choose_algorithm(program, algorithm, max_grid) == "exhaustive")


def repair_files(
    program: Program,
    evidence: Sequence[Evidence],
    *,
    method: Method = "bayes",
    current: Mapping[str, Value] | None = None,
    prior_path: str | os.PathLike[str] | None = None,
    save_path: str | os.PathLike[str] | None = None,
    engine: VectorizedEngine | None = None,
    algorithm: Algorithm = "auto",
    max_grid: int | None = None,
    forget: float | None = None,
    feedback_error: float | None = None,
    clock: Clock | None = None,
    speech: Speech = "recorded",
    decision: str | None = None,
    sharpness: float | None = None,
) -> Outcome:
    """:func:`repair` with the prior read from and the posterior saved to files.

    The current holes default to those of the newest trace that records them.
    When ``save_path`` names the prior's file, the read-update-write holds a
    lock on it, so concurrent repairs of one posterior both count. Nothing is
    written when there is nothing to repair. ``forget`` and ``feedback_error``
    (see :func:`repair`) default to those the prior's file records
    (:func:`settings_for`), and so do ``decision`` and ``sharpness``
    (:func:`decision_for`), so a posterior goes on as it was made. ``clock``: see
    :func:`repair`, as is ``speech``.
    """
    if save_path is not None and method != "bayes":
        raise UsageError("saving a posterior needs --method bayes")
    choose_algorithm(program, algorithm, max_grid)  # refuse before reading or locking
    if current is None:
        current = next((e.holes for e in reversed(evidence) if e.holes is not None), None)
    history: dict[str, Any] = {"inputs": [e.label for e in evidence], "method": method,
                               "taps": sum(e.taps for e in evidence)}
    if speech != "recorded":  # what the update's evidence was scored with, for provenance
        history["speech"] = speech
    examples = [e.example for e in evidence]

    def run(prior: AnyPosterior | None) -> Outcome:
        lam, eps = settings_for(prior, forget, feedback_error)
        rule, beta = decision_for(prior if method == "bayes" else None, decision, sharpness)
        return repair(program, examples, method=method, current=current, prior=prior,
                      engine=engine, history=history, algorithm=algorithm, max_grid=max_grid,
                      forget=lam, feedback_error=eps, clock=clock, speech=speech,
                      decision=rule, sharpness=beta)

    if save_path is None:
        return run(load_prior(program, prior_path) if prior_path is not None else None)
    check_replaceable(save_path)  # before the lock's sidecar file is made beside it
    with locked(save_path):
        prior = load_prior(program, prior_path) if prior_path is not None else None
        outcome = run(prior)
        if outcome.verdict != "nothing to repair" and outcome.posterior is not None:
            save_any_posterior(save_path, outcome.posterior)
    return outcome
