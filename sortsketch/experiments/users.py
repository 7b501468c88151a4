"""The user study with simulated people (paper Fig. 6, Sec. IV-C).

Each person is drawn from the task's scenario by :func:`person_scenario` (their
own reaction delay, patience and sensor levels), interacts in the closed loop
and is Bayes-repaired between interactions, as
:func:`sortsketch.experiments.adaptation.adaptation` does; :func:`run`
runs ``people`` of them per task on an executor and reports the mean and SD of
the taps and of the paper's before/after overlaps per iteration.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import UsageError
from sortsketch.experiments import common
from sortsketch.experiments.common import config_json, pyplot, run_jobs
from sortsketch.repair.decision import Decision, check_decision
from sortsketch.repair.evidence import evidence_of
from sortsketch.repair.pipeline import repair

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TASKS = ("neck", "qa")

PAPER_FIG6: dict[str, dict[str, dict[int, tuple[float, float | None]]]] = {
    "neck": {"overlap_before": {1: (0.33, 0.08), 4: (0.80, 0.30)},
             "taps": {1: (6.0, None), 4: (0.25, 0.25)}},
    "qa": {"overlap_before": {1: (0.36, 0.08), 4: (0.57, 0.21)},
           "taps": {1: (5.0, None), 4: (2.88, 2.88)}},
}
"""The paper's Fig. 6 numbers as its text gives them (Sec. IV-C 4): iteration → (mean, SD).

Only the first and last iterations are in the text (the middle ones and the
after-repair overlaps are only drawn in the figure), and no SD for the first
iteration's taps (every initial program needed every tap)."""


@dataclass(frozen=True)
class Config:
    """Fig. 6's setup: ``people`` simulated people, each ``iterations`` interactions per task."""

    tasks: tuple[str, ...] = field(default=TASKS, metadata={"help": "neck qa"})
    people: int = field(default=10, metadata={"help": "simulated people per task"})
    iterations: int = field(default=4, metadata={"help": "interactions per person"})
    seed: int = 0
    behaviours: tuple[str, ...] = field(default=(), metadata={
        "help": "the people's behaviours to switch on (sortsketch.simulation.behaviours)",
        "choices": ("go_along", "late", "early", "out_of_view", "noisy_room")})
    people_model: str = field(default="plain", metadata={
        "help": "plain (the scenario's person) or paper (every behaviour the paper blames on)",
        "choices": ("plain", "paper")})
    decision: str = common.decision_field()

    def __post_init__(self) -> None:
        """Check the tasks, the behaviours, the people model and the decision (a UsageError
        names the known ones)."""
        from sortsketch.simulation.behaviours import PEOPLE_MODELS, behaviours_of

        check_decision(self.decision)

        object.__setattr__(self, "tasks", common.check_tasks("users", self.tasks, TASKS))
        object.__setattr__(self, "behaviours", behaviours_of(self.behaviours))
        if self.people_model not in PEOPLE_MODELS:
            raise UsageError(f"experiment users: unknown people model '{self.people_model[:40]}'"
                             f" (models: {', '.join(PEOPLE_MODELS)})")


def quick(config: Config) -> Config:
    """A run small enough for CI: two people, two iterations."""
    return replace(config, people=2, iterations=2)


def _narrowed(dist: Any, rng: np.random.Generator) -> Any:
    """One person's own level within a uniform input: half the scenario's range, placed
    uniformly inside it (other kinds unchanged)."""
    from dataclasses import replace

    if dist.kind != "uniform" or not dist.b > dist.a:
        return dist
    quarter = (dist.b - dist.a) / 4
    centre = float(rng.uniform(dist.a + quarter, dist.b - quarter))
    return replace(dist, a=centre - quarter, b=centre + quarter)


def person_scenario(scenario: Any, rng: np.random.Generator) -> Any:
    """One simulated person drawn from ``scenario``: their own reaction delay and patience
    (constants drawn from the scenario's ranges) and their own level of every uniform
    sensor input in every intention (see :func:`_narrowed`)."""
    from dataclasses import replace

    from sortsketch.simulation.scenario import Duration

    def own(d: Duration) -> Duration:
        ms = d.draw_ms(rng)
        return Duration(ms, ms)

    intentions = {
        name: replace(
            it, inputs={k: _narrowed(d, rng) for k, d in it.inputs.items()}
        )
        for name, it in scenario.intentions.items()
    }
    return replace(scenario, reaction=own(scenario.reaction), patience=own(scenario.patience),
                   intentions=intentions)


def one_person(
    task: str, iterations: int, seed: int, behaviours: Sequence[str] = (),
    decision: Decision = "map",
) -> list[dict[str, Any]]:
    """One simulated person's ``iterations`` interactions on ``task``, Bayes-repaired between
    them from each interaction's implicit correction (as :func:`~sortsketch.experiments.adaptation.adaptation` does). Per
    iteration: the taps and, against the corrected trace, the old holes' and the repaired
    holes' overlap on the tap-free inputs (the paper's before and after). ``behaviours``
    are switched on in the person (:func:`~sortsketch.simulation.behaviours.with_behaviours`);
    ``decision`` chooses the holes each repair runs (:mod:`sortsketch.repair.decision`)."""
    from sortsketch.simulation.behaviours import with_behaviours
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    program = sketch_for(task)
    engine = VectorizedEngine(program)
    rng = np.random.default_rng(seed)
    scenario = person_scenario(bundled_scenario(task, program), rng)
    scenario = with_behaviours(scenario, program, behaviours)
    holes = program.initial_holes()
    posterior = None
    rows = []
    for i in range(iterations):
        user = SimulatedUser(scenario, rng, program.tick_ms, program=program)
        run = run_closed_loop(program, user, holes)
        evidence = evidence_of(
            program, run.inputs, run.n_ticks, label=f"{task} person {seed} iteration {i + 1}",
            states=run.states, holes=holes,
        )
        outcome = repair(program, [evidence.example], current=holes, prior=posterior,
                         engine=engine, decision=decision)
        posterior = outcome.posterior
        rows.append({
            "iteration": i + 1,
            "taps": run.taps,
            "overlap_before": float(outcome.overlap_before[0]),
            "overlap_after": float(outcome.overlap_after[0]),
            "seconds": outcome.seconds,
        })
        holes = outcome.holes
    return rows


