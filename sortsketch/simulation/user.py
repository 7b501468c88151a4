"""A closed-loop simulated user: a person who reacts to what the robot does, tick by tick.

The robot runtime uses :class:`SimulatedUser` as its default "human" when no
camera, microphone or touchscreen is attached. Each tick the runtime asks the
user for the tick's inputs (:meth:`SimulatedUser.sense`), runs the program, and
tells the user what the robot did (:meth:`SimulatedUser.observe`)::

    user = SimulatedUser("neck", np.random.default_rng(seed))
    interp = Interpreter(program, holes)
    user.observe(-1, program.states[0], interp.reset())   # init's outputs
    t = 0
    while not user.done(t - 1):
        result = interp.step(user.sense(t))
        user.observe(t, result.state, result.outputs)
        t += 1

(:func:`run_closed_loop` is that loop.) The user has their own intention
process, as in :mod:`sortsketch.simulation.humans`, whose sensor model
(:class:`~sortsketch.simulation.humans.Body`) draws ``faceYawAngle``,
``voiceLevel`` and ``headTiltAngle``; but unlike the open-loop simulator they
watch the robot and tap its feedback buttons when it gets things wrong:

``storytelling``
    Engaged or not by their own process (engaged ``U(3, 7)`` s, looking away
    or speaking ``U(2, 4)`` s). They want ``read`` while engaged, ``wait``
    otherwise, and ``stop`` once the robot has ended the story. When the robot
    disagrees for longer than a reaction delay they tap **Next** if the robot
    failed to follow them (it missed a pause or a resume), **Go back** if the
    robot's own transition put it in the wrong state.
``neck``
    They follow the instruction the robot shows (``show``/``gesture``
    outputs naming LEFT or RIGHT): once its speech has finished and a reaction
    delay has passed, they tilt that way for ``U(3, 5)`` s; having held the
    tilt :data:`~sortsketch.simulation.humans.NECK_HOLD_MS` they consider the
    instruction done (their truth advances). If the robot has not advanced
    within a patience interval they tap **Next**; if the robot advanced before
    they tilted, **Go back** after a reaction delay.
``qa``
    Once the robot's question has been spoken and a reaction delay has
    passed, they answer it (speaking ``U(4, 8)`` s, looking at the robot with
    probability 0.6, and with probability 0.5 holding the floor ``U(1.5, 3)``
    s with gaze averted and answering ``U(2, 4)`` s more), then are done
    (silent, looking): their truth moves to the next question. **Next** if the
    robot does not move on within a patience interval, **Go back** (after a
    reaction delay) if it moved on while they were still answering.

Taps are only possible while the robot shows buttons (its last ``buttons``
output is not empty; the sketches clear them in their final state). A tap
decided after tick ``t`` fires on tick ``t + 1``, where the sketch reacts to
it, so the tap and the robot's transition share a tick as
:func:`~sortsketch.repair.corrections.implicit_correction` expects.

The robot's speaker
-------------------
With no speech driver attached the user also stands in for the speaker: each
``say`` output is spoken for ``max(800, 60 * len(text))`` ms and then fires
``sayFinished``. Like the speech driver (``drivers/speech.py``) utterances
are queued: one arriving while the robot speaks waits for the current one, and
each yields exactly one ``sayFinished``, in order.

Everything random is drawn from the ``np.random.Generator`` given, in tick
order, so a seed and the robot's behaviour fix the whole run.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sortsketch.engine.interpreter import Interpreter
from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.simulation.humans import (
    NECK_EXTRA_HOLD_MS,
    NECK_HOLD_MS,
    QA_ANSWER_MS,
    QA_HOLD_MS,
    QA_HOLD_PROBABILITY,
    QA_LOOKING_PROBABILITY,
    QA_MORE_ANSWER_MS,
    STORY_DISENGAGED_MS,
    STORY_ENGAGED_MS,
    TASKS,
    Body,
    sketch_for,
)

__all__ = [
    "MAX_MS",
    "MIN_SPEECH_MS",
    "SPEECH_MS_PER_CHAR",
    "ClosedLoopRun",
    "SimulatedUser",
    "run_closed_loop",
]

SPEECH_MS_PER_CHAR = 60.0
MIN_SPEECH_MS = 800.0
FINAL_STATE_MS = 2000.0
MAX_MS: dict[str, float] = {"storytelling": 120_000.0, "neck": 180_000.0, "qa": 240_000.0}
NECK_REST_MS = (1000.0, 2000.0)

Outputs = Sequence[tuple[str, Value]]


class _Speaker:
    """The robot's speaker: queued utterances, each firing ``sayFinished`` when it ends."""

    def __init__(self, tick_ms: float):
        self.tick_ms = tick_ms
        self._free_ms = 0.0
        self._pending: deque[int] = deque()

    def say(self, t: int, text: str) -> int:
        """Queue ``text`` said on tick ``t`` (-1 for init); the tick its ``sayFinished`` fires."""
        start = max((t + 1) * self.tick_ms, self._free_ms)
        self._free_ms = start + max(MIN_SPEECH_MS, SPEECH_MS_PER_CHAR * len(text))
        tick = math.floor(self._free_ms / self.tick_ms)
        self._pending.append(tick)
        return tick

    def finished(self, t: int) -> bool:
        """Whether an utterance ends during tick ``t`` (ticks are asked in order)."""
        fired = False
        while self._pending and self._pending[0] <= t:
            fired = self._pending.popleft() == t or fired
        return fired


