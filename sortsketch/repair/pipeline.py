"""The one repair pipeline: traces and feedback in, repaired holes and a posterior out.

Every command that repairs (``sortsketch repair``, the review page, the session
loop, the experiments) goes through here, so that they cannot drift apart:

1. **Evidence** (:func:`evidence_of`, :func:`load_evidence`): one trace becomes
   an :class:`~sortsketch.repair.Example`, the inputs candidates are scored on
   (feedback taps removed unless asked to keep them) and the desired state
   trace, which is either given (``--target``, a simulator's truth) or derived
   from the recorded trace by the implicit correction (paper Alg. 1) with the
   programmer's corrections on top.
2. **Repair** (:func:`repair`): the holes are scored over the grid
   (IterativeRepair, Alg. 2, or IterativeBayesRepair, Alg. 3) and the point is
   chosen by two rules:

   - *no evidence, no change*: when the current holes already produce every
     desired trace (no taps, no corrections, or corrections that ask for what
     the robot did anyway) the outcome is "nothing to repair": the holes and
     the posterior stay as they were;
   - *ties keep the current holes*: when the current holes are among the
     best-scoring points they are kept; other ties go to the first point in
     grid order.
3. **Algorithm** (:func:`choose_algorithm`): a grid of at most ``max_grid``
   points (:data:`DEFAULT_MAX_GRID`, ``--max-grid``) is enumerated: the
   answer is exact. A larger one is searched by annealed Gibbs sweeps and
   block coordinate ascent over exact conditionals
   (:mod:`sortsketch.repair.scalable`): a local optimum, and its posterior is
   factorized (:mod:`sortsketch.repair.particles`). The outcome names the
   algorithm and what it guarantees.
4. **Files** (:func:`repair_files`, :func:`holes_from_posterior`): a saved
   posterior (dense or factored) is the prior; the new one replaces it
   atomically, under a lock.
"""

from __future__ import annotations

import os
import threading
import time
from collections import OrderedDict
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sortsketch.atomic import check_replaceable, locked
from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.language.limits import MAX_GRID_POINTS
from sortsketch.limits import MAX_FILE_BYTES, read_input_bytes
from sortsketch.repair import (
    Example,
    RepairError,
    bayes_update,
    joint_prior,
    overlaps,
    scalable,
    without_feedback,
)
from sortsketch.repair.corrections import (
    DEFAULT_WINDOW_MS,
    Correction,
    FeedbackKind,
    apply_corrections,
    implicit_correction,
    load_corrections,
    window_ticks,
)
from sortsketch.repair.credit import DelayPrior, credit_correction, observed_delays
from sortsketch.repair.particles import (
    FactorPosterior,
    is_factored,
    load_factored,
    save_factored,
)
from sortsketch.repair.posterior import (
    FEEDBACK_ERROR_DEFAULT,
    FORGET_DEFAULT,
    Posterior,
    check_feedback_error,
    check_forget,
    forgotten,
    load_posterior,
    save_posterior,
)
from sortsketch.repair.robust import with_feedback_error

Method = Literal["bayes", "search"]
METHODS: tuple[Method, ...] = ("bayes", "search")

TIE_RTOL = 1e-9
"""Scores within this relative distance of the best count as tied with it."""

Verdict = Literal["repaired", "kept", "nothing to repair"]

Algorithm = Literal["auto", "exhaustive", "coordinate"]
ALGORITHMS: tuple[Algorithm, ...] = ("auto", "exhaustive", "coordinate")

DEFAULT_MAX_GRID = 300_000
"""Largest grid enumerated by default: one update on a few hundred ticks stays
under ~1 s on this machine (see ``benchmarks/README.md``); larger grids are
searched (:mod:`sortsketch.repair.scalable`)."""

EXHAUSTIVE_GUARANTEE = "exact: every grid point scored"

KEPT_PARTICLES = 64
"""Most particles (distinct local optima) a factored posterior keeps."""

