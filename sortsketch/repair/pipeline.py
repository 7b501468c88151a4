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
3. **Files** (:func:`repair_files`, :func:`holes_from_posterior`): a saved
   posterior is the prior; the new one replaces it atomically, under a lock.
"""

from __future__ import annotations

import os
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sortsketch.atomic import check_replaceable, locked
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.jsonvalues import json_value
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.language.limits import MAX_GRID_POINTS
from sortsketch.repair import (
    Example,
    RepairError,
    bayes_update,
    joint_prior,
    overlaps,
    without_feedback,
)
from sortsketch.repair.corrections import (
    DEFAULT_WINDOW_MS,
    Correction,
    apply_corrections,
    implicit_correction,
    load_corrections,
    overlap,
    window_ticks,
)
from sortsketch.repair.posterior import Posterior, load_posterior, save_posterior

Method = Literal["bayes", "search"]
METHODS: tuple[Method, ...] = ("bayes", "search")

TIE_RTOL = 1e-9
"""Scores within this relative distance of the best count as tied with it."""

Verdict = Literal["repaired", "kept", "nothing to repair"]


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
    """

    label: str
    example: Example
    recorded: list[str]
    holes: dict[str, Value] | None = None
    taps: int = 0


def correct(
    program: Program,
    states: Sequence[str],
    inputs: Mapping[str, np.ndarray],
    window_ms: float = DEFAULT_WINDOW_MS,
    corrections: Sequence[Correction] = (),
) -> tuple[list[str], list[str]]:
    """``(implicit, corrected)``: the trace the feedback taps ask for (Alg. 1), and that
    trace with the programmer's corrections applied on top (later corrections win)."""
    feedback = [(kind, inputs[name]) for name, kind in program.feedback]
    implicit = implicit_correction(states, feedback, window_ticks(window_ms, program.tick_ms))
    if not corrections:
        return implicit, list(implicit)
    return implicit, apply_corrections(implicit, corrections, program.tick_ms, program.states)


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
    """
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
    else:
        _, corrected = correct(program, recorded, inputs, window_ms, corrections)
        scored = dict(inputs) if keep_feedback else without_feedback(program, dict(inputs))
        example = Example(scored, n_ticks, corrected)
    return Evidence(label, example, recorded, bound, taps)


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
            (search); ``None`` when nothing was scored.
        posterior: the new posterior (bayes), or the prior unchanged when there
            was nothing to repair; ``None`` for search.
        grid_size, seconds: the grid's size and the time scoring took.
    """

    method: Method
    verdict: Verdict
    old: dict[str, Value]
    holes: dict[str, Value]
    index: int | None
    overlap_before: list[float]
    overlap_after: list[float]
    scores: np.ndarray | None
    posterior: Posterior | None
    grid_size: int
    seconds: float
    changed_names: list[str] = field(default_factory=list)

    @property
    def changed(self) -> bool:
        """Whether any hole's value differs from the old one."""
        return bool(self.changed_names)

    def marginals(self, program: Program) -> dict[str, dict[str, list[Any]]]:
        """Per hole: its grid values and the normalized score mass on each (the
        posterior marginal for Bayes, the summed overlap for search)."""
        if self.scores is None:
            if self.posterior is None:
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
        overlap(run_trace(runnable, ex.inputs, ex.n_ticks, dict(holes)).states, ex.target)
        for ex in examples
    ]


def _prior_probs(program: Program, prior: Posterior | np.ndarray | None, size: int) -> np.ndarray:
    probs = joint_prior(program) if prior is None else getattr(prior, "probs", prior)
    probs = np.asarray(probs, dtype=np.float64)
    if probs.shape != (size,):
        raise RepairError(f"the prior has {probs.size} grid points but the grid has {size}")
    return probs


def check_grid(program: Program) -> None:
    """Refuse a hole grid larger than the engine enumerates (:data:`MAX_GRID_POINTS`)."""
    if program.grid_size > MAX_GRID_POINTS:
        sizes = " x ".join(str(len(h.grid)) for h in program.holes)
        raise RepairError(
            f"{program.name}: the hole grid has {program.grid_size:.3g} points ({sizes}); "
            f"repair enumerates at most {MAX_GRID_POINTS:.3g} (coarsen a hole's step or bins)"
        )


