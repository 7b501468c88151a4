"""Robustness to wrong feedback (issue #15 item 5b): repair when people miss or mistake taps.

Per task: the Fig. 5 test set (open-loop test traces,
:func:`sortsketch.experiments.credit.test_overlap`); per run, one simulated
person of the task's bundled scenario interacts with the sketch in the closed
loop, from its initial holes (which miss transitions), ``iterations`` times,
Bayes-repaired after each interaction from the implicit correction of its taps
(as ``sortsketch session`` does). The person errs at a *level* ``p``: with
probability ``p`` a due tap is not made (``miss``: they try again later),
or the other button is tapped (``wrong``), or each of both at ``p / 2``
(``both``): the scenario's ``[feedback] miss`` and ``wrong``. Each condition is
repaired on the same people (the same seeds) in each *arm*: with the paper's
likelihood (ε = 0) and with the feedback-error likelihood at ``feedback_error``
(:mod:`sortsketch.repair.robust`), each with every feedback model of
``feedback_models`` (Alg. 1's window, or credit assignment's delay
distribution, :mod:`sortsketch.repair.credit`, refined across the person's
sessions as ``session`` does) and every decision of ``decisions`` (the
posterior's mode, or the holes of highest expected overlap,
:mod:`sortsketch.repair.decision`); the interactions differ as the robots do.

Measured per iteration: the repaired holes' mean overlap on the test traces,
and the taps the person made. The bar (issue #15): at 20 % the final overlap
within 3 points of clean feedback. Because every condition has the same
people (seeds), the gap to clean is measured per person (paired), and its
standard error says whether the people are enough to tell a gap from noise.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.errors import UsageError
from sortsketch.experiments import common
from sortsketch.experiments.common import config_json, pyplot, run_jobs
from sortsketch.repair.credit import DelayPrior
from sortsketch.repair.decision import (
    DECISIONS,
    MAX_SHARPNESS,
    SHARPNESS_DEFAULT,
    check_decision,
    check_sharpness,
)
from sortsketch.repair.evidence import evidence_of, refine_delays
from sortsketch.repair.exhaustive import engine_for
from sortsketch.repair.pipeline import repair
from sortsketch.repair.posterior import check_feedback_error

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TASKS = ("storytelling", "neck", "qa")

FEEDBACK_MODELS = ("window", "credit")
"""How taps are read: Alg. 1's fixed window W, or credit assignment's delay distribution."""

KINDS = ("miss", "wrong", "both")
"""How the person errs: misses taps, taps the other button, or each at half the level."""

BAR_LEVEL = 0.2
BAR_POINTS = 0.03
"""Issue #15's bar: at 20 % of taps missed or wrong, within 3 points of clean feedback."""


@dataclass(frozen=True)
class Config:
    """The robustness table's setup: ``runs`` people per task and condition."""

    tasks: tuple[str, ...] = field(default=TASKS, metadata={"help": "storytelling neck qa"})
    levels: tuple[float, ...] = field(
        default=(0.1, 0.2, 0.3),
        metadata={"help": "error levels besides clean (0 excluded)", "low": 0.0, "high": 1.0},
    )
    kinds: tuple[str, ...] = field(default=("both",), metadata={
        "help": "how the person errs: miss, wrong, or both (each at half the level)",
        "choices": KINDS})
    feedback_error: float = field(
        default=0.2,
        metadata={"help": "ε of the robust arm (the paper's arm has 0)", "low": 0.0,
                  "high": 0.99},
    )
    feedback_models: tuple[str, ...] = field(default=("window",), metadata={
        "help": "how taps are read, each an arm with each ε: window (Alg. 1, W = 2 s) or "
                "credit (a delay distribution refined across sessions)",
        "choices": FEEDBACK_MODELS})
    decisions: tuple[str, ...] = field(default=("map",), metadata={
        "help": "which holes each repair runs, each an arm: map (the posterior's mode, the "
                "paper's) or expected (the highest expected overlap)",
        "choices": DECISIONS})
    sharpness: float = field(default=SHARPNESS_DEFAULT, metadata={
        "help": "the expected decision's sharpness β (each trace counts as β observations)",
        "low": 0.0, "high": MAX_SHARPNESS})
    runs: int = field(default=8, metadata={"help": "simulated people per task and condition"})
    iterations: int = field(default=5, metadata={"help": "sessions per person"})
    test_traces: int = field(default=30, metadata={"help": "open-loop test traces per task"})
    seed: int = 0

    def __post_init__(self) -> None:
        """Refuse bad values with a one-line :class:`~sortsketch.errors.UsageError`."""
        object.__setattr__(self, "tasks", common.check_tasks("robustness", self.tasks, TASKS))
        bad = [k for k in self.kinds if k not in KINDS]
        if bad or not self.kinds:
            raise UsageError(
                f"experiment robustness: unknown kind '{(bad or [''])[0][:40]}' "
                f"(kinds: {', '.join(KINDS)})"
            )
        bad = [m for m in self.feedback_models if m not in FEEDBACK_MODELS]
        if bad or not self.feedback_models:
            raise UsageError(
                f"experiment robustness: unknown feedback model '{(bad or [''])[0][:40]}' "
                f"(models: {', '.join(FEEDBACK_MODELS)})"
            )
        bad = [d for d in self.decisions if d not in DECISIONS]
        if bad or not self.decisions:
            raise UsageError(
                f"experiment robustness: unknown decision '{(bad or [''])[0][:40]}' "
                f"(decisions: {', '.join(DECISIONS)})"
            )
        check_sharpness(self.sharpness)
        for level in self.levels:
            if isinstance(level, bool) or not isinstance(level, int | float) or not (
                0 < level <= 1
            ):
                raise UsageError(
                    f"experiment robustness: an error level must be in (0, 1], not {level!r}"
                )
        check_feedback_error(self.feedback_error)