AnyPosterior = Posterior | FactorPosterior


@dataclass(frozen=True)
class Evidence:
    """One trace ready for repair.

    Attributes:
        label: where it came from (a path or a recording's name), for messages.
        example: the scoring inputs and the desired state trace.
        recorded: the trace that was corrected: the recorded states, or the
            sketch's own trace under ``holes`` when the file records none.
        holes: the holes the trace was recorded with (a recording header's),
            or ``None`` when the file does not say.
        taps: feedback taps in the trace.
        feedback: ``(kind, fired)`` per feedback input, ``fired`` of shape
            ``(n_ticks,)``: what credit assignment reads the delays from
            (:func:`~sortsketch.repair.credit.observed_delays`).
        delays: with credit assignment, the delay distribution the taps were
            read with (:func:`session_delays`), shape ``(D + 1,)``.
    """

    label: str
    example: Example
    recorded: list[str]
    holes: dict[str, Value] | None = None
    taps: int = 0
    feedback: list[tuple[FeedbackKind, np.ndarray]] = field(default_factory=list, compare=False)
    delays: np.ndarray | None = field(default=None, compare=False)


FeedbackModel = Literal["window", "credit"]
FEEDBACK_MODELS: tuple[FeedbackModel, ...] = ("window", "credit")
"""How taps become a desired trace: Alg. 1's fixed window, or credit assignment over the
person's delay (:mod:`sortsketch.repair.credit`)."""


def correct(
    program: Program,
    states: Sequence[str],
    inputs: Mapping[str, np.ndarray],
    window_ms: float = DEFAULT_WINDOW_MS,
    corrections: Sequence[Correction] = (),
) -> tuple[list[str], list[str]]:
    """``(implicit, corrected)``: the trace the feedback taps ask for (Alg. 1), and that
    trace with the programmer's corrections applied on top (later corrections win)."""
    feedback = feedback_of(program, inputs)
    implicit = implicit_correction(states, feedback, window_ticks(window_ms, program.tick_ms))
    if not corrections:
        return implicit, list(implicit)
    return implicit, apply_corrections(implicit, corrections, program.tick_ms, program.states)


def feedback_of(
    program: Program, inputs: Mapping[str, np.ndarray]
) -> list[tuple[FeedbackKind, np.ndarray]]:
    """``(kind, fired)`` per feedback input of ``program``, in declaration order."""
    return [(kind, np.asarray(inputs[name], dtype=bool)) for name, kind in program.feedback]


def correct_credit(
    program: Program,
    states: Sequence[str],
    inputs: Mapping[str, np.ndarray],
    delays: np.ndarray,
    corrections: Sequence[Correction] = (),
) -> np.ndarray:
    """The soft desired trace, shape ``(T, S)``: the taps read by credit assignment
    (:func:`~sortsketch.repair.credit.credit_correction`) with the delay distribution
    ``delays`` (shape ``(D + 1,)``), the programmer's corrections on top as certain
    states."""
    soft = credit_correction(program.states, states, feedback_of(program, inputs), delays)
    if corrections:
        fixed = apply_corrections(states, corrections, program.tick_ms, program.states)
        marked = apply_corrections(
            ["" for _ in states], corrections, program.tick_ms, None
        )
        for t, state in enumerate(fixed):
            if marked[t]:
                soft[t] = 0.0
                soft[t, program.states.index(state)] = 1.0
    return soft


def check_states(program: Program, states: Sequence[str], label: str, what: str) -> None:
    """Raise :class:`SortsketchError` if ``states`` names a state the sketch lacks
    (``what``: "recorded state", "target state")."""
    unknown = sorted(set(states) - set(program.states))
    if unknown:
        raise SortsketchError(
            f"{label}: {what} \"{unknown[0]}\" is not a state of {program.name} "
            f"(states: {', '.join(program.states)})"
        )


