"""The behaviour-adaptation experiment (paper Table I) on the Q&A sketch.

The closed-loop simulated user answers the robot's questions, first in a quiet
room, then in a loud, variable one; between interactions the holes are
Bayes-repaired from the implicit correction of the interaction just recorded.
:func:`adaptation` is the chain of interactions (one job: each repair starts
from the last), :func:`run` the experiment's shape around it; :func:`table`
prints ours and ours beside the paper's Table I (:func:`adaptation_paper_table`),
:func:`figures` draws both (``table1.png``).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import UsageError
from sortsketch.experiments.common import config_json, pyplot, run_jobs
from sortsketch.language import load
from sortsketch.repair.corrections import DEFAULT_WINDOW_MS
from sortsketch.repair.pipeline import repair

if TYPE_CHECKING:
    from matplotlib.figure import Figure

QUIET_ROOM_DB = None
NOISY_ROOM_DB = (-78.0, -62.0)
"""Background levels of the adaptation experiment: none, then a loud, variable room."""


@dataclass(frozen=True)
class Config:
    """Table I's setup: ``iterations`` interactions, the room loud from ``noisy_from`` on."""

    iterations: int = field(default=6, metadata={"help": "interactions"})
    noisy_from: int = field(
        default=3, metadata={"help": "quiet interactions before the room turns loud",
                             "low": 0}
    )
    seed: int = 0
    window_ms: float = field(
        default=DEFAULT_WINDOW_MS,
        metadata={"help": "correction window W (ms)", "low": 0.0, "high": 3_600_000.0},
    )

    def __post_init__(self) -> None:
        if self.noisy_from > self.iterations:
            raise UsageError(f"experiment adaptation: noisy_from {self.noisy_from} is past "
                             f"the last of {self.iterations} iterations")


def quick(config: Config) -> Config:
    """The same run: six interactions take seconds."""
    return config


def run(
    config: Config, executor: Executor | None = None, progress: bool = False
) -> dict[str, Any]:
    """The interactions of :func:`adaptation` as one job; the ``results.json`` structure
    (``rows``: one per iteration)."""
    (rows,) = run_jobs(
        [partial(adaptation, config.iterations, config.noisy_from, config.seed,
                 config.window_ms)],
        executor, progress, desc="adaptation",
    )
    return {"experiment": "adaptation", "config": config_json(config), "rows": rows}


def table(results: dict[str, Any]) -> str:
    """Our measures (:func:`adaptation_table`), then ours beside the paper's Table I."""
    rows = results["rows"]
    return (adaptation_table(rows) + "\nBeside the paper's Table I:\n\n"
            + adaptation_paper_table(rows))


def adaptation(
    iterations: int = 6, noisy_from: int = 3, seed: int = 0, window_ms: float = DEFAULT_WINDOW_MS
) -> list[dict[str, Any]]:
    """The behaviour-adaptation experiment (paper Table I) on the Q&A sketch.

    The closed-loop simulated user answers the robot's questions; the first
    ``noisy_from`` interactions happen in a quiet room, the rest in a loud,
    variable one. Between interactions the holes are Bayes-repaired from the
    implicit correction of the interaction just recorded. Per iteration: the
    taps; against the corrected trace, the overlap of the old holes' trace
    (``overlap_before``, the paper's: on the inputs without the taps, see
    :func:`~sortsketch.repair.without_feedback`), of the recorded trace (which
    the taps already steered) and of the repaired holes' trace; and the
    recorded and repaired traces against the user's own truth.
    """
    from sortsketch.engine.interpreter import run_trace
    from sortsketch.repair.corrections import overlap
    from sortsketch.repair.pipeline import evidence_of
    from sortsketch.simulation.user import run_closed_loop, user_for_task

    program = load("qa")
    engine = VectorizedEngine(program)
    posterior = None
    holes = program.initial_holes()
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(iterations):
        room = NOISY_ROOM_DB if i >= noisy_from else QUIET_ROOM_DB
        user = user_for_task(
            "qa", rng, program.tick_ms, background_db=None if room is None else {"voiceLevel": room}
        )
        run = run_closed_loop(program, user, holes)
        evidence = evidence_of(
            program, run.inputs, run.n_ticks, label=f"adaptation {i + 1}", states=run.states,
            holes=holes, window_ms=window_ms,
        )
        outcome = repair(
            program, [evidence.example], current=holes, prior=posterior, engine=engine
        )
        posterior = outcome.posterior
        ex = evidence.example
        after = run_trace(program, ex.inputs, ex.n_ticks, outcome.holes).states
        rows.append(
            {
                "iteration": i + 1,
                "room": "noisy" if room else "quiet",
                "taps": run.taps,
                "overlap_before": outcome.overlap_before[0],
                "overlap_recorded": overlap(run.states, ex.target),
                "overlap_after": outcome.overlap_after[0],
                "truth_before": overlap(run.states, run.truth),
                "truth_after": overlap(after, run.truth),
                "seconds": outcome.seconds,
                "verdict": outcome.verdict,
                "holes": dict(outcome.holes),
            }
        )
        holes = outcome.holes
    return rows


