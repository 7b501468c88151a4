"""People as the paper saw them: how each behaviour the paper blames degrades repair (Fig. 6).

The paper's analysis of its user study (Sec. IV-C, V) names what made repair
fail for some participants: they did not tap Go back when the robot skipped
ahead, they moved out of the camera's view, the signals were noisier; taps
also come late or early. Each is a named behaviour of
:mod:`sortsketch.simulation.behaviours`. This experiment runs
:mod:`~sortsketch.experiments.users` (Fig. 6: ``people`` simulated people ×
``iterations`` interactions on neck and Q&A, Bayes-repaired between them) once
per condition: no behaviour, each behaviour switched on alone, and all of them
together; per condition, task and iteration it reports the mean and SD of the
taps and of the paper's before/after overlaps, beside the paper's Fig. 6.

The same people (seeds) meet every condition, so two conditions differ only by
the behaviour switched on.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.experiments import common, users
from sortsketch.experiments.common import config_json, pyplot
from sortsketch.simulation.behaviours import BEHAVIOURS, behaviours_of

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["MEASURES", "Config", "conditions", "figures", "quick", "run", "table"]

MEASURES = ("taps", "overlap_before", "overlap_after")
"""What is reported per condition, task and iteration (mean and SD over the people)."""


@dataclass(frozen=True)
class Config:
    """The setup: the Fig. 6 run (``tasks``, ``people``, ``iterations``, ``seed``) once with
    no behaviour, once per behaviour of ``behaviours`` alone, and once with all of them."""

    tasks: tuple[str, ...] = field(default=users.TASKS, metadata={"help": "neck qa"})
    people: int = field(default=10, metadata={"help": "simulated people per task"})
    iterations: int = field(default=4, metadata={"help": "interactions per person"})
    seed: int = 0
    behaviours: tuple[str, ...] = field(default=tuple(BEHAVIOURS), metadata={
        "help": "the behaviours to try, alone and together", "choices": tuple(BEHAVIOURS)})
    decision: str = common.decision_field()

    def __post_init__(self) -> None:
        """Check the tasks, the behaviours' names and the decision (a UsageError names the
        known ones)."""
        from sortsketch.repair.decision import check_decision

        check_decision(self.decision)
        object.__setattr__(self, "tasks", common.check_tasks("people", self.tasks, users.TASKS))
        object.__setattr__(self, "behaviours", behaviours_of(self.behaviours))


def quick(config: Config) -> Config:
    """A run small enough for CI: one person, two iterations, the first two behaviours
    (so four conditions: none, each alone, both)."""
    return replace(config, people=1, iterations=2, behaviours=config.behaviours[:2])


def conditions(config: Config) -> dict[str, tuple[str, ...]]:
    """The conditions by name: ``none``, each behaviour alone, and ``all`` (when there are
    two or more behaviours)."""
    out: dict[str, tuple[str, ...]] = {"none": ()}
    out |= {name: (name,) for name in config.behaviours}
    if len(config.behaviours) > 1:
        out["all"] = config.behaviours
    return out


def run(config: Config, executor: Executor | None = None, progress: bool = False
        ) -> dict[str, Any]:
    """Every condition through :func:`sortsketch.experiments.users.run`; the ``results.json``
    structure: per condition its behaviours and, per task, the users experiment's summary
    (mean and SD per iteration of :data:`MEASURES`, and each person's rows)."""
    results: dict[str, Any] = {"experiment": "people", "config": config_json(config),
                               "conditions": {}}
    for name, names in conditions(config).items():
        setup = users.Config(config.tasks, config.people, config.iterations, config.seed,
                             behaviours=names, decision=config.decision)
        done = users.run(setup, executor, progress)
        results["conditions"][name] = {
            "behaviours": list(names),
            "description": "; ".join(BEHAVIOURS[n].description for n in names) or
                           "the scenario's person as written",
            "tasks": done["tasks"],
        }
    return results


def _series(values: list[float], digits: int) -> str:
    return " → ".join(f"{v:.{digits}f}" for v in values)


def _paper_series(task: str, measure: str, iterations: int) -> str:
    """The paper's first and last iteration (its text gives no others), e.g. ``5 … 2.88``."""
    paper = users.PAPER_FIG6.get(task, {}).get(measure, {})
    if not paper or iterations != 4:
        return ""
    return " … ".join(f"{paper[i][0]:g}" for i in sorted(paper))


def table(results: dict[str, Any]) -> str:
    """Per task and condition: the mean taps and overlaps over the iterations, the paper's
    Fig. 6 in the first row of each task."""
    config = results["config"]
    its = config["iterations"]
    lines = [
        "| task | people | taps per iteration | overlap before | overlap after |",
        "| --- | --- | --- | --- | --- |",
    ]
    for task in config["tasks"]:
        taps = _paper_series(task, "taps", its)
        before = _paper_series(task, "overlap_before", its)
        if taps:
            lines.append(f"| {task} | **the paper's** | {taps} | {before} | (drawn only) |")
        for name, cond in results["conditions"].items():
            per = cond["tasks"][task]
            lines.append(
                f"| {task} | {name} | {_series(per['taps']['mean'], 2)} | "
                f"{_series(per['overlap_before']['mean'], 2)} | "
                f"{_series(per['overlap_after']['mean'], 2)} |"
            )
    lines.append("")
    lines.append(
        f"Means over {config['people']} simulated people (the same people in every row), "
        f"iterations 1 → {its}; overlaps: the old (before) and repaired (after) holes on the "
        "tap-free inputs against the implicitly corrected trace, as in `experiment users`. "
        "The paper's row: its Fig. 6 as its text gives it (first and last iterations only)."
    )
    lines.append("")
    lines.append("| condition | the person |")
    lines.append("| --- | --- |")
    for name, cond in results["conditions"].items():
        lines.append(f"| {name} | {cond['description']} |")
    return "\n".join(lines) + "\n"


def figures(results: dict[str, Any]) -> dict[str, Figure]:
    """``people``: per task (rows) the taps and the before-repair overlap per iteration
    (columns), one line per condition, the paper's first and last iterations marked."""
    plt = pyplot()
    tasks = results["config"]["tasks"]
    fig, axes = plt.subplots(len(tasks), 2, figsize=(9, 3.2 * len(tasks)), squeeze=False)
    for row, task in enumerate(tasks):
        for col, measure in enumerate(("taps", "overlap_before")):
            ax = axes[row][col]
            for k, (name, cond) in enumerate(results["conditions"].items()):
                mean = cond["tasks"][task][measure]["mean"]
                its = np.arange(1, len(mean) + 1)
                style = "-o" if name in ("none", "all") else "--."
                ax.plot(its, mean, style, color=f"C{k}", label=name,
                        linewidth=2.5 if name == "all" else 1.2)
            paper = users.PAPER_FIG6.get(task, {}).get(measure, {})
            if paper and results["config"]["iterations"] == 4:
                ax.plot(list(paper), [m for m, _ in paper.values()], "kx", markersize=10,
                        mew=2, label="paper")
            ax.set_title(f"{task}: {measure.replace('_', ' ')}")
            ax.set_xlabel("iteration")
            ax.set_xticks(its)
            if measure != "taps":
                ax.set_ylim(0, 1.05)
            ax.legend(fontsize=6)
    fig.tight_layout()
    return {"people": fig}
