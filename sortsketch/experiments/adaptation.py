"""The behaviour-adaptation experiment (paper Table I) on the Q&A sketch.

The closed-loop simulated user answers the robot's questions, first in a quiet
room, then in a loud, variable one; between interactions the holes are
Bayes-repaired from the implicit correction of the interaction just recorded.
:func:`adaptation` is the chain of interactions (one job: each repair starts
from the last), :func:`run` the experiment's shape around it; :func:`table`
prints ours and ours beside the paper's Table I (:func:`adaptation_paper_table`),
:func:`figures` draws both (``table1.png``).

Beyond the paper (issue #15 5b): the same chain of interactions for ``runs``
people (seeds), each repaired twice, without forgetting (λ = 1, the paper's
Alg. 3) and with the forgetting factor ``forget`` (:func:`sortsketch.repair.posterior.forgotten`:
the old posterior is flattened towards the sketch's prior before each update),
printed beside the paper's Table I (:func:`forgetting_table`, ``forgetting.png``).
``people_model`` switches on the people the paper describes
(:mod:`sortsketch.simulation.behaviours`; its noisy room left out: the room is
this experiment's variable).

**Recovered**, stated: a person's program has recovered from the change at
the first loud-room interaction whose overlap before repair (the paper's
metric) reaches ``recovered_at`` (0.75 by default: the paper's Table I reaches
0.754 at its third loud interaction, so the paper takes 3); the same is
counted on the person's own wish (the old holes on the tap-free inputs against
what the person wanted, :func:`adaptation`'s ``wish_before``), which the
person's tapping habits do not blur.

**Was the change visible in the evidence?** Before each update the rows hold
the log Bayes factor of "the room changed just now" against "it did not"
(``change_log_bf``): the trace's marginal likelihood under the sketch's prior
over that under the posterior the update starts from, the quantity an online
change-point detector (Adams & MacKay 2007) weighs against its hazard rate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import UsageError
from sortsketch.experiments.common import config_json, decision_field, pyplot, run_jobs
from sortsketch.language import load
from sortsketch.repair.corrections import DEFAULT_WINDOW_MS
from sortsketch.repair.decision import Decision, check_decision
from sortsketch.repair.pipeline import repair

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from sortsketch.engine.interpreter import Value
    from sortsketch.language import Program
    from sortsketch.repair import Example
    from sortsketch.repair.outcome import Outcome
    from sortsketch.repair.posterior import Posterior
    from sortsketch.simulation.user import ClosedLoopRun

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
    forget: float = field(
        default=0.5,
        metadata={"help": "forgetting factor λ of the forgetting arm (the paper's: 1)",
                  "low": 0.0, "high": 1.0},
    )
    runs: int = field(default=8, metadata={"help": "people (seeds) per arm"})
    people_model: str = field(default="plain", metadata={
        "help": "plain, or paper: the people of sortsketch.simulation.behaviours"})
    recovered_at: float = field(default=0.75, metadata={
        "help": "recovered: the first loud-room interaction whose overlap before repair "
                "reaches this (the paper's Table I: 0.754 at its third)",
        "low": 0.0, "high": 1.0})
    decision: str = decision_field()

    def __post_init__(self) -> None:
        """Refuse bad values with a one-line :class:`~sortsketch.errors.UsageError`."""
        from sortsketch.simulation.behaviours import PEOPLE_MODELS

        check_decision(self.decision)

        if self.people_model not in PEOPLE_MODELS:
            raise UsageError(f"experiment adaptation: unknown people model "
                             f"'{self.people_model[:40]}' (models: {', '.join(PEOPLE_MODELS)})")
        if self.noisy_from > self.iterations:
            raise UsageError(f"experiment adaptation: noisy_from {self.noisy_from} is past "
                             f"the last of {self.iterations} iterations")


def quick(config: Config) -> Config:
    """The same Table I chain, and one person per arm."""
    return replace(config, runs=1)


def run(
    config: Config, executor: Executor | None = None, progress: bool = False
) -> dict[str, Any]:
    """The interactions of :func:`adaptation` as one job; the ``results.json`` structure
    (``rows``: one per iteration)."""
    behaviours = people_behaviours(config.people_model)
    arms = arm_forgets(config.forget)
    decision = check_decision(config.decision)
    chain = partial(adaptation, config.iterations, config.noisy_from, config.seed,
                    config.window_ms, behaviours=behaviours, decision=decision)
    keys = [(lam, r) for lam in arms for r in range(config.runs)]
    people = [partial(adaptation, config.iterations, config.noisy_from,
                      config.seed * 7919 + 1 + r, config.window_ms, lam, behaviours, decision)
              for lam, r in keys]
    rows, *chains = run_jobs([chain, *people], executor, progress, desc="adaptation")
    by_arm: dict[str, list[list[dict[str, Any]]]] = {}
    for (lam, _), c in zip(keys, chains, strict=True):
        by_arm.setdefault(arm_name(lam), []).append(c)
    forgetting = {name: _arm_means(cs, config.recovered_at) for name, cs in by_arm.items()}
    return {"experiment": "adaptation", "config": config_json(config), "rows": rows,
            "forgetting": forgetting}


def people_behaviours(people_model: str) -> tuple[str, ...]:
    """The behaviours of ``people_model`` without the noisy room (the room is the variable)."""
    from sortsketch.simulation.behaviours import PEOPLE_MODELS

    return tuple(b for b in PEOPLE_MODELS[people_model] if b != "noisy_room")


def arm_forgets(forget: float) -> list[float]:
    """The arms' forgetting factors: the paper's 1, and ``forget`` if it is not 1."""
    return [1.0] if forget == 1 else [1.0, float(forget)]


def arm_name(forget: float) -> str:
    """``no forgetting`` (λ = 1) or ``forget λ=0.5`` and the like."""
    return "no forgetting" if forget == 1 else f"forget λ={forget:g}"


MEASURES = ("taps", "overlap_before", "overlap_after", "wish_before", "truth_after",
            "change_log_bf")
"""The per-iteration measures averaged over the people of an arm."""


def interactions_to_recover(chain: Sequence[dict[str, Any]], measure: str,
                            level: float) -> int | None:
    """The loud-room interactions until the first whose ``measure`` reaches ``level``
    (1: the first loud one already does), or None when none of them does."""
    noisy = [r for r in chain if r["room"] == "noisy"]
    for k, r in enumerate(noisy, start=1):
        if r[measure] >= level:
            return k
    return None


def _recovery(chains: Sequence[Sequence[dict[str, Any]]], measure: str,
              level: float) -> dict[str, Any]:
    """Over the people: how many recovered, and the mean interactions the recovered took."""
    ks = [interactions_to_recover(c, measure, level) for c in chains]
    done = [k for k in ks if k is not None]
    return {"recovered": len(done), "people": len(ks),
            "mean": float(np.mean(done)) if done else None}


def _arm_means(chains: Sequence[Sequence[dict[str, Any]]], level: float) -> dict[str, Any]:
    """Per iteration, the mean and SD over the people of each of :data:`MEASURES`, the
    room, and the recovery (:func:`interactions_to_recover`) by overlap before and by
    the person's wish."""
    out: dict[str, Any] = {"room": [r["room"] for r in chains[0]], "people": len(chains)}
    for measure in MEASURES:
        values = np.array([[r[measure] for r in c] for c in chains], dtype=np.float64)
        out[measure] = values.mean(axis=0).tolist()
        out[f"{measure}_sd"] = values.std(axis=0).tolist()
    out["recovery"] = {m: _recovery(chains, m, level) for m in ("overlap_before", "wish_before")}
    return out