def run(
    config: Config, executor: Executor | None = None, progress: bool = False
) -> dict[str, Any]:
    """Fig. 6 with simulated people; returns the ``results.json`` structure (per task and
    measure: mean and SD over the people per iteration, and every person's rows)."""
    from sortsketch.simulation.behaviours import PEOPLE_MODELS

    model = PEOPLE_MODELS[config.people_model]
    behaviours = model + tuple(b for b in config.behaviours if b not in model)
    jobs = [
        partial(one_person, t, config.iterations, config.seed * 7919 + 104_729 + p, behaviours,
                check_decision(config.decision))
        for t in config.tasks
        for p in range(config.people)
    ]
    done = run_jobs(jobs, executor, progress, desc="users")
    results: dict[str, Any] = {"experiment": "users", "config": config_json(config),
                               "tasks": {}}
    for k, t in enumerate(config.tasks):
        rows = done[k * config.people : (k + 1) * config.people]
        per: dict[str, Any] = {"people": rows}
        for measure in ("overlap_before", "overlap_after", "taps"):
            values = np.array([[it[measure] for it in r] for r in rows], dtype=float)
            per[measure] = {"mean": values.mean(axis=0).tolist(),
                            "sd": values.std(axis=0).tolist()}
        results["tasks"][t] = per
    return results


def _paper_cell(task: str, measure: str, iteration: int) -> str:
    """The paper's value of ``measure`` at ``iteration`` in brackets, or nothing."""
    value = PAPER_FIG6.get(task, {}).get(measure, {}).get(iteration)
    if value is None:
        return ""
    mean, sd = value
    return f" [{mean:.2f}]" if sd is None else f" [{mean:.2f} ± {sd:.2f}]"


def table(results: dict[str, Any]) -> str:
    """Mean ± SD over the people per task, measure and iteration; the paper's in brackets."""
    its = len(next(iter(results["tasks"].values()))["taps"]["mean"])
    lines = [
        "| task | measure | " + " | ".join(f"iter {i + 1}" for i in range(its)) + " |",
        "| --- | --- | " + " | ".join("---" for _ in range(its)) + " |",
    ]
    for task, per in results["tasks"].items():
        for measure in ("overlap_before", "overlap_after", "taps"):
            cells = [
                f"{m:.2f} ± {s:.2f}{_paper_cell(task, measure, i + 1)}"
                for i, (m, s) in enumerate(
                    zip(per[measure]["mean"], per[measure]["sd"], strict=True)
                )
            ]
            lines.append(f"| {task} | {measure.replace('_', ' ')} | " + " | ".join(cells) + " |")
    n = results["config"]["people"]
    lines.append("")
    lines.append(
        f"Cells: mean ± SD over {n} simulated people; brackets: the paper's Fig. 6 as its text "
        "gives it (Sec. IV-C: first and last iterations of the before-repair overlap and the "
        "taps only; the middle iterations and the after-repair overlaps are only drawn, so "
        "none are quoted here). Overlaps: old (before) and repaired (after) holes on the "
        "tap-free inputs against the implicitly corrected trace. The paper's right panel "
        "(subjective ratings) has no simulated counterpart and is left out."
    )
    return "\n".join(lines) + "\n"


def figures(results: dict[str, Any]) -> dict[str, Figure]:
    """Fig. 6's left and middle panels (``fig6``): overlaps before/after and taps per
    iteration, the paper's values marked."""
    plt = pyplot()
    fig, (left, middle) = plt.subplots(1, 2, figsize=(9, 3.4))
    for k, (task, per) in enumerate(results["tasks"].items()):
        colour = f"C{k}"
        its = np.arange(1, len(per["taps"]["mean"]) + 1)
        for measure, style in (("overlap_before", "-o"), ("overlap_after", "--s")):
            left.errorbar(its, per[measure]["mean"], yerr=per[measure]["sd"], fmt=style,
                          color=colour, capsize=3, label=f"{task} {measure.split('_')[1]}")
        middle.errorbar(its, per["taps"]["mean"], yerr=per["taps"]["sd"], fmt="-o",
                        color=colour, capsize=3, label=task)
        for ax, measure in ((left, "overlap_before"), (middle, "taps")):
            paper = PAPER_FIG6.get(task, {}).get(measure, {})
            if paper:  # the paper's text: first and last iterations only
                ax.plot(list(paper), [m for m, _ in paper.values()], "x", color=colour,
                        markersize=10, mew=2, label=f"{task} paper")
    left.set_ylabel("overlap")
    left.set_ylim(0, 1.05)
    middle.set_ylabel("corrective taps")
    for ax in (left, middle):
        ax.set_xlabel("iteration")
        ax.set_xticks(np.arange(1, len(next(iter(results["tasks"].values()))["taps"]["mean"]) + 1))
        ax.legend(fontsize=7)
    fig.tight_layout()
    return {"fig6": fig}
