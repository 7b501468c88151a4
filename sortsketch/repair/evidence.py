"""Evidence: one trace's taps turned into the desired state trace a repair scores on.

A trace becomes an :class:`Evidence`: the inputs candidates are scored on
(feedback taps removed unless asked to keep them) and the desired state trace,
which is either given (``--target``, a simulator's truth) or derived from the
recorded trace, by the implicit correction (paper Alg. 1, :func:`correct`) or
by credit assignment over the person's reaction delay (:func:`correct_credit`,
:mod:`sortsketch.repair.credit`), with the programmer's corrections on top.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sortsketch.engine.interpreter import run_trace
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.repair import Example, without_feedback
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
from sortsketch.repair.speech import Speech, check_speech, durations_of, speaker_for

__all__ = [
    "FEEDBACK_MODELS",
    "Evidence",
    "FeedbackModel",
    "check_states",
    "correct",
    "correct_credit",
    "evidence_of",
    "feedback_of",
    "load_evidence",
    "refine_delays",
    "session_delays",
]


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
    speech: Speech = "recorded",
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
        speech: ``"model"`` to score candidates with ``sayFinished`` from their
            own speech (:mod:`sortsketch.repair.speech`): the scoring inputs
            gain the durations read off this trace, and the repair must run
            with ``speech="model"`` too; ``"recorded"`` replays it as recorded.
    """
    check_speech(speech)
    if feedback_model not in FEEDBACK_MODELS:
        raise UsageError(f"the feedback model must be window or credit, not {feedback_model!r}")
    if n_ticks < 1:
        raise SortsketchError(f"{label}: the trace has no ticks; there is nothing to repair on")
    bound = dict(holes) if holes is not None else None
    recorded = _recorded(program, inputs, n_ticks, label, states, bound)
    taps = sum(int(np.count_nonzero(inputs[name])) for name, _ in program.feedback)
    probs = None
    if target is not None:
        example = _given_target(program, inputs, n_ticks, label, target)
    elif feedback_model == "credit":
        scored = dict(inputs) if keep_feedback else without_feedback(program, dict(inputs))
        probs = session_delays(program, delays)
        soft = correct_credit(program, recorded, inputs, probs, corrections)
        likely = [program.states[k] for k in np.argmax(soft, axis=1).tolist()]
        example = Example(scored, n_ticks, likely, soft, recorded)
    else:
        _, corrected = correct(program, recorded, inputs, window_ms, corrections)
        scored = dict(inputs) if keep_feedback else without_feedback(program, dict(inputs))
        example = Example(scored, n_ticks, corrected, recorded=recorded)
    if speech == "model":
        speaker = speaker_for(program)
        durations = durations_of(program, speaker, inputs, n_ticks, bound)
        example = dataclasses.replace(example, inputs=speaker.inputs(example.inputs, durations))
    return Evidence(
        label, example, recorded, bound, taps, feedback_of(program, inputs), probs
    )


def _recorded(
    program: Program,
    inputs: Mapping[str, np.ndarray],
    n_ticks: int,
    label: str,
    states: Sequence[str] | None,
    holes: dict[str, Value] | None,
) -> list[str]:
    """The trace :func:`evidence_of` corrects: ``states`` checked, or (``None``)
    the sketch run on ``inputs`` under ``holes`` (or its initial holes)."""
    if states is None:
        holes_run = holes or program.initial_holes()
        recorded = run_trace(program.admitting(holes_run), dict(inputs), n_ticks, holes_run).states
    else:
        check_states(program, states, label, "recorded state")
        recorded = list(states)
    if len(recorded) != n_ticks:
        raise SortsketchError(
            f"{label}: {len(recorded)} recorded states for {n_ticks} ticks of inputs"
        )
    return recorded


def _given_target(
    program: Program,
    inputs: Mapping[str, np.ndarray],
    n_ticks: int,
    label: str,
    target: Sequence[str],
) -> Example:
    """The example of a desired trace given from elsewhere, checked: scored on
    ``inputs`` as they are, taps included."""
    check_states(program, target, label, "target state")
    if len(target) != n_ticks:
        raise SortsketchError(f"{label}: the target has {len(target)} ticks, the trace {n_ticks}")
    return Example(dict(inputs), n_ticks, list(target))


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
    speech: Speech = "recorded",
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
        speech=speech,
    )