def adaptation_table(rows: Sequence[dict[str, Any]]) -> str:
    """Our measures per iteration: taps, overlaps before/after (against the corrected trace
    and the user's truth) and the repair's seconds."""
    lines = [
        "| iteration | room | corrective taps | overlap before | overlap after | vs truth before | vs truth after | repair (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['iteration']} | {r['room']} | {r['taps']} | {r['overlap_before']:.3f} | "
            f"{r['overlap_after']:.3f} | {r['truth_before']:.3f} | {r['truth_after']:.3f} | "
            f"{r['seconds']:.3f} |"
        )
    lines.append("")
    lines.append(
        "Overlaps against the implicitly corrected trace of that interaction (what the robot "
        "learns from) and against the simulated user's own truth (what it should have done)."
    )
    return "\n".join(lines) + "\n"


PAPER_TABLE_I: dict[str, list[float]] = {
    "overlap_before": [0.3312, 0.9988, 0.9992, 0.1790, 0.5770, 0.7542],
    "overlap_after": [0.9456, 0.9988, 0.9992, 0.9997, 0.9992, 0.9993],
    "taps": [5, 0, 0, 5, 3, 2],
}
"""The paper's Table I (Q&A; quiet room for iterations 1-3, noisy for 4-6), overlaps as fractions."""


def adaptation_paper_table(rows: Sequence[dict[str, Any]]) -> str:
    """Ours beside the paper's Table I: one column per measure, the paper's value in brackets.

    Iterations past the paper's six have no bracket; the rooms must follow the
    paper's (three quiet, then noisy) for the brackets to compare like with like.
    """
    lines = [
        "| iteration | room | overlap before [paper] | overlap after [paper] | taps [paper] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for i, r in enumerate(rows):
        has = i < len(PAPER_TABLE_I["taps"])
        before = f" [{PAPER_TABLE_I['overlap_before'][i]:.4f}]" if has else ""
        after = f" [{PAPER_TABLE_I['overlap_after'][i]:.4f}]" if has else ""
        taps = f" [{PAPER_TABLE_I['taps'][i]:g}]" if has else ""
        lines.append(
            f"| {r['iteration']} | {r['room']} | {r['overlap_before']:.4f}{before} | "
            f"{r['overlap_after']:.4f}{after} | {r['taps']}{taps} |"
        )
    lines.append("")
    lines.append(
        "Brackets: the paper's Table I (its percentages as fractions). Overlap before: the old "
        "holes on the tap-free inputs against the corrected trace; after: the repaired holes."
    )
    return "\n".join(lines) + "\n"


def figures(results: dict[str, Any]) -> dict[str, Figure]:
    """Table I as a figure (``table1``): overlap before and after each repair, and the
    taps, per iteration, ours beside the paper's; the loud room shaded."""
    plt = pyplot()
    rows = results["rows"]
    its = np.array([r["iteration"] for r in rows])
    paper_its = np.arange(1, len(PAPER_TABLE_I["taps"]) + 1)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax in (left, right):
        noisy = [r["iteration"] for r in rows if r["room"] == "noisy"]
        if noisy:
            ax.axvspan(min(noisy) - 0.5, max(noisy) + 0.5, color="0.9", label="noisy room")
        ax.set_xlabel("iteration")
        ax.set_xticks(its)
    for measure, style, colour in (("overlap_before", "-o", "C0"), ("overlap_after", "-s", "C1")):
        name = measure.split("_")[1]
        left.plot(its, [r[measure] for r in rows], style, color=colour, label=f"ours {name}")
        left.plot(paper_its, PAPER_TABLE_I[measure], "--x", color=colour, mew=2,
                  label=f"paper {name}")
    left.set_ylabel("overlap")
    left.set_ylim(0, 1.05)
    width = 0.38
    right.bar(its - width / 2, [r["taps"] for r in rows], width, color="C0", label="ours")
    right.bar(paper_its + width / 2, PAPER_TABLE_I["taps"], width, color="C7", label="paper")
    right.set_ylabel("corrective taps")
    for ax in (left, right):
        ax.legend(fontsize=7)
    fig.tight_layout()
    return {"table1": fig}
