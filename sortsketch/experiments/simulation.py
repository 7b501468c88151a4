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
(processes by default; a Dask cluster's executor with ``--dask``), see
:func:`sortsketch.experiments.common.run_jobs`.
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
from sortsketch.experiments.common import TraceMemoEngine, config_json, pyplot, run_jobs
from sortsketch.language import load
from sortsketch.repair import Example
from sortsketch.repair.outcome import Method
from sortsketch.repair.pipeline import repair
from sortsketch.simulation.scenario import SENSOR_MODELS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TASKS = ("storytelling", "neck", "qa")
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
    """Fig. 5's setup: per task, ``runs`` runs of ``iterations`` repairs, scored on
    ``test_traces`` test traces; ``sensors``: the simulator's sensor model, ``paper``
    (values drawn per intention, Sec. IV-B) or ``realistic`` (our harder benchmark)."""

    tasks: tuple[str, ...] = field(default=TASKS, metadata={"help": "storytelling neck qa"})
    runs: int = field(default=64, metadata={"help": "runs per task"})
    iterations: int = field(default=5, metadata={"help": "repairs per run"})
    test_traces: int = field(default=100, metadata={"help": "test traces per task"})
    seed: int = 0
    sensors: str = field(default="paper", metadata={
        "help": "the simulator's sensor model", "choices": SENSOR_MODELS})

    def __post_init__(self) -> None:
        """Check the tasks and the sensor model (a UsageError names the known ones)."""
        object.__setattr__(self, "tasks", common.check_tasks("simulation", self.tasks, TASKS))
        if self.sensors not in SENSOR_MODELS:
            raise UsageError(f"experiment simulation: unknown sensor model '{self.sensors}' "
                             f"({', '.join(SENSOR_MODELS)})")


def quick(config: Config) -> Config:
    """A run small enough for CI: the same code, fewer runs and test traces."""
    return replace(config, runs=4, iterations=3, test_traces=8)


def _sim(task: str, seed: int, sensors: str = "paper") -> Any:
    """One open-loop simulated trace of ``task`` for ``seed`` with the ``sensors`` model."""
    from sortsketch.simulation.humans import simulate

    return simulate(task, np.random.default_rng(seed), sensors=sensors)


def _test_overlap(task: str, seeds: Sequence[int], sensors: str = "paper") -> np.ndarray:
    """Mean overlap of every grid point over the test traces, shape ``(N,)``."""
    program = load(task)
    engine = VectorizedEngine(program)
    total = np.zeros(engine.grid.size)
    for seed in seeds:
        sim = _sim(task, seed, sensors)
        total += engine.run(sim.inputs, sim.n_ticks).overlap(sim.truth)
    return total / len(seeds)


def one_run(task: str, iterations: int, seed: int, sensors: str = "paper") -> dict[str, Any]:
    """One run of all three algorithms from the sketch's initial holes; the grid index
    each iteration repairs to and the seconds it took on its own, grid runs included though
    the three share them (:class:`~sortsketch.experiments.common.TraceMemoEngine`; see
    :mod:`sortsketch.repair.pipeline`: a trace the current holes already reproduce changes
    nothing)."""
    from sortsketch.simulation.humans import noisy_truth

    program = load(task)
    engine = TraceMemoEngine(program)  # one grid run per trace for all three
    rng = np.random.default_rng(seed)
    current = {a: program.initial_holes() for a in ALGORITHMS}
    post: dict[str, Any] = {"bayes": None, "bayes_noisy": None}
    kept: list[Example] = []
    out: dict[str, Any] = {a: {"index": [], "seconds": []} for a in ALGORITHMS}
    for _ in range(iterations):
        sim = _sim(task, int(rng.integers(2**31)), sensors)
        noisy = noisy_truth(sim, rng)
        kept.append(Example(sim.inputs, sim.n_ticks, sim.truth))
        runs = (
            ("search", kept, None),
            ("bayes", [kept[-1]], post["bayes"]),
            ("bayes_noisy", [Example(sim.inputs, sim.n_ticks, noisy)], post["bayes_noisy"]),
        )
        for algo, examples, prior in runs:
            method: Method = "search" if algo == "search" else "bayes"
            reused = engine.reused_seconds
            outcome = repair(  # the paper's Alg. 2 and 3: the mode, not our expected overlap
                program, examples, method=method, current=current[algo], prior=prior,
                engine=engine, decision="map",
            )
            current[algo] = outcome.holes
            if method == "bayes":
                post[algo] = outcome.posterior
            out[algo]["index"].append(outcome.index)
            # as if alone: the grid runs it was served from the shared engine count too
            out[algo]["seconds"].append(outcome.seconds + engine.reused_seconds - reused)
    return out


def _initial_index(task: str) -> int:
    """The grid index of the sketch's initial holes."""
    program = load(task)
    engine = VectorizedEngine(program)
    index = engine.grid.index_of(program.initial_holes())
    if index is None:
        raise UsageError(f"{task}: the initial holes are not a grid point")
    return index


def run(
    config: Config, executor: Executor | None = None, progress: bool = False
) -> dict[str, Any]:
    """Run the whole experiment; returns the ``results.json`` structure."""
    test_seeds = {
        t: [config.seed * 1_000_003 + 10_000 + i for i in range(config.test_traces)]
        for t in config.tasks
    }
    jobs: list[Any] = [partial(_test_overlap, t, test_seeds[t], config.sensors)
                       for t in config.tasks]
    jobs += [
        partial(one_run, t, config.iterations, config.seed * 7919 + r, config.sensors)
        for t in config.tasks
        for r in range(config.runs)
    ]
    done = run_jobs(jobs, executor, progress, desc="simulation")
    test = dict(zip(config.tasks, done[: len(config.tasks)], strict=True))
    runs: dict[str, list[dict[str, Any]]] = {
        t: done[len(config.tasks) + k * config.runs : len(config.tasks) + (k + 1) * config.runs]
        for k, t in enumerate(config.tasks)
    }
    results: dict[str, Any] = {"experiment": "simulation", "config": config_json(config),
                               "tasks": {}}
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


def table(results: dict[str, Any]) -> str:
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
    """A claim's verdict cell."""
    return "(meets)" if flag else "(short)"


def _iterations(results: dict[str, Any]) -> int:
    """The iterations each run made."""
    first = next(iter(results["tasks"].values()))
    return len(first["bayes"]["overlap_mean"])


def figures(results: dict[str, Any]) -> dict[str, Figure]:
    """Fig. 5's panels by file stem: overlap vs iteration, compute time vs iteration,
    clean vs noisy."""
    plt = pyplot()
    figs = {}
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
        figs[f"fig5_{name}"] = fig
    return figs