def table(results: dict[str, Any]) -> str:
    """Our measures (:func:`adaptation_table`), then ours beside the paper's Table I."""
    rows = results["rows"]
    text = (adaptation_table(rows) + "\nBeside the paper's Table I:\n\n"
            + adaptation_paper_table(rows))
    if results.get("forgetting"):
        text += ("\nWithout and with forgetting, beside the paper's Table I:\n\n"
                 + forgetting_table(results))
    return text


def forgetting_table(results: dict[str, Any]) -> str:
    """Per iteration: the paper's taps and overlap before, then each arm's (means over the
    people), then the iterations each needed after the change."""
    arms = results["forgetting"]
    names = list(arms)
    first = arms[names[0]]
    head = "| iteration | room | paper: taps, before | " + " | ".join(
        f"{n}: taps, before, wish before, truth after, change log BF" for n in names) + " |"
    lines = [head, "| --- | --- | --- | " + " | ".join("---" for _ in names) + " |"]
    for i, room in enumerate(first["room"]):
        has = i < len(PAPER_TABLE_I["taps"])
        paper = (f"{PAPER_TABLE_I['taps'][i]:g}, {PAPER_TABLE_I['overlap_before'][i]:.3f}"
                 if has else "")
        cells = [f"{arms[n]['taps'][i]:.2f}, {arms[n]['overlap_before'][i]:.3f}, "
                 f"{arms[n]['wish_before'][i]:.3f}, {arms[n]['truth_after'][i]:.3f}, "
                 f"{arms[n]['change_log_bf'][i]:+.2f}" for n in names]
        lines.append(f"| {i + 1} | {room} | {paper} | " + " | ".join(cells) + " |")
    lines += ["", "| | paper | " + " | ".join(names) + " |",
              "| --- | --- | " + " | ".join("---" for _ in names) + " |"]
    noisy = [i for i, room in enumerate(first["room"]) if room == "noisy"]
    quiet = [i for i, room in enumerate(first["room"]) if room == "quiet"]
    paper_noisy = [i for i in noisy if i < len(PAPER_TABLE_I["taps"])]
    lines.append("| taps after the change's first interaction | "
                 f"{sum(PAPER_TABLE_I['taps'][i] for i in paper_noisy[1:]):g} | "
                 + " | ".join(f"{sum(arms[n]['taps'][i] for i in noisy[1:]):.2f}"
                              for n in names) + " |")
    lines.append("| quiet room: taps | "
                 f"{sum(PAPER_TABLE_I['taps'][i] for i in quiet if i < 6):g} | "
                 + " | ".join(f"{sum(arms[n]['taps'][i] for i in quiet):.2f}"
                              for n in names) + " |")
    level = results["config"]["recovered_at"]
    paper_k = interactions_to_recover(
        [{"room": "noisy", "overlap_before": v} for v in PAPER_TABLE_I["overlap_before"][3:]],
        "overlap_before", level)
    for measure, what in (("overlap_before", "overlap before"), ("wish_before", "wish before")):
        paper_cell = (f"{paper_k if paper_k is not None else 'not in 3'}"
                      if measure == "overlap_before" else "")
        lines.append(f"| loud interactions until {what} ≥ {level:g} | {paper_cell} | "
                     + " | ".join(_recovery_cell(arms[n]["recovery"][measure]) for n in names)
                     + " |")
    people = first["people"]
    lines += ["", f"Means over {people} simulated people per arm (the same seeds in each arm). "
              "Before: the old holes on the tap-free inputs against the corrected trace "
              "(the paper's); wish before: the same against the person's own wish; truth "
              "after: the repaired holes against the person's wish; change log BF: the log "
              "Bayes factor of 'the room changed' (the trace's marginal likelihood under the "
              "sketch's prior over that under the posterior the update starts from; > 0 "
              "favours a change). Recovery: the mean over the people who recovered (how "
              "many of all, in brackets) of the loud interactions until the first that "
              "reaches the level (1: the first loud one). The paper's Table I is one person."]
    return "\n".join(lines) + "\n"