class _Behaviour:
    """One task's person: their intention per tick, and what they want of the robot.

    ``start(said)`` hears ``init``'s speech (ending on tick ``said``, None
    without one); ``begin(t)`` gives the intention the sensors show on tick
    ``t``; ``react(t, robot, changed, said)`` takes the robot's state index
    after tick ``t``, whether it changed on this tick and the tick its new
    speech ends (None if it said nothing), updates :attr:`wanted` (the index
    of the state the user wants) and returns a complaint: ``"back"``,
    ``"next"`` or None.
    """

    patient_next = True

    def __init__(self, user: SimulatedUser):
        self.user = user
        self.wanted = 0

    def start(self, said: int | None) -> None:
        """Hear the outputs of ``init``."""

    def begin(self, t: int) -> str:
        raise NotImplementedError

    def react(self, t: int, robot: int, changed: bool, said: int | None) -> str | None:
        raise NotImplementedError

    @property
    def final(self) -> int:
        return len(self.user.states) - 1


class _Storytelling(_Behaviour):
    """Listens, looks away or speaks by their own process; wants the robot to follow."""

    patient_next = False

    def __init__(self, user: SimulatedUser):
        super().__init__(user)
        self.intention = "engaged"
        self.change_at = user.draw_ticks(STORY_ENGAGED_MS)
        self.robot_went_wrong = False

    def begin(self, t: int) -> str:
        if t >= self.change_at:
            if self.intention == "engaged":
                away = self.user.rng.random() < 0.5
                self.intention = "looking_away" if away else "speaking"
                self.change_at = t + self.user.draw_ticks(STORY_DISENGAGED_MS)
            else:
                self.intention = "engaged"
                self.change_at = t + self.user.draw_ticks(STORY_ENGAGED_MS)
        return self.intention

    def react(self, t: int, robot: int, changed: bool, said: int | None) -> str | None:
        if robot == self.final or self.wanted == self.final:
            self.wanted = self.final  # the robot ended the story: nothing left to want
        else:
            self.wanted = 0 if self.intention == "engaged" else 1
        if robot == self.wanted:
            self.robot_went_wrong = False
            return None
        # A disagreement the robot's own transition started is undone with Go
        # back; one where the robot failed to follow the user, with Next.
        self.robot_went_wrong = self.robot_went_wrong or changed
        return "back" if self.robot_went_wrong else "next"