def quick(config: Config) -> Config:
    """A run small enough for CI: the first task and kind at 20 %, two people, two
    sessions, four test traces."""
    return replace(config, tasks=config.tasks[:1], levels=(BAR_LEVEL,),
                   kinds=config.kinds[:1], runs=2, iterations=2, test_traces=4)


def conditions(config: Config) -> list[tuple[str, float]]:
    """``(kind, level)`` per condition, clean first (``("clean", 0.0)``)."""
    return [("clean", 0.0)] + [(k, float(p)) for p in config.levels for k in config.kinds]


def condition_name(kind: str, level: float) -> str:
    """``clean``, or ``wrong 20%`` and the like."""
    return "clean" if kind == "clean" else f"{kind} {level * 100:g}%"


def feedback_rates(kind: str, level: float) -> tuple[float, float]:
    """``(miss, wrong)`` of the person for a condition."""
    return {
        "clean": (0.0, 0.0),
        "miss": (level, 0.0),
        "wrong": (0.0, level),
        "both": (level / 2, level / 2),
    }[kind]


def one_run(
    task: str, kind: str, level: float, feedback_error: float, iterations: int, seed: int,
    feedback_model: str = "window", decision: str = "map", sharpness: float = SHARPNESS_DEFAULT,
) -> dict[str, Any]:
    """One person's sessions in one condition, repaired with error rate ``feedback_error``,
    taps read by ``feedback_model`` (credit: the delay prior refined after each
    repair, as ``session`` does) and the holes chosen by ``decision`` (at β =
    ``sharpness``): per iteration the repaired holes' grid index and the taps made."""
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    program = sketch_for(task)
    engine = engine_for(program)
    rng = np.random.default_rng(seed)
    miss, wrong = feedback_rates(kind, level)
    scenario = replace(bundled_scenario(task, program), miss=miss, wrong=wrong)
    holes = program.initial_holes()
    posterior = None
    delays = DelayPrior.broad(program.tick_ms)
    credit = feedback_model == "credit"
    out: dict[str, Any] = {"index": [], "taps": []}
    for i in range(iterations):
        user = SimulatedUser(scenario, rng, program.tick_ms, program=program)
        run = run_closed_loop(program, user, holes)
        evidence = evidence_of(program, run.inputs, run.n_ticks, label=f"{task} {i + 1}",
                               states=run.states, holes=holes,
                               feedback_model="credit" if credit else "window", delays=delays)
        outcome = repair(program, [evidence.example], current=holes, prior=posterior,
                         engine=engine, feedback_error=feedback_error,
                         decision=check_decision(decision), sharpness=sharpness)
        posterior, holes = outcome.posterior, outcome.holes
        if credit and outcome.verdict != "nothing to repair":
            delays = refine_delays(program, [evidence], holes, delays)
        out["index"].append(outcome.index)
        out["taps"].append(run.taps)
    return out


def arms(config: Config) -> list[tuple[float, str, str]]:
    """The arms ``(ε, feedback model, decision)``: the paper's ε = 0, and ``feedback_error``
    if not 0, each with every feedback model and every decision."""
    eps = [0.0] if config.feedback_error == 0 else [0.0, float(config.feedback_error)]
    return [(e, m, d) for d in config.decisions for m in config.feedback_models for e in eps]


def arm_name(feedback_error: float, feedback_model: str, decision: str = "map") -> str:
    """``eps=0`` and the like for the window and the MAP, ``eps=0.2 credit`` for credit
    assignment, ``eps=0 expected`` for the expected-overlap decision."""
    return (f"eps={feedback_error:g}" + ("" if feedback_model == "window" else f" {feedback_model}")
            + ("" if decision == "map" else f" {decision}"))