def _recovery_cell(r: dict[str, Any]) -> str:
    """``2.1 (7 of 8)``: the mean interactions of the recovered, and how many recovered."""
    mean = "-" if r["mean"] is None else f"{r['mean']:.2f}"
    return f"{mean} ({r['recovered']} of {r['people']})"


def adaptation(
    iterations: int = 6, noisy_from: int = 3, seed: int = 0, window_ms: float = DEFAULT_WINDOW_MS,
    forget: float = 1.0, behaviours: Sequence[str] = (), decision: Decision = "map",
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
    recorded and repaired traces against the user's own truth. ``forget``: the
    repairs' forgetting factor λ (1: the paper's); ``behaviours``: switched on in
    the person (:func:`~sortsketch.simulation.behaviours.with_behaviours`); ``decision``:
    which holes each repair runs (:mod:`sortsketch.repair.decision`; the paper's mode).

    Also per iteration: ``wish_before``, the old holes on the tap-free inputs
    against the person's wish (the paper's "before" without the person's
    tapping habits in it), and ``change_log_bf``, the log Bayes factor of "the
    room changed before this interaction": ``log Σ p0(θ) L(θ) − log Σ p(θ) L(θ)``
    with ``L`` the trace's likelihood (its overlap, Eq. 3), ``p0`` the sketch's
    prior and ``p`` the (forgotten) posterior the update starts from; 0 on the
    first interaction, where the two are one.
    """
    from sortsketch.repair import joint_prior
    from sortsketch.repair.evidence import evidence_of
    from sortsketch.repair.posterior import Posterior
    from sortsketch.simulation.behaviours import with_behaviours
    from sortsketch.simulation.scenario import bundled_scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    program = load("qa")
    engine = VectorizedEngine(program)
    base = joint_prior(program)
    posterior: Posterior | None = None  # the Q&A grid is enumerated: a dense posterior
    holes = program.initial_holes()
    rng = np.random.default_rng(seed)
    scenario = with_behaviours(bundled_scenario("qa", program), program, behaviours)
    rows = []
    for i in range(iterations):
        room = NOISY_ROOM_DB if i >= noisy_from else QUIET_ROOM_DB
        user = SimulatedUser(
            scenario, rng, program.tick_ms, program=program,
            background_db=None if room is None else {"voiceLevel": room},
        )
        run = run_closed_loop(program, user, holes)
        evidence = evidence_of(
            program, run.inputs, run.n_ticks, label=f"adaptation {i + 1}", states=run.states,
            holes=holes, window_ms=window_ms,
        )
        ex = evidence.example
        change_log_bf = _change_log_bf(engine, ex, base, posterior, forget)
        outcome = repair(
            program, [ex], current=holes, prior=posterior, engine=engine, forget=forget,
            decision=decision,
        )
        assert outcome.posterior is None or isinstance(outcome.posterior, Posterior)
        posterior = outcome.posterior
        rows.append(_row(i, room, program, run, ex, holes, outcome, change_log_bf))
        holes = outcome.holes
    return rows


def _change_log_bf(
    engine: VectorizedEngine,
    ex: Example,
    base: np.ndarray,
    posterior: Posterior | None,
    forget: float,
) -> float:
    """The log Bayes factor of "the room changed before ``ex``" (see :func:`adaptation`).

    ``base``, the prior, shape ``(n_points,)``; ``posterior``, the one the update
    starts from, forgotten by ``forget`` (``None``: the first interaction, 0).
    """
    from sortsketch.repair.posterior import forgotten

    likelihood = ex.score(engine.run(ex.inputs, ex.n_ticks))
    start = base if posterior is None else forgotten(posterior.probs, base, forget)
    return float(np.log(np.dot(base, likelihood)) - np.log(np.dot(start, likelihood)))


def _row(
    i: int,
    room: tuple[float, float] | None,
    program: Program,
    run: ClosedLoopRun,
    ex: Example,
    holes: Mapping[str, Value],
    outcome: Outcome,
    change_log_bf: float,
) -> dict[str, Any]:
    """Iteration ``i``'s row of :func:`adaptation`: the interaction ``run`` under
    ``holes``, its corrected example ``ex`` and the repair's ``outcome``."""
    from sortsketch.engine.interpreter import run_trace
    from sortsketch.repair.corrections import overlap

    after = run_trace(program, ex.inputs, ex.n_ticks, outcome.holes).states
    before = run_trace(program, ex.inputs, ex.n_ticks, holes).states
    return {
        "iteration": i + 1,
        "room": "noisy" if room else "quiet",
        "taps": run.taps,
        "overlap_before": outcome.overlap_before[0],
        "overlap_recorded": overlap(run.states, ex.target),
        "overlap_after": outcome.overlap_after[0],
        "truth_before": overlap(run.states, run.truth),
        "wish_before": overlap(before, run.truth),
        "change_log_bf": change_log_bf,
        "truth_after": overlap(after, run.truth),
        "seconds": outcome.seconds,
        "verdict": outcome.verdict,
        "holes": dict(outcome.holes),
    }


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
    out = {"table1": fig}
    if results.get("forgetting"):
        out["forgetting"] = forgetting_figure(results)
    return out