def repair(
    program: Program,
    examples: Sequence[Example],
    *,
    method: Method = "bayes",
    current: Mapping[str, Value] | None = None,
    prior: Posterior | np.ndarray | None = None,
    engine: VectorizedEngine | None = None,
    history: Mapping[str, Any] | None = None,
) -> Outcome:
    """Repair the holes on ``examples``: search or a Bayes update from ``prior``.

    Args:
        current: the holes the robot runs now (default: the sketch's initial
            ones); they stay on ties and when there is nothing to repair, and
            may lie outside the grid (a recording's own values).
        prior: a posterior to update (bayes; default the holes' joint prior).
        engine: a compiled engine to reuse across calls (parse once, evaluate many).
        history: an entry appended to the posterior's history (bayes).

    Raises:
        RepairError: no examples, or every grid point has zero posterior mass.
    """
    if method not in METHODS:
        raise UsageError(f"the method must be bayes or search, not {method!r}")
    if not examples:
        raise RepairError("repair needs at least one trace")
    check_grid(program)
    old = program.bind_recorded(current) if current is not None else program.initial_holes()
    engine = engine or VectorizedEngine(program)
    grid = engine.grid
    current_index = grid.index_of(old)
    started = time.perf_counter()
    prior_post: Posterior | None = None
    if isinstance(prior, Posterior):
        prior_post = prior
    elif method == "bayes":
        prior_post = Posterior.prior_of(program, _prior_probs(program, prior, grid.size))

    per = overlaps(engine, examples)  # (n_examples, N)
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
        for row in per:
            scores = bayes_update(scores, row)
        posterior = Posterior(
            program.name, program.content_hash, grid, scores,
            [*prior_post.history, dict(history or {})],
        )
    best = int(np.argmax(scores))
    top = float(scores[best])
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


def holes_from_posterior(program: Program, posterior: Posterior) -> dict[str, Value]:
    """The holes a saved posterior says to run: those its last repair chose (kept on a
    tie, see :func:`repair`) while they are still a most probable point, else the MAP."""
    grid = posterior.grid
    chosen = (posterior.history[-1] if posterior.history else {}).get("holes")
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


def load_prior(program: Program, path: str | os.PathLike[str]) -> Posterior:
    """A saved posterior, checked to belong to this sketch and grid."""
    posterior = load_posterior(path)
    posterior.check_for(program, os.fspath(path))
    return posterior


def repair_files(
    program: Program,
    evidence: Sequence[Evidence],
    *,
    method: Method = "bayes",
    current: Mapping[str, Value] | None = None,
    prior_path: str | os.PathLike[str] | None = None,
    save_path: str | os.PathLike[str] | None = None,
    engine: VectorizedEngine | None = None,
) -> Outcome:
    """:func:`repair` with the prior read from and the posterior saved to files.

    The current holes default to those of the newest trace that records them.
    When ``save_path`` names the prior's file, the read-update-write holds a
    lock on it, so concurrent repairs of one posterior both count. Nothing is
    written when there is nothing to repair.
    """
    if save_path is not None and method != "bayes":
        raise UsageError("saving a posterior needs --method bayes")
    if current is None:
        current = next((e.holes for e in reversed(evidence) if e.holes is not None), None)
    history = {"inputs": [e.label for e in evidence], "method": method,
               "taps": sum(e.taps for e in evidence)}
    examples = [e.example for e in evidence]

    def run(prior: Posterior | None) -> Outcome:
        return repair(program, examples, method=method, current=current, prior=prior,
                      engine=engine, history=history)

    if save_path is None:
        return run(load_prior(program, prior_path) if prior_path is not None else None)
    check_replaceable(save_path)  # before the lock's sidecar file is made beside it
    with locked(save_path):
        prior = load_prior(program, prior_path) if prior_path is not None else None
        outcome = run(prior)
        if outcome.verdict != "nothing to repair" and outcome.posterior is not None:
            save_posterior(save_path, outcome.posterior)
    return outcome