def evidence_of(
    program: Program,
    inputs: Mapping[str, np.ndarray],
    n_ticks: int,
    *,
    label: str,
    states: Sequence[str] | None = None,
    holes: Mapping[str, Value] | None = None,
    target: Sequence[str] | None = None,
    window_ms: float = DEFAULT_WINDOW_MS,
    corrections: Sequence[Correction] = (),
    keep_feedback: bool = False,
    feedback_model: FeedbackModel = "window",
    delays: DelayPrior | None = None,
) -> Evidence:
    """One trace's evidence.

    Args:
        inputs: per-tick inputs, shape ``(n_ticks,)`` each, taps included.
        states: the recorded state trace; ``None`` to run the sketch under
            ``holes`` (or its initial holes) to get it.
        holes: the holes the trace was recorded with, if known.
        target: the desired trace; ``None`` for the implicit correction of
            ``states`` plus ``corrections``. A given target is scored on the
            inputs as they are (taps included, as the target came from elsewhere).
        keep_feedback: score implicit-correction candidates with the taps left
            in (see :func:`~sortsketch.repair.without_feedback` for why not).
        feedback_model: ``"window"`` (Alg. 1 with ``window_ms``) or
            ``"credit"`` (a soft desired trace marginalising each Next tap's
            delay over ``delays``, default the broad prior; ``window_ms`` unused;
            see :mod:`sortsketch.repair.credit`).
        delays: the delay prior for ``"credit"``.
    """
    if feedback_model not in FEEDBACK_MODELS:
        raise UsageError(f"the feedback model must be window or credit, not {feedback_model!r}")
    if n_ticks < 1:
        raise SortsketchError(f"{label}: the trace has no ticks; there is nothing to repair on")
    bound = dict(holes) if holes is not None else None
    if states is None:
        holes_run = bound or program.initial_holes()
        recorded = run_trace(program.admitting(holes_run), dict(inputs), n_ticks, holes_run).states
    else:
        check_states(program, states, label, "recorded state")
        recorded = list(states)
    if len(recorded) != n_ticks:
        raise SortsketchError(
            f"{label}: {len(recorded)} recorded states for {n_ticks} ticks of inputs"
        )
    taps = sum(int(np.count_nonzero(inputs[name])) for name, _ in program.feedback)
    if target is not None:
        check_states(program, target, label, "target state")
        if len(target) != n_ticks:
            raise SortsketchError(f"{label}: the target has {len(target)} ticks, the trace {n_ticks}")
        example = Example(dict(inputs), n_ticks, list(target))
    elif feedback_model == "credit":
        scored = dict(inputs) if keep_feedback else without_feedback(program, dict(inputs))
        probs = session_delays(program, delays)
        soft = correct_credit(program, recorded, inputs, probs, corrections)
        likely = [program.states[k] for k in np.argmax(soft, axis=1).tolist()]
        example = Example(scored, n_ticks, likely, soft, recorded)
        return Evidence(label, example, recorded, bound, taps, feedback_of(program, inputs),
                        probs)
    else:
        _, corrected = correct(program, recorded, inputs, window_ms, corrections)
        scored = dict(inputs) if keep_feedback else without_feedback(program, dict(inputs))
        example = Example(scored, n_ticks, corrected, recorded=recorded)
    return Evidence(label, example, recorded, bound, taps, feedback_of(program, inputs))


def session_delays(program: Program, delays: DelayPrior | None = None) -> np.ndarray:
    """The delay distribution a trace's taps are read with, shape ``(D + 1,)``: ``delays``'
    predictive, or the broad prior's.

    Raises:
        UsageError: the prior counts ticks of another length than the sketch's.
    """
    prior = delays or DelayPrior.broad(program.tick_ms)
    if prior.tick_ms != program.tick_ms:
        raise UsageError(
            f"the delay prior counts ticks of {prior.tick_ms:g} ms, {program.name} ticks "
            f"every {program.tick_ms:g} ms"
        )
    return prior.probs