def paired_gap(test: np.ndarray, clean: Sequence[dict[str, Any]],
               other: Sequence[dict[str, Any]]) -> dict[str, float]:
    """The final test overlap's gap to clean feedback, person by person (the same seeds).

    Args:
        test: ``(n_points,)`` the test overlap of every grid point.
        clean, other: the runs of one arm, clean and in one condition, person ``r``
            at position ``r`` of both.

    Returns:
        ``gap_mean`` (mean over people of other − clean) and ``gap_se`` (its standard
        error, the SD of the differences over sqrt(n), 0 for one person).
    """
    if len(clean) != len(other):
        raise ValueError(f"{len(clean)} clean runs against {len(other)}")
    diffs = np.array([test[o["index"][-1]] - test[c["index"][-1]]
                      for c, o in zip(clean, other, strict=True)], dtype=np.float64)
    se = float(diffs.std(ddof=1) / np.sqrt(len(diffs))) if len(diffs) > 1 else 0.0
    return {"gap_mean": float(diffs.mean()), "gap_se": se}


def run(config: Config, executor: Executor | None = None, progress: bool = False) -> dict[str, Any]:
    """Run the table; the ``results.json`` structure (per task, arm and condition: mean and
    SD of the test overlap and the mean taps per iteration)."""
    from sortsketch.experiments.credit import test_overlap

    conds = conditions(config)
    eps_arms = arms(config)
    test_jobs = [
        partial(test_overlap, t, [config.seed * 1_000_003 + 10_000 + i
                                  for i in range(config.test_traces)])
        for t in config.tasks
    ]
    keys = [(t, e, c, r) for t in config.tasks for e in eps_arms for c in conds
            for r in range(config.runs)]
    calls = [partial(one_run, t, c[0], c[1], e[0], config.iterations, config.seed * 7919 + r,
                     e[1], e[2], config.sharpness) for t, e, c, r in keys]
    jobs: list[Callable[[], Any]] = [*test_jobs, *calls]
    done: list[Any] = run_jobs(jobs, executor, progress, desc="experiment robustness")
    tests = dict(zip(config.tasks, done[: len(test_jobs)], strict=True))
    runs: dict[tuple[str, tuple[float, str, str], str], list[dict[str, Any]]] = {}
    for (t, e, c, _), result in zip(keys, done[len(test_jobs):], strict=True):
        runs.setdefault((t, e, condition_name(*c)), []).append(result)
    names = [condition_name(*c) for c in conds]
    results: dict[str, Any] = {
        "experiment": "robustness", "config": config_json(config), "conditions": names,
        "arms": [arm_name(*e) for e in eps_arms], "tasks": {},
    }
    for t in config.tasks:
        test = np.asarray(tests[t])
        per: dict[str, Any] = {}
        for e in eps_arms:
            arm: dict[str, Any] = {}
            for name in names:
                arm[name] = common.session_summary(test, runs[(t, e, name)])
                arm[name].update(paired_gap(test, runs[(t, e, "clean")], runs[(t, e, name)]))
            per[arm_name(*e)] = arm
        results["tasks"][t] = per
    return results


def verdict(gap: float, se: float) -> str:
    """``meets`` or ``short`` of the bar (a mean gap to clean of at least −3 points), and
    ``, within noise`` when the bar lies within two standard errors of the gap (the people
    are too few to tell)."""
    word = "meets" if gap >= -BAR_POINTS else "short"
    return word + (", within noise" if abs(gap + BAR_POINTS) < 2 * se else "")


