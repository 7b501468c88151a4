"""The paper's simulation experiment (Sec. IV-B, Fig. 5), reproduced end to end.

Per task: a fixed set of test traces from the open-loop human simulator; per
run, a fresh training trace each iteration; IterativeRepair (``search``) and
IterativeBayesRepair (``bayes``) from the sketch's initial holes (which miss
transitions), and Bayes with noisy corrections (``bayes_noisy``: every change
of the training ground truth moved by U(-2 s, +2 s)). Measured per iteration:
the repaired program's mean overlap on the test traces, and each repair's
compute time. ``search`` re-evaluates every kept trace each iteration, as
Alg. 2 does, so its time grows with the iterations; Bayes sees one trace.

The runs are independent and go through a ``concurrent.futures`` executor
(processes by default; a Dask cluster's executor with ``--dask``).

Also here: the behaviour-adaptation experiment (Table I, :func:`adaptation`,
printed beside the paper's numbers by :func:`adaptation_paper_table`) and the
user study with simulated people (Fig. 6, :func:`run_users`: each person drawn
from the task's scenario by :func:`person_scenario`, interacting in the closed
loop and Bayes-repaired between interactions, as :func:`adaptation` does).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sortsketch.atomic import write_text_atomic
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import UsageError
from sortsketch.language import load
from sortsketch.repair import Example
from sortsketch.repair.corrections import DEFAULT_WINDOW_MS
from sortsketch.repair.pipeline import Method, evidence_of, repair

ALGORITHMS = ("search", "bayes", "bayes_noisy")

PAPER = {
    "overlap_by_iteration_3": 0.95,
    "sd_at_iteration_5": 0.09,
    "noisy_overlap_at_iteration_5": 0.91,
    "noisy_sd_at_iteration_5": 0.14,
}
"""The paper's Fig. 5 claims: the bar our results are printed against."""


@dataclass(frozen=True)
class Config:
    tasks: tuple[str, ...] = ("storytelling", "neck", "qa")
    runs: int = 64
    iterations: int = 5
    test_traces: int = 100
    seed: int = 0


def _sim(task: str, seed: int) -> Any:
    from sortsketch.simulation.humans import simulate

    return simulate(task, np.random.default_rng(seed))


def _test_overlap(task: str, seeds: Sequence[int]) -> np.ndarray:
    """Mean overlap of every grid point over the test traces, shape ``(N,)``."""
    program = load(task)
    engine = VectorizedEngine(program)
    total = np.zeros(engine.grid.size)
    for seed in seeds:
        sim = _sim(task, seed)
        total += engine.run(sim.inputs, sim.n_ticks).overlap(sim.truth)
    return total / len(seeds)


def one_run(task: str, iterations: int, seed: int) -> dict[str, Any]:
    """One run of all three algorithms from the sketch's initial holes; the grid index
    each iteration repairs to and the seconds it took (see :mod:`sortsketch.repair.pipeline`:
    a trace the current holes already reproduce changes nothing)."""
    from sortsketch.simulation.humans import noisy_truth

    program = load(task)
    engine = VectorizedEngine(program)
    rng = np.random.default_rng(seed)
    current = {a: program.initial_holes() for a in ALGORITHMS}
    post: dict[str, Any] = {"bayes": None, "bayes_noisy": None}
    kept: list[Example] = []
    out: dict[str, Any] = {a: {"index": [], "seconds": []} for a in ALGORITHMS}
    for _ in range(iterations):
        sim = _sim(task, int(rng.integers(2**31)))
        noisy = noisy_truth(sim, rng)
        kept.append(Example(sim.inputs, sim.n_ticks, sim.truth))
        runs = (
            ("search", kept, None),
            ("bayes", [kept[-1]], post["bayes"]),
            ("bayes_noisy", [Example(sim.inputs, sim.n_ticks, noisy)], post["bayes_noisy"]),
        )
        for algo, examples, prior in runs:
            method: Method = "search" if algo == "search" else "bayes"
            outcome = repair(
                program, examples, method=method, current=current[algo], prior=prior,
                engine=engine,
            )
            current[algo] = outcome.holes
            if method == "bayes":
                post[algo] = outcome.posterior
            out[algo]["index"].append(outcome.index)
            out[algo]["seconds"].append(outcome.seconds)
    return out


def _initial_index(task: str) -> int:
    program = load(task)
    engine = VectorizedEngine(program)
    index = engine.grid.index_of(program.initial_holes())
    if index is None:
        raise UsageError(f"{task}: the initial holes are not a grid point")
    return index


