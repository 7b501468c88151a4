"""Credit assignment against the fixed window W (issue #15 item 5a), on Fig. 5's measure.

Per task: a fixed set of open-loop test traces (the Fig. 5 test set,
:func:`sortsketch.experiments.simulation.test_overlap`); per run, one simulated
person of the task's bundled scenario interacts in the closed loop with the
sketch, from its initial holes (which miss transitions), ``iterations`` times;
after each interaction the taps become the desired trace by a *feedback model*
and the holes are Bayes-repaired (the posterior is the next prior). Models:
Alg. 1 with each window of :data:`WINDOWS_MS` (``window 2000`` is today's
default), and credit assignment (:mod:`sortsketch.repair.credit`) with the
delay prior refined across the person's sessions (``credit``), learned from
all of them and every session re-read with it (``credit re-read``, the joint
inference of holes and delays in two stages: :func:`reread_repair`), or kept
broad (``credit fixed``).
Every model sees the same person (the same seed); the interactions differ as
the robots do. Measured per iteration: the repaired holes' mean overlap on the
test traces; per person too, so that models are compared person by person.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.errors import UsageError
from sortsketch.experiments import common
from sortsketch.experiments.common import config_json, pyplot, run_jobs
from sortsketch.repair import Example
from sortsketch.repair.credit import DelayPrior, credit_correction
from sortsketch.repair.decision import Decision, check_decision
from sortsketch.repair.evidence import Evidence, evidence_of, refine_delays
from sortsketch.repair.exhaustive import engine_for
from sortsketch.repair.outcome import Outcome
from sortsketch.repair.pipeline import repair
from sortsketch.repair.speech import (
    SPEECH_MODELS,
    Speech,
    check_speech,
    durations_of,
    speaker_for,
    speaks,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from sortsketch.engine.vectorized import VectorizedEngine
    from sortsketch.language import Program
    from sortsketch.language.ast import Value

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
    speech: str = field(default="recorded", metadata={
        "help": "how re-run candidates hear sayFinished (sketches that hear it): as "
                "recorded, or from their own speech", "choices": SPEECH_MODELS})
    decision: str = common.decision_field()

    def __post_init__(self) -> None:
        """Refuse unknown tasks and people (a one-line :class:`UsageError`)."""
        object.__setattr__(self, "tasks", common.check_tasks("credit", self.tasks, TASKS))
        bad = [c for c in self.people if c not in PEOPLE] or ([] if self.people else ["(none)"])
        if bad:
            raise UsageError(f"experiment credit: unknown people '{bad[0]}' "
                             f"(people: {', '.join(PEOPLE)})")
        object.__setattr__(self, "people", tuple(self.people))
        check_speech(self.speech)
        check_decision(self.decision)


def quick(config: Config) -> Config:
    """A run small enough for CI: two people of the first kind, two sessions, four test
    traces."""
    return replace(config, runs=2, iterations=2, test_traces=4, people=config.people[:1])


def models() -> list[str]:
    """The feedback models compared, by name: ``window MS`` for each window; ``credit``
    (each session read with the delays refined from the sessions before), ``credit
    re-read`` (every session re-read with the delays learned from all of them,
    :func:`reread_repair`) and ``credit fixed`` (the broad delay prior throughout)."""
    return [f"window {w}" for w in WINDOWS_MS] + ["credit", "credit re-read", "credit fixed"]


def test_overlap(task: str, seeds: list[int], speech: Speech = "recorded") -> list[float]:
    """Every grid point's mean overlap on the open-loop test traces (Fig. 5's measure).

    ``speech="model"``: each point runs hearing its own speech, timed as the test
    trace's reference robot spoke (:mod:`sortsketch.repair.speech`), as a deployed robot
    would hear it, instead of the reference robot's ``sayFinished``.
    """
    from sortsketch.simulation.humans import simulate, sketch_for
    from sortsketch.simulation.scenario import bundled_scenario

    program = sketch_for(task)
    speaker = speaker_for(program) if speech == "model" else None
    engine = engine_for(speaker.program if speaker else program)
    reference = program.bind(bundled_scenario(task, program).reference)
    total = np.zeros(engine.grid.size)
    for seed in seeds:
        sim = simulate(task, np.random.default_rng(seed))
        inputs = sim.inputs
        if speaker is not None:
            durations = durations_of(program, speaker, inputs, sim.n_ticks, reference)
            inputs = speaker.inputs(inputs, durations)
        total += engine.run(inputs, sim.n_ticks).overlap(sim.truth)
    return (total / len(seeds)).tolist()


def one_run(task: str, model: str, iterations: int, seed: int,
            people: str = "plain", speech: Speech = "recorded",
            decision: Decision = "map") -> dict[str, Any]:
    """One person's sessions under one feedback model: per iteration the repaired holes'
    grid index, the taps, and (credit) the median of the delays the session was read with,
    in ms. ``speech="model"`` re-runs candidates with their own speech where the sketch
    hears it (:mod:`sortsketch.repair.speech`); ``decision`` chooses the holes each
    repair runs (:mod:`sortsketch.repair.decision`, at its default sharpness)."""
    from sortsketch.simulation.behaviours import with_behaviours
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    program = sketch_for(task)
    scenario = with_behaviours(bundled_scenario(task, program), program, PEOPLE[people])
    rng = np.random.default_rng(seed)
    holes = program.initial_holes()
    posterior = None
    delays = DelayPrior.broad(program.tick_ms)
    credit = model.startswith("credit")
    window = 0.0 if credit else float(model.split()[1])
    # Re-reading scores each session's inputs once per stage and session: keep their runs.
    reread = model == "credit re-read"
    speech = speech if speaks(program) else "recorded"
    scoring = speaker_for(program).program if speech == "model" else program
    engine = common.TraceMemoEngine(scoring) if reread else engine_for(scoring)
    out: dict[str, Any] = {"index": [], "taps": [], "median_delay_ms": []}
    sessions: list[Evidence] = []
    for i in range(iterations):
        user = SimulatedUser(scenario, rng, program.tick_ms, program=program)
        run = run_closed_loop(program, user, holes)
        evidence = evidence_of(
            program, run.inputs, run.n_ticks, label=f"{task} {i + 1}", states=run.states,
            holes=holes, window_ms=window, feedback_model="credit" if credit else "window",
            delays=delays, speech=speech,
        )
        if credit:
            out["median_delay_ms"].append(delays.median_ms())
        if reread:
            sessions.append(evidence)
            outcome, delays = reread_repair(program, sessions, holes, engine, scoring,
                                            decision=decision)
        else:
            outcome = repair(program, [evidence.example], current=holes, prior=posterior,
                             engine=engine, decision=decision)
            posterior = outcome.posterior
            if model == "credit" and outcome.verdict != "nothing to repair":
                delays = refine_delays(scoring, [evidence], outcome.holes, delays)
        holes = outcome.holes
        out["index"].append(outcome.index)
        out["taps"].append(run.taps)
    return out


def read_with(program: Program, sessions: Sequence[Evidence], delays: DelayPrior
              ) -> list[Example]:
    """Every session's taps read by credit assignment with ``delays``: one example each,
    on the session's own scoring inputs (the same object, so a memoising engine runs it
    once)."""
    examples = []
    for e in sessions:
        soft = credit_correction(program.states, e.recorded, e.feedback, delays.probs)
        likely = [program.states[k] for k in np.argmax(soft, axis=1).tolist()]
        examples.append(Example(e.example.inputs, e.example.n_ticks, likely, soft, e.recorded))
    return examples


def reread_repair(program: Program, sessions: Sequence[Evidence], holes: Mapping[str, Value],
                  engine: VectorizedEngine, scoring: Program | None = None,
                  decision: Decision = "map") -> tuple[Outcome, DelayPrior]:
    """Holes and delays inferred together, in two stages: every session so far read with
    the broad prior and Bayes-repaired from the holes' prior; the delays those holes
    explain the taps with (the broad prior updated by them); every session re-read with
    those delays and repaired again. The outcome and the delays.

    Why re-read: the taps that pin their delay down (the inputs change once, and the
    broad prior asks for earlier than that) teach the delays that the other taps are
    then read with, the first session's included. Why not iterate to a fixed point:
    each round's holes teach the next round's delays, and a later program explains
    shorter delays, which favour later programs (tried without the floor: plain
    storytelling 0.937 at the last session, one person's delays drifting to 0.7 s).
    ``scoring`` is the sketch ``engine`` runs (default ``program``; the speaking sketch of
    :mod:`sortsketch.repair.speech`), which reads the delays off the repaired holes.
    """
    broad = DelayPrior.broad(program.tick_ms)
    first = repair(program, read_with(program, sessions, broad), current=holes, engine=engine,
                   decision=decision)
    delays = refine_delays(scoring or program, sessions, first.holes, broad)
    again = repair(program, read_with(program, sessions, delays), current=holes, engine=engine,
                   decision=decision)
    return again, delays


def run(config: Config, executor: Executor | None = None, progress: bool = False) -> dict[str, Any]:
    """Run the comparison; the ``results.json`` structure."""
    names = models()
    from sortsketch.simulation.humans import sketch_for

    seeds = [config.seed * 1_000_003 + 10_000 + i for i in range(config.test_traces)]
    speaking = [t for t in config.tasks if speaks(sketch_for(t))]
    test_jobs = [partial(test_overlap, t, seeds) for t in config.tasks]
    test_jobs += [partial(test_overlap, t, seeds, "model") for t in speaking]
    keys = [(c, t, m, r) for c in config.people for t in config.tasks for m in names
            for r in range(config.runs)]
    run_calls = [partial(one_run, t, m, config.iterations, config.seed * 7919 + r, c,
                         config.speech, config.decision)  # type: ignore[arg-type]
                 for c, t, m, r in keys]
    jobs: list[Callable[[], Any]] = [*test_jobs, *run_calls]
    done: list[Any] = run_jobs(jobs, executor, progress, desc="experiment credit")
    tests = dict(zip(config.tasks, done[: len(config.tasks)], strict=True))
    own_tests = dict(zip(speaking, done[len(config.tasks): len(test_jobs)], strict=True))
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
                per[m]["overlap_runs"] = [[float(test[i]) for i in r["index"]] for r in got]
                if m.startswith("credit"):
                    per[m]["median_delay_ms"] = [r["median_delay_ms"] for r in got]
                if t in own_tests:
                    own = np.asarray(own_tests[t])
                    per[m]["own_speech"] = common.session_summary(own, got)
                    per[m]["own_speech"]["overlap_runs"] = [
                        [float(own[i]) for i in r["index"]] for r in got]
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
    lines += ["", *_against_windows(results, lambda per: per)]
    if any("own_speech" in per[names[0]] for tasks in results["people"].values()
           for per in tasks.values()):
        lines += ["", "The same runs held out with each robot hearing its own speech "
                  "(`sortsketch.repair.speech`, timed as the test trace's reference robot "
                  "spoke):", "",
                  *_against_windows(results, lambda per: {m: r.get("own_speech", {})
                                                          for m, r in per.items()})]
    lines += ["", "Cells: mean ± SD over the runs of the repaired holes' mean overlap on the "
              "open-loop test traces (Fig. 5's measure), after each closed-loop session. "
              "Summary: first → last iteration; the best fixed W has the highest "
              "last-iteration overlap (chosen after the fact, on these runs); the last "
              "columns are the last session's difference from it per person (the same "
              "person and first session under every model), mean ± standard error."]
    return "\n".join(lines) + "\n"


def _against_windows(results: dict[str, Any],
                     measure: Callable[[dict[str, Any]], dict[str, Any]]) -> list[str]:
    """The table of credit against W = 2 s and the best fixed W, on ``measure`` (a task's
    models to the summaries compared), for the tasks that have it."""
    names = results["models"]
    credits = [m for m in names if m.startswith("credit")]
    lines = ["| people | task | W = 2 s | best fixed W | " + " | ".join(credits) + " | "
             + " | ".join(f"{m} − best W" for m in credits) + " |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in credits * 2) + " |"]

    def pair(r: dict[str, Any]) -> str:
        return f"{r['overlap_mean'][0]:.3f} → {r['overlap_mean'][-1]:.3f}"

    for c, tasks in results["people"].items():
        for task, raw in tasks.items():
            per = measure(raw)
            if any("overlap_runs" not in per[m] for m in names):
                continue  # a task without this measure
            best = best_window(per, names)
            lines.append(
                f"| {c} | {task} | {pair(per['window 2000'])} | "
                f"{best.replace('window ', 'W = ')} ms: {pair(per[best])} | "
                + " | ".join(pair(per[m]) for m in credits) + " | "
                + " | ".join(paired_gap(per[m], per[best]) for m in credits) + " |"
            )
    return lines


def paired_gap(model: dict[str, Any], best: dict[str, Any]) -> str:
    """``model`` minus ``best`` at the last session, person by person: ``mean ± SE``
    (just the mean with one person)."""
    diff = np.array([a[-1] - b[-1] for a, b in
                     zip(model["overlap_runs"], best["overlap_runs"], strict=True)])
    if len(diff) < 2:
        return f"{diff.mean():+.3f}"
    return f"{diff.mean():+.3f} ± {diff.std(ddof=1) / np.sqrt(len(diff)):.3f}"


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