def refine_delays(
    program: Program,
    evidence: Sequence[Evidence],
    holes: Mapping[str, Value],
    delays: DelayPrior | None = None,
) -> DelayPrior:
    """``delays`` (default the broad prior) updated by the delays the repaired ``holes``
    explain the evidence's Next taps with (:func:`~sortsketch.repair.credit.observed_delays`,
    each trace run on its scoring inputs)."""
    prior = delays or DelayPrior.broad(program.tick_ms)
    runnable = program.admitting(holes)
    seen: list[int] = []
    for e in evidence:
        ex = e.example
        repaired = run_trace(runnable, ex.inputs, ex.n_ticks, dict(holes)).states
        seen += observed_delays(e.recorded, e.feedback, repaired, prior.max_ticks)
    return prior.updated(seen)


def load_evidence(
    program: Program,
    path: str | os.PathLike[str],
    *,
    target_path: str | os.PathLike[str] | None = None,
    corrections_path: str | os.PathLike[str] | None = None,
    window_ms: float = DEFAULT_WINDOW_MS,
    without: Collection[str] = (),
    keep_feedback: bool = False,
    holes: Mapping[str, Value] | None = None,
    feedback_model: FeedbackModel = "window",
    delays: DelayPrior | None = None,
) -> Evidence:
    """:func:`evidence_of` a ``.csv`` tick table or ``.jsonl`` recording on disk.

    ``holes`` (e.g. from ``--set``) override the ones in the recording's header;
    the header's are read leniently: a recording holds what it ran with, even
    values outside today's grid.
    """
    from sortsketch.traces import load_target, load_trace

    label = os.fspath(path)
    trace = load_trace(path, program.inputs, program.tick_ms, without=without)
    recorded_holes: dict[str, Value] | None = None
    header_holes = (trace.header or {}).get("holes")
    if isinstance(header_holes, dict):
        recorded_holes = program.bind_recorded(header_holes)
    if holes is not None:
        recorded_holes = {**(recorded_holes or program.initial_holes()), **holes}
    target = None
    if target_path is not None:
        target = load_target(target_path, program.tick_ms, trace.n_ticks)
    corrections = load_corrections(corrections_path) if corrections_path is not None else []
    return evidence_of(
        program,
        trace.inputs,
        trace.n_ticks,
        label=label,
        states=trace.states,
        holes=recorded_holes,
        target=target,
        window_ms=window_ms,
        corrections=corrections,
        keep_feedback=keep_feedback,
        feedback_model=feedback_model,
        delays=delays,
    )


