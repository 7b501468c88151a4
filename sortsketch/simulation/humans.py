"""Open-loop simulation (paper Sec. IV-B): a scenario's person with a well-behaved robot, no taps.

The Fig. 5 experiment needs traces with a known ground truth: sensor inputs and,
per tick, the state the robot should be in. :func:`simulate` gets them from the
one generic simulator (:class:`~sortsketch.simulation.user.SimulatedUser`): the
scenario's person interacts with the sketch running the scenario's
``[reference]`` holes (a robot inside the holes' best region), with their taps
turned off; the inputs are what the sensors read and the robot's speaker
reported, the truth is what the person wanted on each tick. The scenario's
``[open_loop]`` table, if it has one, sets up these runs as the paper did: a
stop rule (after 5 / 6 / 6 changes of the truth, 1 s later) and the paper's
timing (sentences of U(2.2, 3.2) s, at most two pauses of the story, a rest
of U(1.5, 6.5) s before each neck instruction, question prompts of
U(1.5, 2.5) s), without changing the closed-loop sessions. Nothing here is
specific to a task: the three bundled tasks are their bundled scenarios
(``sortsketch/scenarios/*.toml``).

The open-loop simulator draws sensor values as the paper's does by default
(``sensors="paper"``: per intention, no speech pauses or dropouts, which the
paper does not describe); ``sensors="realistic"`` keeps the scenario's pauses,
dropouts, room and leaving the camera's view, our own harder benchmark.

No taps are generated: in open loop the corrections come from the ground
truth (exactly, or jittered with :func:`noisy_truth`, the paper's noisy
corrections). All randomness comes from the ``np.random.Generator`` passed in,
so a seed fixes the whole simulation.

The bundled scenarios' sensor model (degrees and the microphone driver's dB
scale, about SPL - 120): yaw ``U(-10, 10)`` while looking, ``±U(30, 80)`` while
looking away (the side fixed per episode); voice ``U(-90, -75)`` when quiet,
``U(-65, -45)`` when speaking, with (``sensors="realistic"`` only) pauses of
``U(100, 400)`` ms started with probability 0.1 per voiced tick; tilt ``U(-5, 5)`` upright, ``U(-40, -15)`` /
``U(15, 40)`` to the left / right. The gaps between the conditions make the
holes identifiable: an angle threshold between 10 and 30 degrees, a voice
threshold between -75 and -65 dB, a tilt threshold between 5 and 15 degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from sortsketch.errors import UsageError
from sortsketch.language import Program, load
from sortsketch.traces.recording import RecordingWriter

__all__ = [
    "TASKS",
    "Simulation",
    "noisy_truth",
    "simulate",
    "simulate_scenario",
    "sketch_for",
    "truth_changes",
    "write_simulation",
]

TASKS: tuple[str, ...] = ("storytelling", "neck", "qa")


@dataclass(frozen=True, eq=False)
class Simulation:
    """One simulated open-loop interaction.

    Attributes:
        task: the sketch's name.
        tick_ms: the tick the inputs are sampled at.
        n_ticks: ``T``.
        inputs: the sketch's inputs, name -> shape ``(n_ticks,)``; float64 for
            numbers, bool for events (taps are all false).
        truth: the ground-truth state per tick, ``len(truth) == n_ticks``.
        intentions: ``(time_ms, intention)`` at each change of intention,
            starting at 0; times are multiples of ``tick_ms``.
        sensors: the sensor model the inputs were drawn with (``paper`` or
            ``realistic``, see :func:`simulate_scenario`).
    """

    task: str
    tick_ms: float
    n_ticks: int
    inputs: dict[str, np.ndarray]
    truth: list[str]
    intentions: list[tuple[float, str]]
    sensors: str = "paper"


@cache
def sketch_for(task: str) -> Program:
    """The bundled sketch a task simulates (parsed once per process).

    Raises:
        UsageError: not one of :data:`TASKS`.
    """
    if task not in TASKS:
        raise UsageError(f"unknown task '{task}' (tasks: {', '.join(TASKS)})")
    return load(task)


@cache
def _bundled(task: str) -> object:
    from sortsketch.simulation.scenario import bundled_scenario

    return bundled_scenario(task, sketch_for(task))


def simulate_scenario(
    program: Program, scenario: object, rng: np.random.Generator, tick_ms: float | None = None,
    sensors: str = "paper",
) -> Simulation:
    """Simulate one open-loop interaction of ``scenario``'s person with ``program``
    running the scenario's reference holes (taps off), with its ``[open_loop]``
    settings (:attr:`~sortsketch.simulation.scenario.Scenario.open_loop`) if it has any.

    ``sensors``: ``"paper"`` (the default: values drawn per intention as the
    paper's simulator does, Sec. IV-B) or ``"realistic"`` (the scenario's
    speech pauses, missing readings, room and leaving the camera's view too);
    see :func:`~sortsketch.simulation.scenario.with_sensor_model`.

    Raises:
        UsageError: a non-positive tick, an unknown sensor model, or a scenario for
            another sketch.
    """
    from sortsketch.simulation.scenario import Scenario
    from sortsketch.simulation.user import SimulatedUser, run_closed_loop

    assert isinstance(scenario, Scenario)
    tick = program.tick_ms if tick_ms is None else tick_ms
    if not tick > 0 or not math.isfinite(tick):
        raise UsageError(f"the tick must be a positive number of ms, got {tick}")
    person = scenario.open_loop or scenario
    user = SimulatedUser(person, rng, tick, program=program, taps=False, sensors=sensors)
    run = run_closed_loop(program, user, program.bind(scenario.reference))
    return Simulation(program.name, float(tick), run.n_ticks, run.inputs, run.truth,
                      run.intentions, sensors)


def simulate(
    task: str, rng: np.random.Generator, tick_ms: float = 100, sensors: str = "paper"
) -> Simulation:
    """Simulate one open-loop interaction of a bundled task from its bundled scenario,
    with the sensor model ``sensors`` (``"paper"`` or ``"realistic"``, see
    :func:`simulate_scenario`).

    Raises:
        UsageError: an unknown task or sensor model, or a non-positive tick.
    """
    program = sketch_for(task)
    return simulate_scenario(program, _bundled(task), rng, tick_ms, sensors)


def _per_tick(changes: Sequence[tuple[int, str]], n_ticks: int) -> list[str]:
    """Expand ``(tick, value)`` changes (sorted, the first at 0) to one value per tick."""
    out: list[str] = []
    for k, (start, value) in enumerate(changes):
        end = changes[k + 1][0] if k + 1 < len(changes) else n_ticks
        out.extend([value] * (min(end, n_ticks) - start))
    return out


def truth_changes(truth: Sequence[str]) -> list[int]:
    """Ticks ``i >= 1`` where the state differs from the tick before."""
    return [i for i in range(1, len(truth)) if truth[i] != truth[i - 1]]


def noisy_truth(sim: Simulation, rng: np.random.Generator, noise_ms: float = 2000) -> list[str]:
    """The ground truth with every state change moved by ``U(-noise_ms, +noise_ms)``.

    This is the paper's noisy correction: a person marking when the robot
    should have switched is off by up to a couple of seconds. The sequence of
    states is kept: shifted change ticks are sorted, kept inside
    ``1 .. n_ticks - 1`` and at least one tick apart, so no state vanishes.

    Raises:
        UsageError: a negative ``noise_ms``.
    """
    if not noise_ms >= 0:
        raise UsageError(f"the correction noise must be >= 0 ms, got {noise_ms}")
    truth = sim.truth
    changes = truth_changes(truth)
    n = len(truth)
    if not changes or len(changes) > n - 1:
        return list(truth)
    shift = (rng.uniform(-noise_ms, noise_ms, size=len(changes)) / sim.tick_ms).tolist()
    moved = sorted(min(max(c + round(s), 1), n - 1) for c, s in zip(changes, shift, strict=True))
    for k in range(1, len(moved)):  # one tick apart, pushing forward ...
        moved[k] = max(moved[k], moved[k - 1] + 1)
    moved[-1] = min(moved[-1], n - 1)
    for k in range(len(moved) - 2, -1, -1):  # ... and back from the end
        moved[k] = min(moved[k], moved[k + 1] - 1)
    new = [(0, truth[0])] + [(m, truth[c]) for m, c in zip(moved, changes, strict=True)]
    return _per_tick(new, n)


EPOCH = "1970-01-01T00:00:00Z"


def write_simulation(
    sim: Simulation, path: str | Path, program: Program, *, started: str = EPOCH
) -> None:
    """Write ``sim`` as a JSONL recording that :func:`~sortsketch.traces.load_trace` reads back.

    Each number input is written once per tick at ``t * tick_ms``, each event
    at the tick it fires; a ``truth`` stream holds the ground truth (at tick 0
    and at every change, as a live run writes ``state``) and an ``intention``
    stream the person's intentions. There is no ``state`` stream: no robot ran.
    The header's ``holes`` is empty for the same reason; ``started`` defaults to
    the Unix epoch (the simulation has no wall clock), so a seed gives a
    byte-identical file.

    Raises:
        UsageError: ``program``'s inputs or states do not fit the simulation.
        SortsketchError: the file exists or its folder does not.
    """
    if set(program.inputs) != set(sim.inputs):
        raise UsageError(
            f"program {program.name} has inputs {', '.join(program.inputs)}; "
            f"the {sim.task} simulation has {', '.join(sim.inputs)}"
        )
    unknown = sorted(set(sim.truth) - set(program.states))
    if unknown:
        raise UsageError(f"program {program.name} has no state '{unknown[0]}' (simulated truth)")
    header = {
        "program": program.name,
        "tick_ms": sim.tick_ms,
        "holes": {},
        "started": started,
        "simulation": {"task": sim.task, "n_ticks": sim.n_ticks, "sensors": sim.sensors},
    }
    times = np.arange(sim.n_ticks, dtype=np.int64) * sim.tick_ms
    intentions = dict(sim.intentions)
    levels = [(n, sim.inputs[n].tolist()) for n, k in program.inputs.items() if k != "event"]
    events = [(n, sim.inputs[n]) for n, k in program.inputs.items() if k == "event"]
    with RecordingWriter(path, header) as out:
        for t in range(sim.n_ticks):
            at = float(times[t])
            if t == 0 or sim.truth[t] != sim.truth[t - 1]:
                out.write(at, "truth", sim.truth[t])
            if at in intentions:
                out.write(at, "intention", intentions[at])
            for name, values in levels:
                out.write(at, name, values[t])
            for name, fired in events:
                if fired[t]:
                    out.write(at, name, True)