def forgetting_figure(results: dict[str, Any]) -> Figure:
    """``forgetting.png``: taps and overlap before per iteration, each arm's mean beside the
    paper's Table I; the loud room shaded."""
    plt = pyplot()
    arms = results["forgetting"]
    first = next(iter(arms.values()))
    its = np.arange(1, len(first["room"]) + 1)
    paper_its = np.arange(1, len(PAPER_TABLE_I["taps"]) + 1)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    noisy = [i + 1 for i, room in enumerate(first["room"]) if room == "noisy"]
    width = 0.8 / (len(arms) + 1)
    for ax in (left, right):
        if noisy:
            ax.axvspan(min(noisy) - 0.5, max(noisy) + 0.5, color="0.9", label="noisy room")
        ax.set_xlabel("iteration")
        ax.set_xticks(its)
    right.bar(paper_its - 0.4 + width / 2, PAPER_TABLE_I["taps"], width, color="C7",
              label="paper")
    left.plot(paper_its, PAPER_TABLE_I["overlap_before"], "--x", color="C7", mew=2,
              label="paper")
    for k, (name, arm) in enumerate(arms.items()):
        right.bar(its - 0.4 + width * (k + 1.5), arm["taps"], width, yerr=arm["taps_sd"],
                  capsize=2, color=f"C{k}", label=name)
        left.plot(its, arm["overlap_before"], "-o", color=f"C{k}", label=name)
    left.set_ylabel("overlap before repair")
    left.set_ylim(0, 1.05)
    right.set_ylabel("corrective taps")
    for ax in (left, right):
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