@dataclass
class Outcome:
    """What a repair decided, and the numbers to show for it.

    Attributes:
        method: ``"bayes"`` or ``"search"``.
        verdict: ``"repaired"`` (new holes), ``"kept"`` (the current holes are
            among the best) or ``"nothing to repair"`` (they already produce
            every desired trace; nothing was scored or changed).
        old: the current holes the repair started from.
        holes: the holes to run next.
        index: their grid point, ``None`` if they are not one.
        overlap_before, overlap_after: per example, the overlap of the old and
            the new holes' traces with the desired trace (on the scoring inputs).
        scores: shape ``(N,)``: the posterior (bayes) or the summed overlap
            (search); ``None`` when nothing was scored or the grid was searched,
            not enumerated.
        posterior: the new posterior (bayes), or the prior unchanged when there
            was nothing to repair; ``None`` for search. Dense
            (:class:`Posterior`) when the grid was enumerated, factored
            (:class:`FactorPosterior`) when it was searched.
        grid_size, seconds: the grid's size and the time scoring took.
        changed_names: the holes whose value changed.
        algorithm: ``"exhaustive"`` or ``"coordinate"``
            (:mod:`sortsketch.repair.scalable`); ``guarantee`` says what it
            guarantees.
        factors: per hole, its normalized conditional at the chosen point,
            shape ``(k_h,)`` (searched grids only).
        evaluations: engine runs (one grid block on one trace) the search made.
    """

    method: Method
    verdict: Verdict
    old: dict[str, Value]
    holes: dict[str, Value]
    index: int | None
    overlap_before: list[float]
    overlap_after: list[float]
    scores: np.ndarray | None
    posterior: AnyPosterior | None
    grid_size: int
    seconds: float
    changed_names: list[str] = field(default_factory=list)
    algorithm: str = "exhaustive"
    guarantee: str = EXHAUSTIVE_GUARANTEE
    factors: list[np.ndarray] | None = None
    evaluations: int = 0

    @property
    def changed(self) -> bool:
        """Whether any hole's value differs from the old one."""
        return bool(self.changed_names)

    def marginals(self, program: Program) -> dict[str, dict[str, list[Any]]]:
        """Per hole: its grid values and the normalized score mass on each (the
        posterior marginal for Bayes, the summed overlap for search). On a searched
        grid, each hole's conditional at the chosen point (see
        :mod:`sortsketch.repair.particles`)."""
        factors = self.factors
        if factors is None and self.scores is None and isinstance(self.posterior, FactorPosterior):
            factors = self.posterior.factors
        if factors is not None:
            return {
                h.name: {"values": [json_value(v) for v in h.grid], "probs": [float(p) for p in f]}
                for h, f in zip(program.holes, factors, strict=True)
            }
        if self.scores is None:
            if not isinstance(self.posterior, Posterior):
                return {}
            scores = self.posterior.probs
        else:
            scores = self.scores
        total = float(scores.sum())
        joint = (scores / total if total > 0 else scores).reshape(
            tuple(len(h.grid) for h in program.holes)
        )
        out = {}
        for axis, h in enumerate(program.holes):
            others = tuple(i for i in range(joint.ndim) if i != axis)
            out[h.name] = {
                "values": [json_value(v) for v in h.grid],
                "probs": [float(p) for p in joint.sum(axis=others)],
            }
        return out


def _trace_overlaps(
    program: Program, examples: Sequence[Example], holes: Mapping[str, Value]
) -> list[float]:
    """Each example's overlap under one hole setting (any values of the right types, in
    the grid or not), by the scalar interpreter."""

    runnable = program.admitting(holes)
    return [
        ex.score_trace(program, run_trace(runnable, ex.inputs, ex.n_ticks, dict(holes)).states)
        for ex in examples
    ]