def table(results: dict[str, Any]) -> str:
    """Per task and condition, each arm's final overlap (± SD, gap to clean) and the taps
    per iteration; then the issue's bar at 20 %."""
    names: list[str] = results["conditions"]
    arm_names: list[str] = results["arms"]
    lines = [
        "| task | person | " + " | ".join(f"{a}: final overlap (vs clean)" for a in arm_names)
        + " | " + " | ".join(f"{a}: taps per iteration" for a in arm_names) + " |",
        "| --- | --- | " + " | ".join("---" for _ in arm_names * 2) + " |",
    ]
    for task, per in results["tasks"].items():
        for name in names:
            cells, taps = [], []
            for a in arm_names:
                r = per[a][name]
                final = r["overlap_mean"][-1]
                gap = "" if name == "clean" else f" ({r['gap_mean']:+.3f} ± {r['gap_se']:.3f})"
                cells.append(f"{final:.3f} ± {r['overlap_sd'][-1]:.3f}{gap}")
                taps.append(", ".join(f"{x:.1f}" for x in r["taps_mean"]))
            lines.append(f"| {task} | {name} | " + " | ".join(cells) + " | "
                         + " | ".join(taps) + " |")
    bar = [n for n in names if n.endswith(f" {BAR_LEVEL * 100:g}%")]
    if bar:
        lines += ["", f"At {BAR_LEVEL * 100:g} % (the bar: within {BAR_POINTS * 100:g} points "
                  "of clean feedback, final iteration):", "",
                  "| task | person | " + " | ".join(arm_names) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in arm_names) + " |"]
        for task, per in results["tasks"].items():
            for name in bar:
                cells = []
                for a in arm_names:
                    r = per[a][name]
                    cells.append(f"{r['gap_mean']:+.3f} ± {r['gap_se']:.3f} "
                                 f"({verdict(r['gap_mean'], r['gap_se'])})")
                lines.append(f"| {task} | {name} | " + " | ".join(cells) + " |")
    n = results["config"]["runs"]
    lines += ["", f"Cells: mean ± SD over {n} simulated people of the repaired holes' mean "
              "overlap on the open-loop test traces (Fig. 5's measure) after the last "
              "closed-loop session; in brackets the difference to clean feedback in the same "
              "arm, person by person (the same people), ± its standard error. Taps: the person's taps in each session (mean). eps=0: the paper's "
              "likelihood; eps>0: the feedback-error likelihood (sortsketch.repair.robust); credit: taps "
              "read by credit assignment (sortsketch.repair.credit) instead of Alg. 1's window; "
              "expected: the holes of highest expected overlap under the posterior "
              f"(sharpness {results['config'].get('sharpness', SHARPNESS_DEFAULT):g}) instead of its mode "
              "(sortsketch.repair.decision). "
              "'within noise': the bar lies within two standard errors of the gap."]
    return "\n".join(lines) + "\n"


def figures(results: dict[str, Any]) -> dict[str, Figure]:
    """``robustness.png``: final test overlap per condition and arm, one panel per task."""
    names: list[str] = results["conditions"]

    def panel(ax: Any, per: dict[str, Any], arm: str, at: np.ndarray, k: int) -> None:
        means = [per[arm][n]["overlap_mean"][-1] for n in names]
        sds = [per[arm][n]["overlap_sd"][-1] for n in names]
        ax.bar(at, means, 0.8 / len(results["arms"]), yerr=sds, capsize=2, label=arm,
               color=f"C{k}")

    def finish(ax: Any, per: dict[str, Any]) -> None:
        ax.axhline(per[results["arms"][0]]["clean"]["overlap_mean"][-1] - BAR_POINTS,
                   color="0.5", linestyle=":", label="clean - 3 points")
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("final test overlap")

    fig = _per_task(results, names, panel, finish)
    return {"robustness": fig, "robustness_gap": gap_figure(results)}


def gap_figure(results: dict[str, Any]) -> Figure:
    """``robustness_gap.png``: each condition's gap to clean feedback (paired, person by
    person) with two standard errors, per arm, one panel per task; the bar at −3 points."""
    names = [n for n in results["conditions"] if n != "clean"]

    def panel(ax: Any, per: dict[str, Any], arm: str, at: np.ndarray, k: int) -> None:
        gaps = [per[arm][n]["gap_mean"] for n in names]
        errs = [2 * per[arm][n]["gap_se"] for n in names]
        ax.errorbar(at, gaps, yerr=errs, fmt="o", capsize=3, color=f"C{k}",
                    label=f"{arm} (± 2 SE)")

    def finish(ax: Any, per: dict[str, Any]) -> None:
        ax.axhline(-BAR_POINTS, color="0.5", linestyle=":", label="the bar (-3 points)")
        ax.axhline(0, color="0.8", linewidth=0.8)
        ax.set_ylabel("final test overlap - clean's")

    return _per_task(results, names, panel, finish)


def _per_task(
    results: dict[str, Any],
    names: list[str],
    panel: Callable[[Any, dict[str, Any], str, np.ndarray, int], None],
    finish: Callable[[Any, dict[str, Any]], None],
) -> Figure:
    """One panel per task, the conditions ``names`` along x, each arm drawn by ``panel``
    (axes, the task's results, the arm, its x positions, its index) side by side, then
    ``finish`` (axes, the task's results) before the shared ticks, title and legend."""
    plt = pyplot()
    tasks = list(results["tasks"])
    arm_names: list[str] = results["arms"]
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    width = 0.8 / len(arm_names)
    x = np.arange(len(names))
    for ax, task in zip(axes[0], tasks, strict=True):
        per = results["tasks"][task]
        for k, arm in enumerate(arm_names):
            panel(ax, per, arm, x + (k - (len(arm_names) - 1) / 2) * width, k)
        finish(ax, per)
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=45, fontsize=8, ha="right")
        ax.set_title(task)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig

