"""Credit assignment against the fixed window W (issue #15 item 5a), on Fig. 5's measure.

Per task: a fixed set of open-loop test traces (the Fig. 5 test set,
:func:`sortsketch.experiments.simulation.test_overlap`); per run, one simulated
person of the task's bundled scenario interacts in the closed loop with the
sketch, from its initial holes (which miss transitions), ``iterations`` times;
after each interaction the taps become the desired trace by a *feedback model*
and the holes are Bayes-repaired (the posterior is the next prior). Models:
Alg. 1 with each window of :data:`WINDOWS_MS` (``window 2000`` is today's
default), and credit assignment (:mod:`sortsketch.repair.credit`) with the
delay prior refined across the person's sessions (``credit``) or kept broad
(``credit fixed``).
Every model sees the same person (the same seed); the interactions differ as
the robots do. Measured per iteration: the repaired holes' mean overlap on the
test traces.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.errors import UsageError
from sortsketch.experiments import common
from sortsketch.experiments.common import config_json, pyplot, run_jobs
from sortsketch.repair.credit import DelayPrior, observed_delays
from sortsketch.repair.pipeline import engine_for, evidence_of, repair

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TASKS = ("storytelling", "neck", "qa")

WINDOWS_MS = (0, 500, 1000, 1500, 2000, 3000)

PEOPLE: dict[str, tuple[str, ...]] = {"plain": (), "noisy": ("late", "early")}
"""The people: the scenario's as written, or with noisy taps (half of them 1-3 s late, half
of the Next taps 0-0.5 s after the wish changed: :mod:`sortsketch.simulation.behaviours`),
the closed-loop analogue of the paper's noisy corrections."""


@dataclass(frozen=True)
class Config:
    """The comparison's setup: ``runs`` people per task, ``iterations`` sessions each."""

    tasks: tuple[str, ...] = field(default=TASKS, metadata={"help": "storytelling neck qa"})
    runs: int = field(default=8, metadata={"help": "simulated people per task"})
    iterations: int = field(default=3, metadata={"help": "sessions per person"})
    test_traces: int = field(default=30, metadata={"help": "open-loop test traces per task"})
    seed: int = 0
    people: tuple[str, ...] = field(default=tuple(PEOPLE), metadata={
        "help": "plain noisy", "choices": tuple(PEOPLE)})

    def __post_init__(self) -> None:
        """Refuse unknown tasks and people (a one-line :class:`UsageError`)."""
        object.__setattr__(self, "tasks", common.check_tasks("credit", self.tasks, TASKS))
        bad = [c for c in self.people if c not in PEOPLE] or ([] if self.people else ["(none)"])
        if bad:
            raise UsageError(f"experiment credit: unknown people '{bad[0]}' "
                             f"(people: {', '.join(PEOPLE)})")
        object.__setattr__(self, "people", tuple(self.people))


def quick(config: Config) -> Config:
    """A run small enough for CI: two people of the first kind, two sessions, four test
    traces."""
    return replace(config, runs=2, iterations=2, test_traces=4, people=config.people[:1])


def models() -> list[str]:
    """The feedback models compared, by name: ``window MS`` for each window, ``credit``
    (the delay prior refined across a person's sessions) and ``credit fixed`` (the broad
    prior throughout)."""
    return [f"window {w}" for w in WINDOWS_MS] + ["credit", "credit fixed"]


def test_overlap(task: str, seeds: list[int]) -> list[float]:
    """Every grid point's mean overlap on the open-loop test traces (Fig. 5's measure)."""
    from sortsketch.simulation.humans import simulate, sketch_for

    engine = engine_for(sketch_for(task))
    total = np.zeros(engine.grid.size)
    for seed in seeds:
        sim = simulate(task, np.random.default_rng(seed))
        total += engine.run(sim.inputs, sim.n_ticks).overlap(sim.truth)
    return (total / len(seeds)).tolist()


def one_run(task: str, model: str, iterations: int, seed: int,
            people: str = "plain") -> dict[str, Any]:
    """One person's sessions under one feedback model: per iteration the repaired holes'
    grid index, the taps, and (credit) the delay prior's median before the session in ms."""
    from sortsketch.engine.interpreter import run_trace
    from sortsketch.simulation.behaviours import with_behaviours
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    program = sketch_for(task)
    scenario = with_behaviours(bundled_scenario(task, program), program, PEOPLE[people])
    engine = engine_for(program)
    rng = np.random.default_rng(seed)
    holes = program.initial_holes()
    posterior = None
    delays = DelayPrior.broad(program.tick_ms)
    credit = model.startswith("credit")
    refine = model == "credit"
    window = 0.0 if credit else float(model.split()[1])
    out: dict[str, Any] = {"index": [], "taps": [], "median_delay_ms": []}
    for i in range(iterations):
        user = SimulatedUser(scenario, rng, program.tick_ms, program=program)
        run = run_closed_loop(program, user, holes)
        evidence = evidence_of(
            program, run.inputs, run.n_ticks, label=f"{task} {i + 1}", states=run.states,
            holes=holes, window_ms=window, feedback_model="credit" if credit else "window",
            delays=delays,
        )
        outcome = repair(program, [evidence.example], current=holes, prior=posterior,
                         engine=engine)
        posterior, holes = outcome.posterior, outcome.holes
        if credit:
            out["median_delay_ms"].append(delays.median_ms())
            if refine and outcome.verdict != "nothing to repair":
                ex = evidence.example
                repaired = run_trace(program, ex.inputs, ex.n_ticks, holes).states
                delays = delays.updated(
                    observed_delays(evidence.recorded, evidence.feedback, repaired,
                                    delays.max_ticks)
                )
        out["index"].append(outcome.index)
        out["taps"].append(run.taps)
    return out