def run_experiment(
    config: Config, executor: Executor | None = None, progress: bool = True
) -> dict[str, Any]:
    """Run the whole experiment; returns the ``results.json`` structure."""
    from tqdm import tqdm

    own = executor is None
    pool = executor or ProcessPoolExecutor(max_workers=os.cpu_count() or 1)
    results: dict[str, Any] = {
        "config": config.__dict__ | {"tasks": list(config.tasks)},
        "tasks": {},
    }
    try:
        test_seeds = {
            t: [config.seed * 1_000_003 + 10_000 + i for i in range(config.test_traces)]
            for t in config.tasks
        }
        test_jobs = {t: pool.submit(_test_overlap, t, test_seeds[t]) for t in config.tasks}
        run_jobs = {
            pool.submit(one_run, t, config.iterations, config.seed * 7919 + r): (t, r)
            for t in config.tasks
            for r in range(config.runs)
        }
        runs: dict[str, list[dict[str, Any]]] = {t: [] for t in config.tasks}
        bar = tqdm(total=len(run_jobs) + len(test_jobs), desc="experiment", disable=not progress)
        test = {}
        for t, test_job in test_jobs.items():
            test[t] = test_job.result()
            bar.update()
        for run_job in as_completed(run_jobs):
            t, _ = run_jobs[run_job]
            runs[t].append(run_job.result())
            bar.update()
        bar.close()
    finally:
        if own:
            pool.shutdown()
    for t in config.tasks:
        start = float(test[t][_initial_index(t)])
        per_task: dict[str, Any] = {"initial_overlap": start}
        for algo in ALGORITHMS:
            overl = np.array([[test[t][i] for i in r[algo]["index"]] for r in runs[t]])
            secs = np.array([r[algo]["seconds"] for r in runs[t]])
            per_task[algo] = {
                "overlap_mean": overl.mean(axis=0).tolist(),
                "overlap_sd": overl.std(axis=0).tolist(),
                "seconds_mean": secs.mean(axis=0).tolist(),
                "seconds_sd": secs.std(axis=0).tolist(),
            }
        results["tasks"][t] = per_task
    return results


def markdown_table(results: dict[str, Any]) -> str:
    """Mean and SD of test overlap and seconds per task, algorithm and iteration."""
    lines = [
        "| task | algorithm | "
        + " | ".join(f"iter {i + 1}" for i in range(_iterations(results)))
        + " |",
        "| --- | --- | " + " | ".join("---" for _ in range(_iterations(results))) + " |",
    ]
    for task, per in results["tasks"].items():
        for algo in ALGORITHMS:
            r = per[algo]
            cells = [
                f"{m:.3f} ± {s:.3f} ({sec * 1000:.0f} ms)"
                for m, s, sec in zip(
                    r["overlap_mean"], r["overlap_sd"], r["seconds_mean"], strict=True
                )
            ]
            lines.append(f"| {task} | {algo} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "Cells: mean ± SD of the test overlap, and the mean repair time of that iteration."
    )
    lines.append("")
    lines.append("Against the paper's Fig. 5 claims:")
    lines.append("")
    lines.append(
        "| task | initial | clean, iter 3 (paper > 0.95) | SD, last iter (paper < 0.09 at 5) | noisy, last iter (paper >= 0.91 at 5) | noisy SD, last iter (paper < 0.14 at 5) |"
    )
    lines.append("| --- | --- | --- | --- | --- | --- |")
    for task, per in results["tasks"].items():
        i3 = min(2, _iterations(results) - 1)
        clean3 = min(per["search"]["overlap_mean"][i3], per["bayes"]["overlap_mean"][i3])
        sd5 = max(per["search"]["overlap_sd"][-1], per["bayes"]["overlap_sd"][-1])
        noisy = per["bayes_noisy"]["overlap_mean"][-1]
        noisy_sd = per["bayes_noisy"]["overlap_sd"][-1]
        lines.append(
            f"| {task} | {per['initial_overlap']:.3f} | {clean3:.3f} {_ok(clean3 > 0.95)} | "
            f"{sd5:.3f} {_ok(sd5 < 0.09)} | {noisy:.3f} {_ok(noisy >= 0.91)} | "
            f"{noisy_sd:.3f} {_ok(noisy_sd < 0.14)} |"
        )
    return "\n".join(lines) + "\n"


def _ok(flag: bool) -> str:
    return "(meets)" if flag else "(short)"


def _iterations(results: dict[str, Any]) -> int:
    first = next(iter(results["tasks"].values()))
    return len(first["bayes"]["overlap_mean"])


