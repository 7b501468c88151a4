"""Open-loop stochastic human simulators for the three bundled sketches (paper Sec. IV-B).

A simulated person has an **intention** (what they are doing: listening,
looking away, tilting their head left, holding the floor, ...) that changes
after intervals drawn from per-task uniform distributions. Three things are
derived from the intention trace, on the sketch's tick:

- the **ground-truth state trace**: the state the robot should be in on each
  tick (what a perfectly repaired program would do);
- the **sensor inputs**, drawn per tick from per-intention distributions
  (:data:`YAW_LOOKING` etc. below);
- the robot-side **events** the task implies (``sayFinished``), tied to the
  ground truth, since in open loop there is no robot whose speech could end.

No taps are generated: in open loop the corrections come from the ground
truth (exactly, or jittered with :func:`noisy_truth`, the paper's noisy
corrections). All randomness comes from the ``np.random.Generator`` passed in,
so a seed fixes the whole simulation.

Sensor model (degrees and the microphone driver's dB scale, about SPL - 120)
---------------------------------------------------------------------------

=====================  ==========================================================
channel / condition    per-tick draw
=====================  ==========================================================
yaw, looking           ``U(-10, 10)``
yaw, looking away      ``±U(30, 80)``, the side fixed per look-away episode
voice, quiet           ``U(-90, -75)`` (quiet room)
voice, speaking        ``U(-65, -45)`` (normal to loud speech at 1 m), with
                       pauses: each voiced tick starts a pause with probability
                       0.1, lasting ``U(100, 400)`` ms (1-4 ticks), quiet
                       meanwhile, and followed by at least one voiced tick
tilt, centre           ``U(-5, 5)``
tilt, left / right     ``U(-40, -15)`` / ``U(15, 40)``
=====================  ==========================================================

The gaps between the conditions are what make the holes identifiable: an
angle threshold between 10 and 30 degrees separates looking from looking
away, a voice threshold between -75 and -65 dB separates quiet from speech, a
tilt threshold between 5 and 15 degrees separates centre from a tilt. Speech
pauses (up to 4 ticks) punish windows shorter than about 500 ms on voice
signals, and longer windows cost delay, so each window hole has a best region
too. The sketches' initial hole values sit outside those regions (a 5 degree
engagement angle, a -40 dB voice threshold, a 40 degree tilt) and miss
transitions.

Tasks
-----

``storytelling``
    Intentions ``engaged`` (looking, quiet), ``looking_away`` (quiet) and
    ``speaking`` (looking). Engaged spells last ``U(3, 7)`` s, disengaged
    ones ``U(2, 4)`` s, each disengagement equally likely to be looking away
    or speaking. Truth: engaged -> ``read``, disengaged -> ``wait``. While the
    truth reads, the robot's sentences end after ``U(2.5, 3.5)`` s each (one
    duration per sentence; a sentence cut off by a pause starts over, as the
    sketch re-says it), firing ``sayFinished``; the sixth ends the story
    (``stop``). Two disengagements, so exactly 5 truth changes (six sentences
    take at least 15 s, more than two engaged spells can hold).
``neck``
    Intentions ``centre``, ``left``, ``right``. For each of the six
    instructions the user rests at centre ``U(3.5, 6.5)`` s, then tilts as
    instructed; the truth advances when the tilt has been held
    :data:`NECK_HOLD_MS` (1 s); the user keeps holding ``U(2, 4)`` s more.
    Six truth changes (``left1`` ... ``right3``, ``done``): the sketch has six
    instructions, so reaching ``done`` takes six.
``qa``
    Intentions ``answering`` (speaking, looking), ``answering_averted``
    (speaking, gaze averted), ``holding`` (silent, averted: thinking, still
    holding the floor) and ``done`` (silent, looking). The greeting ends after
    ``U(2, 3)`` s (``sayFinished``, truth ``q1``); each question prompt ends
    ``U(1.5, 2.5)`` s after the truth moved to it (``sayFinished``); the user
    starts answering ``U(0.5, 1)`` s later, speaks ``U(4, 8)`` s (looking at
    the robot with probability 0.6), and with probability 0.5 holds the floor
    ``U(1.5, 3)`` s and answers ``U(2, 4)`` s more; then they are done, and the
    truth moves to the next question (``end`` after ``q5``): 6 changes.

Every run ends :data:`TAIL_MS` after the last truth change. Typical durations
(means over seeds): about 28 s, 52 s and 60 s, near the paper's 27, 53 and
62 s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from sortsketch.errors import UsageError
from sortsketch.language import Program, load
from sortsketch.traces.recording import RecordingWriter

__all__ = [
    "INTENTIONS",
    "NECK_HOLD_MS",
    "TAIL_MS",
    "TASKS",
    "Body",
    "Posture",
    "Simulation",
    "noisy_truth",
    "simulate",
    "sketch_for",
    "truth_changes",
    "write_simulation",
]

TASKS: tuple[str, ...] = ("storytelling", "neck", "qa")

YAW_LOOKING = (-10.0, 10.0)
YAW_AWAY = (30.0, 80.0)
VOICE_QUIET = (-90.0, -75.0)
VOICE_SPEECH = (-65.0, -45.0)
SPEECH_PAUSE_PROBABILITY = 0.1
SPEECH_PAUSE_MS = (100.0, 400.0)
TILT = {"centre": (-5.0, 5.0), "left": (-40.0, -15.0), "right": (15.0, 40.0)}

TAIL_MS = 1000.0
NECK_HOLD_MS = 1000.0

STORY_SENTENCES = 6
STORY_SENTENCE_MS = (2500.0, 3500.0)
STORY_ENGAGED_MS = (3000.0, 7000.0)
STORY_DISENGAGED_MS = (2000.0, 4000.0)
STORY_DISENGAGEMENTS = 2

NECK_DIRECTIONS = ("left", "right", "left", "right", "left", "right")
NECK_CENTRE_MS = (3500.0, 6500.0)
NECK_EXTRA_HOLD_MS = (2000.0, 4000.0)

QA_QUESTIONS = 5
QA_GREETING_MS = (2000.0, 3000.0)
QA_PROMPT_MS = (1500.0, 2500.0)
QA_REACTION_MS = (500.0, 1000.0)
QA_ANSWER_MS = (4000.0, 8000.0)
QA_LOOKING_PROBABILITY = 0.6
QA_HOLD_PROBABILITY = 0.5
QA_HOLD_MS = (1500.0, 3000.0)
QA_MORE_ANSWER_MS = (2000.0, 4000.0)


class Posture(NamedTuple):
    """What an intention looks like to the sensors."""

    looking: bool
    speaking: bool
    tilt: str


INTENTIONS: dict[str, Posture] = {
    "engaged": Posture(looking=True, speaking=False, tilt="centre"),
    "looking_away": Posture(looking=False, speaking=False, tilt="centre"),
    "speaking": Posture(looking=True, speaking=True, tilt="centre"),
    "centre": Posture(looking=True, speaking=False, tilt="centre"),
    "left": Posture(looking=True, speaking=False, tilt="left"),
    "right": Posture(looking=True, speaking=False, tilt="right"),
    "answering": Posture(looking=True, speaking=True, tilt="centre"),
    "answering_averted": Posture(looking=False, speaking=True, tilt="centre"),
    "holding": Posture(looking=False, speaking=False, tilt="centre"),
    "done": Posture(looking=True, speaking=False, tilt="centre"),
}


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


class Body:
    """The sensed body of a simulated person: per-tick sensor values from an intention.

    Keeps the little state that makes consecutive ticks coherent: the side a
    person looks away to (fixed per look-away episode) and the remaining
    ticks of a pause in their speech. ``background_db``, if given, is the
    bounds of a uniform room level (dB, the microphone's scale) that the
    microphone hears on top of the person. Shared by the open-loop simulator and
    the closed-loop :class:`~sortsketch.simulation.user.SimulatedUser`.
    """

    def __init__(self, tick_ms: float, background_db: tuple[float, float] | None = None):
        self.tick_ms = float(tick_ms)
        self.background_db = background_db
        self._side = 1.0
        self._was_looking = True
        self._pause_ticks = 0
        self._resumed = False

    def sample(self, intention: str, rng: np.random.Generator) -> dict[str, float]:
        """Sensor values of one tick: ``faceYawAngle``, ``voiceLevel``, ``headTiltAngle``."""
        posture = INTENTIONS[intention]
        if posture.looking:
            yaw = _uniform(rng, YAW_LOOKING)
        else:
            if self._was_looking:
                self._side = 1.0 if rng.random() < 0.5 else -1.0
            yaw = self._side * _uniform(rng, YAW_AWAY)
        self._was_looking = posture.looking
        voice = self._voice(posture.speaking, rng)
        if self.background_db is not None:
            # the microphone hears the person and the room: powers add
            room = _uniform(rng, self.background_db)
            voice = 10.0 * math.log10(10.0 ** (voice / 10.0) + 10.0 ** (room / 10.0))
        return {
            "faceYawAngle": yaw,
            "voiceLevel": voice,
            "headTiltAngle": _uniform(rng, TILT[posture.tilt]),
        }

    def _voice(self, speaking: bool, rng: np.random.Generator) -> float:
        if not speaking:
            self._pause_ticks, self._resumed = 0, False
            return _uniform(rng, VOICE_QUIET)
        if self._pause_ticks == 0 and not self._resumed and rng.random() < SPEECH_PAUSE_PROBABILITY:
            self._pause_ticks = max(1, round(_uniform(rng, SPEECH_PAUSE_MS) / self.tick_ms))
        if self._pause_ticks > 0:
            self._pause_ticks -= 1
            self._resumed = self._pause_ticks == 0  # a pause is followed by a voiced tick
            return _uniform(rng, VOICE_QUIET)
        self._resumed = False
        return _uniform(rng, VOICE_SPEECH)


@dataclass(frozen=True, eq=False)
class Simulation:
    """One simulated open-loop interaction.

    Attributes:
        task: ``"storytelling"``, ``"neck"`` or ``"qa"`` (the sketch's name).
        tick_ms: the tick the inputs are sampled at.
        n_ticks: ``T``.
        inputs: the sketch's inputs, name -> shape ``(n_ticks,)``; float64 for
            numbers, bool for events (taps are all false).
        truth: the ground-truth state per tick, ``len(truth) == n_ticks``.
        intentions: ``(time_ms, intention)`` at each change of intention,
            starting at 0; times are multiples of ``tick_ms``.
    """

    task: str
    tick_ms: float
    n_ticks: int
    inputs: dict[str, np.ndarray]
    truth: list[str]
    intentions: list[tuple[float, str]]


class _Plan(NamedTuple):
    """A task's timeline in ticks, before sensors are drawn."""

    n_ticks: int
    intentions: list[tuple[int, str]]
    truth: list[tuple[int, str]]
    say_finished: list[int]


@cache
def sketch_for(task: str) -> Program:
    """The bundled sketch a task simulates (parsed once per process).

    Raises:
        UsageError: not one of :data:`TASKS`.
    """
    if task not in TASKS:
        raise UsageError(f"unknown task '{task}' (tasks: {', '.join(TASKS)})")
    return load(task)


class _Ticks:
    """Draws durations in ms and converts them to whole ticks (at least one)."""

    def __init__(self, rng: np.random.Generator, tick_ms: float):
        self.rng = rng
        self.tick_ms = tick_ms

    def of(self, ms: float) -> int:
        return max(1, round(ms / self.tick_ms))

    def draw(self, bounds: tuple[float, float]) -> int:
        return self.of(_uniform(self.rng, bounds))


def _plan_storytelling(ticks: _Ticks, states: Sequence[str]) -> _Plan:
    read, wait, stop = states
    rng = ticks.rng
    sentence = [ticks.draw(STORY_SENTENCE_MS) for _ in range(STORY_SENTENCES)]
    intentions: list[tuple[int, str]] = [(0, "engaged")]
    truth: list[tuple[int, str]] = [(0, read)]
    say: list[int] = []
    start, line, pauses = 0, 0, 0
    while True:
        spell_end = start + ticks.draw(STORY_ENGAGED_MS) if pauses < STORY_DISENGAGEMENTS else None
        # Sentences read in this engaged spell; one ending on the tick of the
        # disengagement counts as cut off (the robot pauses on that tick).
        while line < STORY_SENTENCES and (spell_end is None or start + sentence[line] < spell_end):
            start += sentence[line]
            say.append(start)
            line += 1
        if line == STORY_SENTENCES:
            truth.append((start, stop))
            return _Plan(start + ticks.of(TAIL_MS), intentions, truth, say)
        assert spell_end is not None
        away = "looking_away" if rng.random() < 0.5 else "speaking"
        intentions.append((spell_end, away))
        truth.append((spell_end, wait))
        start = spell_end + ticks.draw(STORY_DISENGAGED_MS)
        intentions.append((start, "engaged"))
        truth.append((start, read))
        pauses += 1


def _plan_neck(ticks: _Ticks, states: Sequence[str]) -> _Plan:
    intentions: list[tuple[int, str]] = [(0, "centre")]
    truth: list[tuple[int, str]] = [(0, states[0])]
    t = 0
    for i, direction in enumerate(NECK_DIRECTIONS):
        tilt_start = t + ticks.draw(NECK_CENTRE_MS)
        intentions.append((tilt_start, direction))
        advance = tilt_start + ticks.of(NECK_HOLD_MS)
        truth.append((advance, states[i + 1]))
        if i + 1 == len(NECK_DIRECTIONS):
            return _Plan(advance + ticks.of(TAIL_MS), intentions, truth, [])
        t = advance + ticks.draw(NECK_EXTRA_HOLD_MS)
        intentions.append((t, "centre"))
    raise AssertionError("unreachable")


def _plan_qa(ticks: _Ticks, states: Sequence[str]) -> _Plan:
    rng = ticks.rng
    t = ticks.draw(QA_GREETING_MS)
    intentions: list[tuple[int, str]] = [(0, "done")]
    truth: list[tuple[int, str]] = [(0, states[0]), (t, states[1])]
    say = [t]
    for k in range(1, QA_QUESTIONS + 1):
        prompt_end = t + ticks.draw(QA_PROMPT_MS)
        say.append(prompt_end)
        t = prompt_end + ticks.draw(QA_REACTION_MS)
        answer = "answering" if rng.random() < QA_LOOKING_PROBABILITY else "answering_averted"
        intentions.append((t, answer))
        t += ticks.draw(QA_ANSWER_MS)
        if rng.random() < QA_HOLD_PROBABILITY:
            intentions.append((t, "holding"))
            t += ticks.draw(QA_HOLD_MS)
            answer = "answering" if rng.random() < QA_LOOKING_PROBABILITY else "answering_averted"
            intentions.append((t, answer))
            t += ticks.draw(QA_MORE_ANSWER_MS)
        intentions.append((t, "done"))
        truth.append((t, states[k + 1]))
    n_ticks = t + ticks.of(TAIL_MS)
    closing = t + ticks.draw(QA_PROMPT_MS)  # the robot's thanks, heard if the run lasts
    say.extend([closing] if closing < n_ticks else [])
    return _Plan(n_ticks, intentions, truth, say)


_PLANNERS = {"storytelling": _plan_storytelling, "neck": _plan_neck, "qa": _plan_qa}


def _per_tick(changes: Sequence[tuple[int, str]], n_ticks: int) -> list[str]:
    """Expand ``(tick, value)`` changes (sorted, the first at 0) to one value per tick."""
    out: list[str] = []
    for k, (start, value) in enumerate(changes):
        end = changes[k + 1][0] if k + 1 < len(changes) else n_ticks
        out.extend([value] * (min(end, n_ticks) - start))
    return out


def simulate(task: str, rng: np.random.Generator, tick_ms: float = 100) -> Simulation:
    """Simulate one open-loop interaction for a bundled sketch.

    Args:
        task: ``"storytelling"``, ``"neck"`` or ``"qa"``.
        rng: the only source of randomness.
        tick_ms: the tick the inputs and truth are computed at (the sketches
            use 100 ms).

    Raises:
        UsageError: an unknown task or a non-positive tick.
    """
    program = sketch_for(task)
    if not tick_ms > 0 or not math.isfinite(tick_ms):
        raise UsageError(f"the tick must be a positive number of ms, got {tick_ms}")
    tick = float(tick_ms)
    plan = _PLANNERS[task](_Ticks(rng, tick), program.states)
    n = plan.n_ticks
    per_tick = _per_tick(plan.intentions, n)
    body = Body(tick)
    samples = [body.sample(intention, rng) for intention in per_tick]
    inputs: dict[str, np.ndarray] = {}
    for name, kind in program.inputs.items():
        if kind == "number":
            inputs[name] = np.array([s[name] for s in samples], dtype=np.float64)
        else:
            fired = np.zeros(n, dtype=bool)
            if name == "sayFinished":
                fired[[t for t in plan.say_finished if t < n]] = True
            inputs[name] = fired
    return Simulation(
        task=task,
        tick_ms=tick,
        n_ticks=n,
        inputs=inputs,
        truth=_per_tick(plan.truth, n),
        intentions=[(t * tick, name) for t, name in plan.intentions],
    )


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
        "simulation": {"task": sim.task, "n_ticks": sim.n_ticks},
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