class _Neck(_Behaviour):
    """Tilts as instructed, holds, and wants the robot to advance once the tilt was held."""

    def __init__(self, user: SimulatedUser):
        super().__init__(user)
        self.tilt_start: int | None = None
        self.tilt_end = 0
        self.advanced = False
        self.ready_at = 0
        self.rest_until = 0
        self.direction = "centre"

    def start(self, said: int | None) -> None:
        self.ready_at = (said if said is not None else 0) + self.user.draw_ticks(
            self.user.reaction_ms
        )

    def begin(self, t: int) -> str:
        if self.tilt_start is not None and self.tilt_start <= t < self.tilt_end:
            return self.direction
        return "centre"

    def react(self, t: int, robot: int, changed: bool, said: int | None) -> str | None:
        user = self.user
        if changed:  # a new instruction: act on it once heard, after a reaction delay
            self.ready_at = (said if said is not None else t) + user.draw_ticks(user.reaction_ms)
        if self.tilt_start is not None:
            if not self.advanced and t >= self.tilt_start + user.ticks(NECK_HOLD_MS):
                self.wanted += 1  # held long enough: this instruction is done
                self.advanced = True
            if t + 1 >= self.tilt_end:
                self.tilt_start = None
        tilting = self.tilt_start is not None
        if (
            not tilting
            and robot == self.wanted < self.final
            and t >= max(self.ready_at, self.rest_until)
        ):
            state = user.states[robot]
            self.direction = user.instruction or _direction(state) or "centre"
            self.tilt_start = t + 1
            self.tilt_end = self.tilt_start + user.ticks(NECK_HOLD_MS)
            self.tilt_end += user.draw_ticks(NECK_EXTRA_HOLD_MS)
            self.rest_until = self.tilt_end + user.draw_ticks(NECK_REST_MS)
            self.advanced = False
        if robot < self.wanted:
            return "next"
        if robot > self.wanted and not tilting:
            return "back"
        return None


class _Qa(_Behaviour):
    """Answers each question once asked, and wants the robot to move on when done."""

    def __init__(self, user: SimulatedUser):
        super().__init__(user)
        self.segments: list[tuple[int, str]] = []
        self.planned_for = 0
        self.greeting_end: int | None = None
        self.ready_at: int | None = None

    def start(self, said: int | None) -> None:
        self.greeting_end = said

    def begin(self, t: int) -> str:
        intention = "done"
        for start, name in self.segments:
            if start <= t:
                intention = name
        return intention

    def _plan(self, start: int) -> None:
        """Plan the answer to the current question: answering, maybe holding and more, done."""
        user, rng = self.user, self.user.rng

        def answer() -> str:
            return "answering" if rng.random() < QA_LOOKING_PROBABILITY else "answering_averted"

        t = start
        segments = [(t, answer())]
        t += user.draw_ticks(QA_ANSWER_MS)
        if rng.random() < QA_HOLD_PROBABILITY:
            segments.append((t, "holding"))
            t += user.draw_ticks(QA_HOLD_MS)
            segments.append((t, answer()))
            t += user.draw_ticks(QA_MORE_ANSWER_MS)
        segments.append((t, "done"))
        self.segments = segments
        self.planned_for = self.wanted

    def react(self, t: int, robot: int, changed: bool, said: int | None) -> str | None:
        user = self.user
        if changed and said is not None:  # a question: answer it once heard
            self.ready_at = said + user.draw_ticks(user.reaction_ms)
        if self.wanted == 0 and (
            robot > 0 if self.greeting_end is None else t >= self.greeting_end
        ):
            self.wanted = 1  # the greeting is over
        if self.planned_for == self.wanted > 0 and t >= self.segments[-1][0]:
            self.wanted += 1  # done answering: on to the next question
        if (
            self.planned_for < self.wanted < self.final
            and robot == self.wanted
            and self.ready_at is not None
            and t >= self.ready_at
        ):
            self._plan(t + 1)
        if robot < self.wanted:
            return "next"
        if robot > self.wanted:
            return "back"
        return None


_BEHAVIOURS: dict[str, type[_Behaviour]] = {
    "storytelling": _Storytelling,
    "neck": _Neck,
    "qa": _Qa,
}


