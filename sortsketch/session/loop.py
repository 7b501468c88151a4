"""The repair loop of the paper's Fig. 1: interact, correct, repair, interact again.

:func:`repair_loop` runs an :class:`~sortsketch.session.interactions.Interact` (the
simulated user on virtual time by default), derives the corrected trace from the taps
(implicit correction), Bayes-repairs with the previous posterior as prior
(:mod:`sortsketch.repair.pipeline`), saves the posterior atomically, and interacts again
with the repaired holes; one :class:`Iteration` per turn.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sortsketch.drivers.record import check_recording_dir, free_path
from sortsketch.engine.interpreter import Value
from sortsketch.language import Program
from sortsketch.repair import RepairError
from sortsketch.repair.algorithm import initial_posterior
from sortsketch.repair.corrections import DEFAULT_WINDOW_MS, overlap
from sortsketch.repair.evidence import Evidence, load_evidence
from sortsketch.repair.exhaustive import engine_for
from sortsketch.repair.outcome import AnyPosterior, Outcome
from sortsketch.repair.pipeline import repair
from sortsketch.repair.posterior import save_posterior
from sortsketch.repair.posterior_files import (
    decision_for,
    holes_from_posterior,
    load_prior,
    settings_for,
)
from sortsketch.session.interactions import Interact, Interaction, interact

__all__ = ["Iteration", "repair_loop"]


@dataclass
class Iteration:
    """One turn of the loop; overlaps are against the corrected trace of this turn.

    ``overlap_before`` is the paper's: the trace the old holes give on the
    interaction's inputs without the taps (not the recorded trace, which the
    taps already steered), against the corrected trace.
    """

    index: int
    recording: Path | None
    holes: dict[str, Value]
    taps: int
    n_ticks: int
    overlap_before: float
    overlap_after: float
    truth_overlap: float
    repaired: dict[str, Value] = field(default_factory=dict)
    verdict: str = "repaired"


def repair_loop(
    program: Program,
    iterations: int,
    seed: int,
    record_dir: str | os.PathLike[str],
    posterior_path: str | os.PathLike[str] | None = None,
    interaction: Interact = interact,
    window_ms: float = DEFAULT_WINDOW_MS,
    holes_path: str | os.PathLike[str] | None = None,
    forget: float | None = None,
    feedback_error: float | None = None,
    decision: str | None = None,
    sharpness: float | None = None,
) -> Iterator[Iteration]:
    """The paper's Fig. 1 loop, one :class:`Iteration` per interaction, lazily.

    ``interaction`` runs each interaction: :func:`interact` (virtual time, the
    default) or a :class:`RealtimeInteraction`; ``window_ms`` is the implicit
    correction's window (how late a "Next" tap comes after the missed change).
    Each repair goes through :func:`sortsketch.repair.pipeline.repair`: an
    interaction without complaints changes nothing, and the posterior (when
    ``posterior_path`` is given) is saved after every repair that changed it,
    and the repaired holes to ``holes_path`` (``{"holes": ...}``, atomically)
    if given, as a behaviour folder keeps them. Without a simulated person (the
    robot) there is no user's wish: ``truth_overlap`` is NaN. ``forget`` and
    ``feedback_error`` are the repairs' forgetting factor λ and feedback-error
    rate ε (:func:`sortsketch.repair.pipeline.repair`), ``decision`` and
    ``sharpness`` how the holes to run are chosen (:mod:`sortsketch.repair.decision`);
    not given, those the saved posterior records, else the paper's λ = 1 and ε = 0
    and the grid's default decision (the expected overlap where it is enumerated,
    :func:`~sortsketch.repair.decision.default_decision`).
    """
    directory = check_recording_dir(record_dir)
    engine = engine_for(program)
    saved = _saved_posterior(program, posterior_path)
    posterior = saved if saved is not None else initial_posterior(program)
    holes = holes_from_posterior(program, saved) if saved is not None else (
        program.initial_holes())
    forget, feedback_error = settings_for(saved, forget, feedback_error)
    rule, beta = decision_for(saved, decision, sharpness)
    for k in range(iterations):
        path = free_path(directory, f"{program.name}-session-seed{seed}-iter{k + 1}")
        run_seed = seed * 1000 + k
        done = interaction(program, holes, run_seed, path, header_extra={"iteration": k + 1})
        evidence = load_evidence(program, path, window_ms=window_ms)
        try:
            outcome = repair(
                program, [evidence.example], method="bayes", current=holes, prior=posterior,
                engine=engine, history={"recording": path.name, "taps": done.taps},
                forget=forget, feedback_error=feedback_error, decision=rule, sharpness=beta,
            )
        except RepairError as e:  # no hole setting explains the feedback: keep going as is
            warnings.warn(f"{path.name}: {e}", stacklevel=1)
            yield Iteration(
                k + 1, path, dict(holes), done.taps, evidence.example.n_ticks, math.nan,
                math.nan, math.nan, dict(holes), "unexplained",
            )
            continue
        assert outcome.posterior is not None
        if outcome.verdict != "nothing to repair":
            _save_repair(outcome, posterior_path, holes_path)
        posterior = outcome.posterior
        yield _iteration(k, path, holes, done, evidence, outcome)
        holes = outcome.holes


def _saved_posterior(
    program: Program, posterior_path: str | os.PathLike[str] | None
) -> AnyPosterior | None:
    """The posterior saved at ``posterior_path`` if it exists (a session resumed: its holes
    and settings go on), else None (the sketch's prior, initial holes and defaults)."""
    if posterior_path is not None and Path(posterior_path).exists():
        return load_prior(program, posterior_path)
    return None


def _save_repair(
    outcome: Outcome,
    posterior_path: str | os.PathLike[str] | None,
    holes_path: str | os.PathLike[str] | None,
) -> None:
    """Save a repair that changed something: its posterior to ``posterior_path``
    and its holes to ``holes_path`` (``{"holes": ...}``), each if given."""
    assert outcome.posterior is not None
    if posterior_path is not None:
        save_posterior(posterior_path, outcome.posterior)
    if holes_path is not None:
        from sortsketch.behaviour.folder import write_holes

        write_holes(holes_path, outcome.holes)


def _iteration(
    k: int,
    path: Path,
    holes: Mapping[str, Value],
    done: Interaction,
    evidence: Evidence,
    outcome: Outcome,
) -> Iteration:
    """The :class:`Iteration` of interaction ``k`` (from 0) under ``holes``,
    recorded at ``path``, and of its repair's ``outcome``; the recorded states
    against the simulated person's wish, NaN without one."""
    states = evidence.recorded
    truth = done.truth[: len(states)]
    wish = overlap(states[: len(truth)], truth) if truth else math.nan
    return Iteration(
        k + 1, path, dict(holes), done.taps, evidence.example.n_ticks,
        outcome.overlap_before[0], float(np.round(outcome.overlap_after[0], 6)),
        wish, dict(outcome.holes), outcome.verdict,
    )