def _overlaps_and_likelihoods(
    program: Program, engine: VectorizedEngine, examples: Sequence[Example], feedback_error: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each example's overlap at every grid point and its likelihood under the
    feedback-error rate ε (:mod:`sortsketch.repair.robust`), both shape
    ``(n_examples, N)``, from one engine run per example (the same array when ε = 0)."""
    if feedback_error == FEEDBACK_ERROR_DEFAULT:
        per = overlaps(engine, examples)
        return per, per
    rows, likes = [], []
    for ex in examples:
        run = engine.run(ex.inputs, ex.n_ticks)
        rows.append(ex.score(run))
        likes.append(with_feedback_error(program.states, ex, feedback_error).score(run))
    return np.stack(rows), np.stack(likes)


def _settings(forget: float, feedback_error: float) -> dict[str, float]:
    """The settings a new posterior records: those that differ from the defaults
    (so the paper's updates write what they always wrote)."""
    out = {} if forget == FORGET_DEFAULT else {"forget": forget}
    if feedback_error != FEEDBACK_ERROR_DEFAULT:
        out["feedback_error"] = feedback_error
    return out


def _prior_probs(
    program: Program, prior: AnyPosterior | np.ndarray | None, size: int
) -> np.ndarray:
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
    if chosen == "coordinate":
        return _repair_searched(
            program, examples, method=method, current=current, prior=prior,
            history=history, seed=seed, restarts=restarts, forget=forget,
            feedback_error=feedback_error,
        )
    old = program.bind_recorded(current) if current is not None else program.initial_holes()
    engine = engine or engine_for(program)
    grid = engine.grid
    current_index = grid.index_of(old)
    started = time.perf_counter()
    prior_post: Posterior | None = None
    if isinstance(prior, Posterior):
        prior_post = prior
    elif method == "bayes":
        prior_post = Posterior.prior_of(program, _prior_probs(program, prior, grid.size))
        if isinstance(prior, FactorPosterior):
            prior_post.history = list(prior.history)

    per, like = _overlaps_and_likelihoods(program, engine, examples, feedback_error)
    if current_index is not None:
        before = per[:, current_index].tolist()
    else:
        before = _trace_overlaps(program, examples, old)
    if all(b == 1.0 for b in before):
        return Outcome(
            method, "nothing to repair", old, dict(old), current_index, before, before,
            None, prior_post if method == "bayes" else None, grid.size,
            time.perf_counter() - started,
        )
    if method == "search":
        scores = per.sum(axis=0)
        posterior = None
    else:
        assert prior_post is not None
        scores = _prior_probs(program, prior_post, grid.size)
        if forget != FORGET_DEFAULT:
            scores = forgotten(scores, joint_prior(program), forget)
        settings = _settings(forget, feedback_error)
        for row in like:
            scores = bayes_update(scores, row)
        posterior = Posterior(
            program.name, program.content_hash, grid, scores,
            [*prior_post.history, {**dict(history or {}), **settings}], settings,
        )
    best = int(np.argmax(scores))
    top = float(scores[best])
    verdict: Verdict
    if current_index is not None and float(scores[current_index]) >= top * (1 - TIE_RTOL):
        index, verdict = current_index, "kept"
    else:
        index, verdict = best, "repaired"
    holes = dict(old) if verdict == "kept" else grid.point(index)
    if posterior is not None:
        posterior.history[-1]["holes"] = {k: json_value(v) for k, v in holes.items()}
    seconds = time.perf_counter() - started
    changed = [n for n in holes if holes[n] != old[n]]
    return Outcome(
        method, verdict, old, holes, index, before, per[:, index].tolist(), scores, posterior,
        grid.size, seconds, changed,
    )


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


def _repair_searched(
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
) -> Outcome:
    """:func:`repair` past the exhaustive budget (see :mod:`sortsketch.repair.scalable`)."""
    old = program.bind_recorded(current) if current is not None else program.initial_holes()
    started = time.perf_counter()
    shape = tuple(len(h.grid) for h in program.holes)
    prior_factors: list[np.ndarray]
    particles: list[tuple[int, ...]] = []
    prior_history: list[dict[str, Any]] = []
    if isinstance(prior, FactorPosterior):
        prior_factors = [np.asarray(f, dtype=np.float64) for f in prior.factors]
        particles = [tuple(int(v) for v in row) for row in prior.particles]
        prior_history = list(prior.history)
    elif isinstance(prior, Posterior):
        prior_factors = [prior.marginal(n) for n in prior.grid.names]
        prior_history = list(prior.history)
    elif prior is not None:
        raise RepairError(
            f"{program.name}: a dense prior array cannot be given for a grid of "
            f"{program.grid_size:.3g} points; give a posterior"
        )
    else:
        prior_factors = [np.asarray(h.prior, dtype=np.float64) for h in program.holes]
    if [len(f) for f in prior_factors] != list(shape):
        raise RepairError("the prior's hole grid differs from the sketch's")
    if method == "bayes" and forget != FORGET_DEFAULT:
        prior_factors = [
            forgotten(f, np.asarray(h.prior, dtype=np.float64), forget)
            for f, h in zip(prior_factors, program.holes, strict=True)
        ]
    with np.errstate(divide="ignore"):
        log_prior = [np.log(f) for f in prior_factors]
    if method == "bayes" and feedback_error != FEEDBACK_ERROR_DEFAULT:
        # the objective is the robust likelihood; the overlaps shown are its expected ones
        examples = [with_feedback_error(program.states, ex, feedback_error) for ex in examples]
    scorer = scalable.Scorer(program, examples, method, log_prior)
    current_x = _coords(program, old)
    prior_post: FactorPosterior | None = None
    if method == "bayes":
        prior_post = (
            prior if isinstance(prior, FactorPosterior)
            else FactorPosterior(
                program.name, program.content_hash, HoleGrid.of(program), prior_factors,
                np.array([_snapped(program, old)], dtype=np.int64), np.ones(1), prior_history,
            )
        )
    if current_x is not None:
        before = scorer.per_example(current_x)
    else:
        before = _trace_overlaps(program, examples, old)
    if all(b == 1.0 for b in before):
        return Outcome(
            method, "nothing to repair", old, dict(old),
            scalable.flat_index(shape, current_x) if current_x is not None else None,
            before, before, None, prior_post, program.grid_size, time.perf_counter() - started,
            algorithm=scalable.NAME, guarantee=scalable.GUARANTEE, evaluations=scorer.calls,
        )
    mode = tuple(int(np.argmax(f)) for f in prior_factors)
    starts = [_snapped(program, old), *particles, _snapped(program, program.initial_holes()), mode]
    rng = np.random.default_rng(seed)
    best, optima = scalable.search(scorer, starts, rng, restarts=restarts)
    if method == "bayes" and not np.isfinite(best.score):
        raise RepairError(
            "no hole setting the search reached reproduces any tick of the desired trace "
            "where the prior allows it; the prior is kept unchanged"
        )
    kept = False
    if current_x is not None:
        here = scorer.score(current_x)
        if method == "search":
            kept = here >= best.score * (1 - TIE_RTOL)
        else:
            kept = here >= best.score - max(1.0, abs(best.score)) * TIE_RTOL
    x = current_x if kept and current_x is not None else best.x
    verdict: Verdict = "kept" if kept else "repaired"
    holes = dict(old) if kept else {
        h.name: h.grid[i] for h, i in zip(program.holes, x, strict=True)
    }
    after = before if kept else scorer.per_example(x)
    factors = scalable.conditionals(scorer, x)
    posterior: FactorPosterior | None = None
    if method == "bayes":
        points = [x, *(a.x for a in optima if a.x != x)][:KEPT_PARTICLES]
        scores = np.array([scorer.score(p) for p in points])
        w = np.exp(scores - scores.max())
        settings = _settings(forget, feedback_error)
        entry = {**dict(history or {}), **settings, "algorithm": scalable.NAME,
                 "holes": {k: json_value(v) for k, v in holes.items()}}
        posterior = FactorPosterior(
            program.name, program.content_hash, HoleGrid.of(program), factors,
            np.array(points, dtype=np.int64).reshape(len(points), len(shape)), w / w.sum(),
            [*prior_history, entry], settings,
        )
    changed = [n for n in holes if holes[n] != old[n]]
    return Outcome(
        method, verdict, old, holes, scalable.flat_index(shape, x), before, after, None,
        posterior, program.grid_size, time.perf_counter() - started, changed,
        algorithm=scalable.NAME, guarantee=scalable.GUARANTEE, factors=factors,
        evaluations=scorer.calls,
    )


def holes_from_posterior(program: Program, posterior: AnyPosterior) -> dict[str, Value]:
    """The holes a saved posterior says to run: those its last repair chose (kept on a
    tie, see :func:`repair`) while they are still a most probable point, else the MAP.
    A factored posterior's chosen holes are those its last repair recorded (they may
    lie off the grid when they were kept), else its first particle."""
    chosen = (posterior.history[-1] if posterior.history else {}).get("holes")
    if isinstance(posterior, FactorPosterior):
        if isinstance(chosen, dict):
            try:
                return program.bind_recorded(chosen)
            except SortsketchError:
                pass
        return posterior.map_holes()
    grid = posterior.grid
    if isinstance(chosen, dict):
        try:
            holes = program.bind(chosen)
        except SortsketchError:
            holes = None
        index = grid.index_of(holes) if holes is not None else None
        top = float(posterior.probs.max())
        if index is not None and float(posterior.probs[index]) >= top * (1 - TIE_RTOL):
            return dict(holes or {})
    return posterior.map_holes()


def load_any_posterior(path: str | os.PathLike[str]) -> AnyPosterior:
    """A saved posterior file, dense (:mod:`~sortsketch.repair.posterior`) or factored
    (:mod:`~sortsketch.repair.particles`), told apart by the archive's members."""
    name = os.fspath(path)
    if not os.path.lexists(name):
        raise SortsketchError(f"{name}: no such posterior file")
    data = read_input_bytes(name, "posterior file", MAX_FILE_BYTES)
    if is_factored(data):
        return load_factored(name, data)
    return load_posterior(name, data)


def save_any_posterior(path: str | os.PathLike[str], posterior: AnyPosterior) -> None:
    """Write a dense or factored posterior atomically."""
    if isinstance(posterior, FactorPosterior):
        save_factored(path, posterior)
    else:
        save_posterior(path, posterior)


def load_prior(program: Program, path: str | os.PathLike[str]) -> AnyPosterior:
    """A saved posterior, checked to belong to this sketch and grid."""
    posterior = load_any_posterior(path)
    posterior.check_for(program, os.fspath(path))
    return posterior


def settings_for(
    prior: AnyPosterior | None, forget: float | None = None, feedback_error: float | None = None
) -> tuple[float, float]:
    """``(λ, ε)`` for the next update: each as given, else as ``prior`` records it, else the
    default (1 and 0, the paper's). Callers that keep a posterior across repairs (the
    session loop, ``repair --prior``) use this, so a saved posterior goes on as it was made.

    Raises:
        UsageError: a value out of range.
    """
    lam = forget if forget is not None else (prior.forget if prior is not None else FORGET_DEFAULT)
    eps = feedback_error if feedback_error is not None else (
        prior.feedback_error if prior is not None else FEEDBACK_ERROR_DEFAULT)
    return check_forget(lam), check_feedback_error(eps)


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
) -> Outcome:
    """:func:`repair` with the prior read from and the posterior saved to files.

    The current holes default to those of the newest trace that records them.
    When ``save_path`` names the prior's file, the read-update-write holds a
    lock on it, so concurrent repairs of one posterior both count. Nothing is
    written when there is nothing to repair. ``forget`` and ``feedback_error``
    (see :func:`repair`) default to those the prior's file records
    (:func:`settings_for`), so a posterior goes on as it was made.
    """
    if save_path is not None and method != "bayes":
        raise UsageError("saving a posterior needs --method bayes")
    choose_algorithm(program, algorithm, max_grid)  # refuse before reading or locking
    if current is None:
        current = next((e.holes for e in reversed(evidence) if e.holes is not None), None)
    history = {"inputs": [e.label for e in evidence], "method": method,
               "taps": sum(e.taps for e in evidence)}
    examples = [e.example for e in evidence]

    def run(prior: AnyPosterior | None) -> Outcome:
        lam, eps = settings_for(prior, forget, feedback_error)
        return repair(program, examples, method=method, current=current, prior=prior,
                      engine=engine, history=history, algorithm=algorithm, max_grid=max_grid,
                      forget=lam, feedback_error=eps)

    if save_path is None:
        return run(load_prior(program, prior_path) if prior_path is not None else None)
    check_replaceable(save_path)  # before the lock's sidecar file is made beside it
    with locked(save_path):
        prior = load_prior(program, prior_path) if prior_path is not None else None
        outcome = run(prior)
        if outcome.verdict != "nothing to repair" and outcome.posterior is not None:
            save_any_posterior(save_path, outcome.posterior)
    return outcome