def plot(results: dict[str, Any], out: Path) -> list[Path]:
    """Fig. 5: overlap vs iteration, compute time vs iteration, clean vs noisy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    tasks = list(results["tasks"])
    its = np.arange(1, _iterations(results) + 1)
    panels = (
        ("overlap", ("search", "bayes"), "overlap_mean", "overlap_sd", "mean test overlap"),
        ("time", ("search", "bayes"), "seconds_mean", "seconds_sd", "repair time (s)"),
        ("noise", ("bayes", "bayes_noisy"), "overlap_mean", "overlap_sd", "mean test overlap"),
    )
    for name, algos, mean_key, sd_key, ylabel in panels:
        fig, axes = plt.subplots(1, len(tasks), figsize=(4 * len(tasks), 3.2), squeeze=False)
        for ax, task in zip(axes[0], tasks, strict=True):
            for algo in algos:
                r = results["tasks"][task][algo]
                x, mean, sd = its, list(r[mean_key]), list(r[sd_key])
                if mean_key == "overlap_mean":  # iteration 0: the initial holes
                    x = np.arange(0, len(its) + 1)
                    mean = [results["tasks"][task]["initial_overlap"], *mean]
                    sd = [0.0, *sd]
                ax.errorbar(x, mean, yerr=sd, capsize=3, marker="o", label=algo)
            ax.set_title(task)
            ax.set_xlabel("iteration")
            ax.set_ylabel(ylabel)
            ax.set_xticks(np.arange(0 if mean_key == "overlap_mean" else 1, len(its) + 1))
            ax.legend()
        fig.tight_layout()
        path = out / f"fig5_{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def write_results(results: dict[str, Any], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out / "results.md", markdown_table(results))
    return [out / "results.json", out / "results.md", *plot(results, out)]


def quick_config(tasks: Sequence[str]) -> Config:
    """A run small enough for CI: the same code, fewer runs and test traces."""
    return Config(tuple(tasks), runs=4, iterations=3, test_traces=8)


def check_tasks(tasks: Sequence[str]) -> tuple[str, ...]:
    bad = [t for t in tasks if t not in ("storytelling", "neck", "qa")]
    if bad:
        raise UsageError(f"unknown task '{bad[0]}' (tasks: storytelling, neck, qa)")
    return tuple(tasks)


QUIET_ROOM_DB = None
NOISY_ROOM_DB = (-78.0, -62.0)
"""Background levels of the adaptation experiment: none, then a loud, variable room."""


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


# Fig. 6: simulated people ---------------------------------------------------------

USER_TASKS = ("neck", "qa")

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
class UsersConfig:
    """Fig. 6's setup: ``people`` simulated people, each ``iterations`` interactions per task."""

    tasks: tuple[str, ...] = USER_TASKS
    people: int = 10
    iterations: int = 4
    seed: int = 0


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


def one_person(task: str, iterations: int, seed: int) -> list[dict[str, Any]]:
    """One simulated person's ``iterations`` interactions on ``task``, Bayes-repaired between
    them from each interaction's implicit correction (as :func:`adaptation` does). Per
    iteration: the taps and, against the corrected trace, the old holes' and the repaired
    holes' overlap on the tap-free inputs (the paper's before and after)."""
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    program = sketch_for(task)
    engine = VectorizedEngine(program)
    rng = np.random.default_rng(seed)
    scenario = person_scenario(bundled_scenario(task, program), rng)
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
                         engine=engine)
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


def run_users(
    config: UsersConfig, executor: Executor | None = None, progress: bool = True
) -> dict[str, Any]:
    """Fig. 6 with simulated people; returns the ``results.json`` structure (per task and
    measure: mean and SD over the people per iteration, and every person's rows)."""
    from tqdm import tqdm

    own = executor is None
    pool = executor or ProcessPoolExecutor(max_workers=os.cpu_count() or 1)
    people: dict[str, list[list[dict[str, Any]] | None]] = {
        t: [None] * config.people for t in config.tasks
    }
    try:
        jobs = {
            pool.submit(one_person, t, config.iterations, config.seed * 7919 + 104_729 + p):
                (t, p)
            for t in config.tasks
            for p in range(config.people)
        }
        bar = tqdm(total=len(jobs), desc="users", disable=not progress)
        for job in as_completed(jobs):
            t, p = jobs[job]
            people[t][p] = job.result()
            bar.update()
        bar.close()
    finally:
        if own:
            pool.shutdown()
    results: dict[str, Any] = {
        "config": config.__dict__ | {"tasks": list(config.tasks)},
        "tasks": {},
    }
    for t in config.tasks:
        rows = [r for r in people[t] if r is not None]
        per: dict[str, Any] = {"people": rows}
        for measure in ("overlap_before", "overlap_after", "taps"):
            values = np.array([[it[measure] for it in r] for r in rows], dtype=float)
            per[measure] = {"mean": values.mean(axis=0).tolist(),
                            "sd": values.std(axis=0).tolist()}
        results["tasks"][t] = per
    return results


def _paper_cell(task: str, measure: str, iteration: int) -> str:
    value = PAPER_FIG6.get(task, {}).get(measure, {}).get(iteration)
    if value is None:
        return ""
    mean, sd = value
    return f" [{mean:.2f}]" if sd is None else f" [{mean:.2f} ± {sd:.2f}]"


def users_table(results: dict[str, Any]) -> str:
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


def plot_users(results: dict[str, Any], out: Path) -> Path:
    """Fig. 6's left and middle panels: overlaps before/after and taps per iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    path = out / "fig6.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_users(results: dict[str, Any], out: Path) -> list[Path]:
    """results.json, results.md and fig6.png in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out / "results.md", users_table(results))
    return [out / "results.json", out / "results.md", plot_users(results, out)]


def quick_users(tasks: Sequence[str], seed: int = 0) -> UsersConfig:
    """A run small enough for CI: two people, two iterations."""
    return UsersConfig(tuple(tasks), people=2, iterations=2, seed=seed)


def check_user_tasks(tasks: Sequence[str]) -> tuple[str, ...]:
    bad = [t for t in tasks if t not in USER_TASKS]
    if bad:
        raise UsageError(f"unknown task '{bad[0]}' for experiment users (tasks: neck, qa)")
    return tuple(tasks)