class SimulatedUser:
    """A simulated person interacting with the robot running one of the bundled sketches.

    Call :meth:`observe` with ``t = -1`` and the outputs of ``init`` before
    the first tick, then per tick :meth:`sense` and :meth:`observe`, in tick
    order. The constructor only stores and checks its configuration; the
    sketch is loaded (once per process) on first use.

    Args:
        task: ``"storytelling"``, ``"neck"`` or ``"qa"``.
        rng: the only source of randomness.
        tick_ms: the robot's tick.
        reaction_ms: bounds of the uniform reaction delay (noticing that the
            robot is wrong, starting to act on an instruction).
        patience_ms: bounds of the uniform delay before tapping Next when the
            robot does not move on (neck and Q&A; storytelling uses the
            reaction delay, as its Next also pauses the story).
        max_ms: the cap on the duration; defaults to :data:`MAX_MS`.
        background_db: bounds of a uniform background sound level (dB) heard
            with the user's voice, e.g. a noisy room; None for a quiet one.

    Raises:
        UsageError: unknown task, or non-positive / reversed intervals.
    """

    def __init__(
        self,
        task: str,
        rng: np.random.Generator,
        tick_ms: float = 100,
        reaction_ms: tuple[float, float] = (700, 1500),
        *,
        patience_ms: tuple[float, float] = (1500, 3000),
        max_ms: float | None = None,
        background_db: tuple[float, float] | None = None,
    ):
        if task not in TASKS:
            raise UsageError(f"unknown task '{task}' (tasks: {', '.join(TASKS)})")
        if not (math.isfinite(tick_ms) and tick_ms > 0):
            raise UsageError(f"the tick must be a positive number of ms, got {tick_ms}")
        for what, (low, high) in (("reaction_ms", reaction_ms), ("patience_ms", patience_ms)):
            if not 0 <= low <= high < math.inf:
                raise UsageError(
                    f"{what} must be (low, high) with 0 <= low <= high, got ({low}, {high})"
                )
        self.task = task
        self.rng = rng
        self.tick_ms = float(tick_ms)
        self.reaction_ms = (float(reaction_ms[0]), float(reaction_ms[1]))
        self.patience_ms = (float(patience_ms[0]), float(patience_ms[1]))
        self.max_ms = MAX_MS[task] if max_ms is None else float(max_ms)
        self.instruction: str | None = None
        self._program: Program | None = None
        self._behaviour: _Behaviour | None = None
        self._body = Body(self.tick_ms, background_db)
        self._speaker = _Speaker(self.tick_ms)
        self._sensed = -1
        self._observed = -2
        self._robot = 0
        self._in_final_since: int | None = None
        self._buttons = False
        self._truth: list[str] = []
        self._intentions: list[tuple[float, str]] = []
        self._complaint: str | None = None
        self._complaint_due = 0
        self._tap: str | None = None
        self._taps = 0

    # configuration derived from the sketch -------------------------------------

    @property
    def program(self) -> Program:
        """The bundled sketch of the task."""
        if self._program is None:
            self._program = sketch_for(self.task)
        return self._program

    @property
    def states(self) -> tuple[str, ...]:
        return self.program.states

    def _task(self) -> _Behaviour:
        if self._behaviour is None:
            self._behaviour = _BEHAVIOURS[self.task](self)
        return self._behaviour

    def ticks(self, ms: float) -> int:
        """A duration in whole ticks, at least one."""
        return max(1, round(ms / self.tick_ms))

    def draw_ticks(self, bounds: tuple[float, float]) -> int:
        """A duration drawn from ``U(bounds)``, in whole ticks."""
        return self.ticks(float(self.rng.uniform(bounds[0], bounds[1])))

    # the per-tick interface -----------------------------------------------------

    def sense(self, t: int) -> dict[str, float | bool]:
        """The inputs of tick ``t``: every input of the sketch, taps included.

        Raises:
            ValueError: ``t`` is not the tick after the last one observed.
        """
        expected = max(self._observed, -1) + 1
        if t != expected or t == self._sensed:
            raise ValueError(f"sense({t}): expected tick {expected}, in order")
        self._sensed = t
        intention = self._task().begin(t)
        if not self._intentions or self._intentions[-1][1] != intention:
            self._intentions.append((t * self.tick_ms, intention))
        body = self._body.sample(intention, self.rng)
        said = self._speaker.finished(t)
        tap, self._tap = self._tap, None
        inputs: dict[str, float | bool] = {}
        kinds = dict(self.program.feedback)
        for name, kind in self.program.inputs.items():
            if name in kinds:
                inputs[name] = tap == kinds[name]
            elif name == "sayFinished":
                inputs[name] = said
            elif kind == "number":
                inputs[name] = body[name]
            else:
                inputs[name] = False
        self._taps += tap is not None
        return inputs

    def observe(self, t: int, state: str, outputs: Outputs) -> None:
        """What the robot did on tick ``t``: its state after the tick and the outputs emitted.

        ``t = -1`` gives the initial state and the outputs of ``init``.

        Raises:
            ValueError: out of order, or a state the sketch does not have.
        """
        if t == -1:
            if self._observed != -2 or self._sensed != -1:
                raise ValueError("observe(-1) (init's outputs) must come before the first tick")
        elif t != self._sensed or t != max(self._observed, -1) + 1:
            raise ValueError(f"observe({t}): expected sense({t}) first, ticks in order")
        if state not in self.states:
            raise ValueError(f"observe({t}): unknown state '{state}' (states: {self.states})")
        self._observed = t
        said: int | None = None
        for name, value in outputs:
            if name == "say" and isinstance(value, str):
                said = self._speaker.say(t, value)
            elif name == "buttons" and isinstance(value, str):
                self._buttons = bool(value.strip())
            elif name in ("show", "gesture") and isinstance(value, str):
                self.instruction = _direction(value) or self.instruction
        robot = self.states.index(state)
        changed = robot != self._robot
        self._robot = robot
        behaviour = self._task()
        if t < 0:
            behaviour.start(said)
            return
        complaint = behaviour.react(t, robot, changed, said)
        self._truth.append(self.states[behaviour.wanted])
        if robot != behaviour.final:
            self._in_final_since = None
        elif self._in_final_since is None:
            self._in_final_since = t
        self._complain(t, complaint, behaviour.patient_next)

    def _complain(self, t: int, complaint: str | None, patient_next: bool) -> None:
        """Turn a lasting disagreement into a tap on the next tick, after a human delay."""
        if complaint != self._complaint:
            self._complaint = complaint
            if complaint is not None:
                patient = complaint == "next" and patient_next
                delay = self.patience_ms if patient else self.reaction_ms
                self._complaint_due = t + self.draw_ticks(delay)
        if complaint is not None and t + 1 >= self._complaint_due and self._buttons:
            self._tap = complaint
            self._complaint = None

    # what the run looked like ---------------------------------------------------

    def truth(self) -> list[str]:
        """The state the user wanted after each tick observed so far."""
        return list(self._truth)

    @property
    def taps(self) -> int:
        """Feedback taps made so far."""
        return self._taps

    @property
    def intentions(self) -> list[tuple[float, str]]:
        """``(time_ms, intention)`` at each change of the user's intention so far."""
        return list(self._intentions)

    def done(self, t: int) -> bool:
        """Whether the interaction is over after tick ``t``.

        Over when the robot has been in its final state for 2 s, or at the
        duration cap.
        """
        if (t + 1) * self.tick_ms >= self.max_ms:
            return True
        since = self._in_final_since
        return since is not None and t >= since and (t - since + 1) * self.tick_ms >= FINAL_STATE_MS