def run(config: Config, executor: Executor | None = None, progress: bool = False) -> dict[str, Any]:
    """Run the comparison; the ``results.json`` structure."""
    names = models()
    test_jobs = [
        partial(test_overlap, t, [config.seed * 1_000_003 + 10_000 + i
                                  for i in range(config.test_traces)])
        for t in config.tasks
    ]
    keys = [(c, t, m, r) for c in config.people for t in config.tasks for m in names
            for r in range(config.runs)]
    run_calls = [partial(one_run, t, m, config.iterations, config.seed * 7919 + r, c)
                 for c, t, m, r in keys]
    jobs: list[Callable[[], Any]] = [*test_jobs, *run_calls]
    done: list[Any] = run_jobs(jobs, executor, progress, desc="experiment credit")
    tests = dict(zip(config.tasks, done[: len(test_jobs)], strict=True))
    runs: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for (c, t, m, _), result in zip(keys, done[len(test_jobs):], strict=True):
        runs.setdefault((c, t, m), []).append(result)
    results: dict[str, Any] = {"experiment": "credit", "config": config_json(config),
                               "models": names, "people": {}}
    for c in config.people:
        results["people"][c] = {}
        for t in config.tasks:
            test = np.asarray(tests[t])
            per: dict[str, Any] = {}
            for m in names:
                got = runs[(c, t, m)]
                per[m] = common.session_summary(test, got)
                if m.startswith("credit"):
                    per[m]["median_delay_ms"] = [r["median_delay_ms"] for r in got]
            results["people"][c][t] = per
    return results


def best_window(per: dict[str, Any], names: list[str]) -> str:
    """The window model with the highest mean test overlap at the last iteration."""
    windows = [m for m in names if m.startswith("window")]
    return max(windows, key=lambda m: per[m]["overlap_mean"][-1])


def table(results: dict[str, Any]) -> str:
    """Mean ± SD test overlap per people, task, model and iteration; then credit against
    W = 2 s and the best fixed W."""
    names = results["models"]
    first = next(iter(results["people"].values()))
    n = len(next(iter(first.values()))[names[0]]["overlap_mean"])
    lines = [
        "| people | task | feedback model | "
        + " | ".join(f"iter {i + 1}" for i in range(n)) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in range(n)) + " |",
    ]
    for c, tasks in results["people"].items():
        for task, per in tasks.items():
            for m in names:
                cells = [f"{a:.3f} ± {s:.3f}" for a, s in
                         zip(per[m]["overlap_mean"], per[m]["overlap_sd"], strict=True)]
                lines.append(f"| {c} | {task} | {m} | " + " | ".join(cells) + " |")
    lines += ["", "| people | task | W = 2 s | best fixed W | credit | credit fixed | "
              "credit vs best W |", "| --- | --- | --- | --- | --- | --- | --- |"]

    def pair(r: dict[str, Any]) -> str:
        return f"{r['overlap_mean'][0]:.3f} → {r['overlap_mean'][-1]:.3f}"

    for c, tasks in results["people"].items():
        for task, per in tasks.items():
            best = best_window(per, names)
            gaps = [a - b for a, b in zip(per["credit"]["overlap_mean"],
                                          per[best]["overlap_mean"], strict=True)]
            lines.append(
                f"| {c} | {task} | {pair(per['window 2000'])} | "
                f"{best.replace('window ', 'W = ')} ms: {pair(per[best])} | "
                f"{pair(per['credit'])} | {pair(per['credit fixed'])} | "
                + ", ".join(f"{g:+.3f}" for g in gaps) + " |"
            )
    lines += ["", "Cells: mean ± SD over the runs of the repaired holes' mean overlap on the "
              "open-loop test traces (Fig. 5's measure), after each closed-loop session. "
              "Summary: first → last iteration; the best fixed W has the highest "
              "last-iteration overlap; the last column is per iteration."]
    return "\n".join(lines) + "\n"


def figures(results: dict[str, Any]) -> dict[str, Figure]:
    """``credit.png``: last-iteration test overlap per model; a row per people, a column
    per task."""
    plt = pyplot()
    people = list(results["people"])
    tasks = list(results["people"][people[0]])
    names = results["models"]
    fig, axes = plt.subplots(len(people), len(tasks), figsize=(4 * len(tasks), 3.2 * len(people)),
                             squeeze=False)
    for row, c in zip(axes, people, strict=True):
        for ax, task in zip(row, tasks, strict=True):
            per = results["people"][c][task]
            means = [per[m]["overlap_mean"][-1] for m in names]
            sds = [per[m]["overlap_sd"][-1] for m in names]
            colours = ["tab:orange" if m.startswith("credit") else "tab:blue" for m in names]
            ax.bar(range(len(names)), means, yerr=sds, color=colours, capsize=3)
            ax.set_xticks(range(len(names)))
            ax.set_xticklabels([m.replace("window ", "W=") for m in names], rotation=45,
                               fontsize=8)
            ax.set_ylim(0, 1.05)
            ax.set_title(f"{task} ({c} people)")
            ax.set_ylabel("test overlap, last iteration")
    fig.tight_layout()
    return {"credit": fig}