def _direction(text: str) -> str | None:
    """``"left"``/``"right"`` if an instruction names one (``"Tilt your head LEFT"``)."""
    lowered = text.lower()
    for direction in ("left", "right"):
        if direction in lowered:
            return direction
    return None


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """A closed-loop run: the robot's states, the user's truth, their taps and the inputs.

    ``inputs`` maps each sketch input to its per-tick values, shape ``(n_ticks,)``.
    """

    states: list[str]
    truth: list[str]
    inputs: dict[str, np.ndarray]
    taps: int
    intentions: list[tuple[float, str]]

    @property
    def n_ticks(self) -> int:
        return len(self.states)


def run_closed_loop(
    program: Program, user: SimulatedUser, holes: Mapping[str, Value] | None = None
) -> ClosedLoopRun:
    """Run ``program`` under ``holes`` against ``user`` until :meth:`SimulatedUser.done`."""
    interp = Interpreter(program, holes)
    user.observe(-1, program.states[0], interp.reset())
    states: list[str] = []
    rows: list[dict[str, float | bool]] = []
    t = 0
    while not user.done(t - 1):
        row = user.sense(t)
        result = interp.step(row)
        user.observe(t, result.state, result.outputs)
        states.append(result.state)
        rows.append(row)
        t += 1
    inputs = {
        name: np.array([r[name] for r in rows], dtype=np.float64 if kind == "number" else bool)
        for name, kind in program.inputs.items()
    }
    return ClosedLoopRun(states, user.truth(), inputs, user.taps, user.intentions)
