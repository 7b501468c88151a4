"""The generic simulated person: any sketch, any scenario, tick by tick, in closed loop.

The robot runtime uses :class:`SimulatedUser` as its "human" when no camera,
microphone or touchscreen is attached. Each tick the runtime asks the user for
the tick's inputs (:meth:`SimulatedUser.sense`), runs the program, and tells
the user what the robot did (:meth:`SimulatedUser.observe`)::

    user = SimulatedUser(scenario, np.random.default_rng(seed), program=program)
    interp = Interpreter(program, holes)
    user.observe(-1, program.states[0], interp.reset())   # init's outputs
    t = 0
    while not user.done(t - 1):
        result = interp.step(user.sense(t))
        user.observe(t, result.state, result.outputs)
        t += 1

(:func:`run_closed_loop` is that loop.) Everything the person does comes from
their :class:`~sortsketch.simulation.scenario.Scenario`:

- **Intentions.** The person is in one intention at a time. A timed one lasts
  a duration drawn on entry, then the next is drawn from its ``next``
  probabilities. One with ``until = "asked"`` lasts until the robot is in the
  state the person wants and its speech has ended, then, a delay later (the
  reaction delay unless it says), ends; ``next_by_state`` picks what follows
  from the robot's state (the neck exercise: tilt the way the instruction
  says). ``times`` caps an intention's visits; its last visit lasts to the end.
- **Sensors.** On every tick each sensor input is drawn from the current
  intention's distribution (:class:`~sortsketch.simulation.sensors.SensorDraws`):
  uniform, normal, a choice or a constant (NaN: no face), with a side drawn once
  per episode (``mirror``), missing readings and pauses (speech).
- **What they want.** Entering an intention (or ``want_after_ms`` later) sets
  the state the person wants: a named state, or ``"next"``, the state after the
  one they wanted (progress through the sketch's states in declaration order).
  With ``accept_final``, once the robot reaches a final state they want it.
- **Feedback.** When the robot disagrees with them longer than a delay they
  tap: **Go back** (the feedback input of kind ``back``) if the robot's own
  transition made the disagreement, **Next** (kind ``next``) if the robot
  failed to follow them; Next waits the patience delay, Go back the reaction
  delay. A tap needs its button shown: the robot's last ``buttons`` output
  lists a label that the touchscreen turns into that input ("Go back" →
  ``goBackTapped``). With probability ``miss`` (per button if the scenario
  says) a due tap is not made (the person tries again later), with ``wrong``
  the other button is tapped.
- **People as the paper saw them** (Sec. IV-C, V; scenario version 3, all off
  by default): with ``go_along`` the person does not tap Go back when the robot
  skips ahead but follows it (wants the state it went to); ``late`` adds a
  delay to some taps; ``early`` makes some Next taps come that soon after the
  wish changed instead of after the patience; ``[person] out_of_view`` sends
  them out of the camera's view now and then (the face inputs read what the
  camera driver reports without a face, NaN, for the whole episode);
  ``[person] background_db`` is a noisier room, ``jitter`` noisier readings.
- **Sensor model.** ``sensors="paper"`` draws every input per intention as
  the paper does (no pauses, no missing readings, nobody leaves the view, no
  scenario room; see :func:`~sortsketch.simulation.scenario.with_sensor_model`);
  ``"realistic"`` (the default) uses all the scenario says. A tap
  decided after tick ``t`` fires on tick ``t + 1``, where the sketch reacts to
  it, so the tap and the robot's transition share a tick as
  :func:`~sortsketch.repair.corrections.implicit_correction` expects.
- **The speaker.** The user stands in for the robot's speaker
  (:class:`~sortsketch.simulation.speaker.Speaker`): each ``say`` is
  spoken for ``max(min_ms, ms_per_char * len(text))`` (or for a duration drawn
  from ``utterance_ms``, whatever its length) and then fires ``sayFinished``;
  utterances queue, one ``sayFinished`` each, in order.
- **The end.** The interaction is over ``final_s`` after the robot entered a
  final state (and stayed), or at ``max_s``; with a stop rule
  (``[open_loop] changes``), ``tail_ms`` after the person's wish changed that
  often.

Everything random is drawn from the ``np.random.Generator`` given, in tick
order, so a seed and the robot's behaviour fix the whole run. A behaviour
switched off draws nothing, so the runs of a scenario without them do not
change when they are added.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sortsketch.engine.interpreter import Interpreter
from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.language.ast import Value
from sortsketch.simulation.scenario import (
    FACE_INPUTS,
    SPEAKER_INPUT,
    Duration,
    Intention,
    Scenario,
    bundled_scenario,
    sensor_inputs,
    with_sensor_model,
)
from sortsketch.simulation.sensors import SensorDraws, whole_ticks
from sortsketch.simulation.speaker import Speaker

__all__ = [
    "ClosedLoopRun",
    "SimulatedUser",
    "run_closed_loop",
    "user_for_task",
]

Outputs = Sequence[tuple[str, Value]]


class SimulatedUser:
    """A simulated person interacting with a robot running ``program``, as ``scenario`` says.

    Call :meth:`observe` with ``t = -1`` and the outputs of ``init`` before
    the first tick, then per tick :meth:`sense` and :meth:`observe`, in tick
    order. The constructor only stores and checks its configuration.

    Args:
        scenario: the person (a checked :class:`Scenario`).
        rng: the only source of randomness.
        tick_ms: the robot's tick.
        program: the sketch the robot runs (its inputs, states, feedback).
        max_ms: a cap on the duration instead of the scenario's.
        background_db: input name → bounds of a uniform room level (dB) heard
            with that input's own (powers add), e.g. a noisy room on
            ``voiceLevel``; over the scenario's ``[person] background_db``.
        taps: whether the person taps at all (False: an open-loop run).
        sensors: the sensor model, ``"paper"`` or ``"realistic"`` (see
            :func:`~sortsketch.simulation.scenario.with_sensor_model`).

    Raises:
        UsageError: a bad tick or sensor model, or a scenario written for another sketch.
    """

    def __init__(
        self,
        scenario: Scenario,
        rng: np.random.Generator,
        tick_ms: float = 100,
        *,
        program: Program,
        max_ms: float | None = None,
        background_db: Mapping[str, tuple[float, float]] | None = None,
        taps: bool = True,
        sensors: str = "realistic",
    ):
        if not (math.isfinite(tick_ms) and tick_ms > 0):
            raise UsageError(f"the tick must be a positive number of ms, got {tick_ms}")
        if scenario.program != program.name:
            raise UsageError(f"{scenario.path}: written for sketch {scenario.program}, "
                             f"not {program.name}")
        scenario = with_sensor_model(scenario, sensors)
        self.scenario = scenario
        self.sensors = sensors
        self.program = program
        self.rng = rng
        self.tick_ms = float(tick_ms)
        self.max_ms = scenario.max_ms if max_ms is None else float(max_ms)
        self.background_db = {**scenario.background_db, **(background_db or {})}
        self.tapping = taps
        self.states = program.states
        self._sensor_names = sensor_inputs(program)
        self._sensors = {name: SensorDraws(self.tick_ms) for name in self._sensor_names}
        self._tap_inputs: dict[str, str] = {kind: name for name, kind in program.feedback}
        self._final = {program.states.index(s) for s in scenario.final}
        self._speaker = Speaker(self.tick_ms, scenario.ms_per_char, scenario.min_speech_ms,
                                 scenario.utterance, rng)
        self._intention: Intention = scenario.intentions[scenario.start]
        self._entered = 0
        self._end_at: int | None = None
        self._follow: str | None = None
        self._want_due: int | None = None
        self._spoken = False
        self._ready_at: int | None = None
        self._visits: dict[str, int] = {}
        self._started = False
        self._goal = 0
        self._robot = 0
        self._sensed = -1
        self._observed = -2
        self._in_final_since: int | None = None
        self._shown: set[str] = set()
        self._went_wrong = False
        self._truth: list[str] = []
        self._changes = 0
        self._stop_at: int | None = None
        self._intentions: list[tuple[float, str]] = []
        self._complaint: str | None = None
        self._complaint_due = 0
        self._tap: str | None = None
        self._taps = 0
        self._tap_ticks: list[int] = []
        self._away_until = -1
        self._away_ticks = 0
        away = scenario.out_of_view
        self._away_inputs = () if away is None else tuple(
            n for n in away.inputs if n in self._sensor_names)
        self._away_p = 0.0 if away is None else min(1.0, away.per_min * self.tick_ms / 60_000)

    # intentions -------------------------------------------------------------------

    def draw_ticks(self, duration: Duration) -> int:
        """A duration drawn from ``duration``, in whole ticks (at least one)."""
        return whole_ticks(duration.draw_ms(self.rng), self.tick_ms)

    def _enter(self, name: str, t: int) -> None:
        intention = self.scenario.intentions[name]
        self._intention = intention
        self._entered = t
        self._visits[name] = self._visits.get(name, 0) + 1
        last_visit = intention.times is not None and self._visits[name] >= intention.times
        self._end_at = None
        if intention.duration is not None and not last_visit:
            self._end_at = t + self.draw_ticks(intention.duration)
            self._follow = self._draw_next(intention)
        self._ready_at = None
        self._spoken = self._speaker.idle(t - 1)
        self._want_due = None
        if intention.want is not None:
            after = intention.want_after_ms
            self._want_due = t + (0 if after == 0 else whole_ticks(after, self.tick_ms))
        for name_, sensor in self._sensors.items():
            sensor.new_episode(self.rng, intention.inputs[name_])
        self._intentions.append((t * self.tick_ms, name))

    def _draw_next(self, intention: Intention) -> str:
        names = list(intention.next)
        if len(names) == 1:
            return names[0]
        p = np.array([intention.next[n] for n in names], dtype=np.float64)
        return names[int(self.rng.choice(len(names), p=p / p.sum()))]

    # the per-tick interface ---------------------------------------------------------

    def sense(self, t: int) -> dict[str, float | bool]:
        """The inputs of tick ``t``: every input of the sketch, taps included.

        Raises:
            ValueError: ``t`` is not the tick after the last one observed.
        """
        expected = max(self._observed, -1) + 1
        if t != expected or t == self._sensed:
            raise ValueError(f"sense({t}): expected tick {expected}, in order")
        self._sensed = t
        if not self._started:
            self._started = True
            self._enter(self.scenario.start, t)
        elif self._end_at is not None and t >= self._end_at and self._follow is not None:
            self._enter(self._follow, t)
        intention = self._intention
        said = self._speaker.finished(t)
        self._spoken = self._spoken or said
        tap, self._tap = self._tap, None
        inputs: dict[str, float | bool] = {}
        for name in self._sensor_names:
            value = self._sensors[name].draw(intention.inputs[name], self.rng)
            room = self.background_db.get(name)
            if room is not None and isinstance(value, float) and not math.isnan(value):
                level = float(self.rng.uniform(room[0], room[1]))
                value = 10.0 * math.log10(10.0 ** (value / 10.0) + 10.0 ** (level / 10.0))
            sd = self.scenario.jitter.get(name)
            if sd and isinstance(value, float) and not math.isnan(value):
                value += float(self.rng.normal(0.0, sd))
            inputs[name] = value
        if self._away(t):
            for name in self._away_inputs:
                inputs[name] = FACE_INPUTS[name]
        for name, _ in self.program.feedback:
            inputs[name] = tap == name
        if SPEAKER_INPUT in self.program.inputs:
            inputs[SPEAKER_INPUT] = said
        if tap is not None:
            self._taps += 1
            self._tap_ticks.append(t)
        return {name: inputs[name] for name in self.program.inputs}

    def _away(self, t: int) -> bool:
        """Whether the person is out of the camera's view on tick ``t`` (episodes start with
        the scenario's rate while in view and last a drawn duration)."""
        if t < self._away_until:
            self._away_ticks += 1
            return True
        if self._away_p and self.rng.random() < self._away_p:
            away = self.scenario.out_of_view
            assert away is not None
            self._away_until = t + self.draw_ticks(away.ms)
            self._away_ticks += 1
            return True
        return False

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
        from sortsketch.drivers.touchscreen import tap_input
        from sortsketch.runtime.main import buttons_of

        for name, value in outputs:
            if name == "say" and isinstance(value, str):
                self._speaker.say(t, value)
            elif name == "buttons":
                self._shown = {tap_input(label) for label in buttons_of(value)}
        robot = self.states.index(state)
        came_from, changed = self._robot, robot != self._robot
        tapped = bool(self._tap_ticks) and self._tap_ticks[-1] == t
        self._robot = robot
        if t < 0:
            return
        self._update_goal(t, robot)
        self._schedule_until(t, robot, changed)
        complaint = self._judge(robot, came_from if changed else None, tapped)
        if (complaint == "back" and self._complaint != "back" and self.tapping
                and self.scenario.go_along and self.rng.random() < self.scenario.go_along):
            self._goal, self._went_wrong, complaint = robot, False, None  # follows the robot
        wish = self.states[self._goal]
        if self._truth and wish != self._truth[-1]:
            self._changes += 1
            if self._changes == self.scenario.stop_changes:
                self._stop_at = t + whole_ticks(self.scenario.tail_ms, self.tick_ms)
        self._truth.append(wish)
        if robot not in self._final:
            self._in_final_since = None
        elif self._in_final_since is None:
            self._in_final_since = t
        if self.tapping:
            self._complain(t, complaint)

    def _update_goal(self, t: int, robot: int) -> None:
        """Apply the intention's wish when due, and accept a final state if the scenario says."""
        sticky = self.scenario.accept_final and self._goal in self._final
        if self.scenario.accept_final and robot in self._final:
            self._goal, sticky = robot, True
        if self._want_due is not None and t >= self._want_due:
            want = self._intention.want
            self._want_due = None
            if not sticky and want is not None:
                if want == "next":
                    self._goal = min(self._goal + 1, len(self.states) - 1)
                else:
                    self._goal = self.states.index(want)

    def _schedule_until(self, t: int, robot: int, changed: bool) -> None:
        """``until``: once the robot has stopped speaking (``"spoken"``) and, for
        ``"asked"``, is in the state the person wants, end the intention a delay later
        (if that still holds then)."""
        intention = self._intention
        if intention.until is None or self._end_at is not None:
            return
        if changed:
            self._ready_at = None
        state = self.states[robot]
        if intention.next_by_state:
            possible = state in intention.next_by_state
        else:
            possible = bool(intention.next)
        if intention.until == "spoken":
            asked = possible and self._spoken
        else:
            asked = (possible and self._speaker.idle(t) and robot == self._goal
                     and self._goal not in self._final)
        last = intention.times is not None and self._visits.get(intention.name, 0) >= intention.times
        if not asked or last:
            return
        if self._ready_at is None:
            delay = intention.delay or self.scenario.reaction
            self._ready_at = t + (0 if delay.high == 0 else self.draw_ticks(delay))
        if t >= self._ready_at:
            follows = intention.next_by_state.get(state) or self._draw_next(intention)
            self._end_at, self._follow = t + 1, follows

    def _judge(self, robot: int, came_from: int | None, tapped: bool) -> str | None:
        """The complaint after this tick: ``"back"``, ``"next"`` or None.

        ``came_from`` is the robot's state before a change this tick (None: no
        change). A disagreement the robot's own step started, or a step that
        did not bring it closer to the wish (in the sketch's state order, the
        order ``"next"`` wishes progress in), is undone with Go back; one where
        the robot failed to follow the person, with Next. A change on the tick
        the person's tap arrived is the tap's doing: then Go back if the robot
        is now past the wish, else Next (after a wrong Go back, Next; after a
        Next that leaves the robot still behind, Next again).
        """
        goal = self._goal
        if robot == goal:
            self._went_wrong = False
            return None
        if came_from is not None and tapped:
            self._went_wrong = robot > goal
        elif came_from is not None:
            closer = abs(robot - goal) < abs(came_from - goal)
            self._went_wrong = self._went_wrong or not closer
        if self._went_wrong:
            return "back" if self._intention.back_taps else None
        return "next"

    def _complain(self, t: int, complaint: str | None) -> None:
        """Turn a lasting disagreement into a tap on the next tick, after a human delay."""
        if complaint != self._complaint:
            self._complaint = complaint
            if complaint is not None:
                self._complaint_due = t + self._delay_ticks(complaint)
        if complaint is None or t + 1 < self._complaint_due:
            return
        kind = complaint
        if self.scenario.wrong and self.rng.random() < self.scenario.wrong:
            kind = "next" if complaint == "back" else "back"
        tap = self._tap_inputs.get(kind)
        if tap is None or tap not in self._shown:
            return  # no such button on the screen: nothing to tap
        self._complaint = None  # a lasting disagreement is complained about again, later
        miss = self.scenario.miss_of(kind)
        if miss and self.rng.random() < miss:
            return
        self._tap = tap

    def _delay_ticks(self, complaint: str) -> int:
        """How long the person takes to tap for ``complaint``: the reaction delay (Go back)
        or the patience (Next), an ``early`` Next instead, plus a ``late`` extra."""
        scenario = self.scenario
        early = scenario.early
        if complaint == "next" and early and early.probability and \
                self.rng.random() < early.probability:
            ticks = round(early.ms.draw_ms(self.rng) / self.tick_ms)
        else:
            delay = scenario.patience if complaint == "next" else scenario.reaction
            ticks = self.draw_ticks(delay)
        late = scenario.late
        if late and late.probability and self.rng.random() < late.probability:
            ticks += round(late.ms.draw_ms(self.rng) / self.tick_ms)
        return ticks

    # what the run looked like -----------------------------------------------------

    def truth(self) -> list[str]:
        """The state the user wanted after each tick observed so far."""
        return list(self._truth)

    @property
    def taps(self) -> int:
        """Feedback taps made so far."""
        return self._taps

    @property
    def tap_ticks(self) -> list[int]:
        """The ticks on which the taps so far fired."""
        return list(self._tap_ticks)

    @property
    def away_ticks(self) -> int:
        """Ticks so far on which the person was out of the camera's view."""
        return self._away_ticks

    @property
    def intentions(self) -> list[tuple[float, str]]:
        """``(time_ms, intention)`` at each change of the user's intention so far."""
        return [(at, name) for k, (at, name) in enumerate(self._intentions)
                if k == 0 or self._intentions[k - 1][1] != name]

    def done(self, t: int) -> bool:
        """Whether the interaction is over after tick ``t``: the robot has been in a final
        state for the scenario's ``final_s``, the cap is reached, or (a stop rule) the
        person's wish changed ``stop_changes`` times ``tail_ms`` ago."""
        if (t + 1) * self.tick_ms >= self.max_ms:
            return True
        if self._stop_at is not None and t + 1 >= self._stop_at:
            return True
        since = self._in_final_since
        return (since is not None and t >= since
                and (t - since + 1) * self.tick_ms >= self.scenario.final_ms)


def user_for_task(task: str, rng: np.random.Generator, tick_ms: float = 100,
                  **options: object) -> SimulatedUser:
    """The simulated user of a bundled task: its bundled sketch and bundled scenario.

    Raises:
        UsageError: not a bundled task.
    """
    from sortsketch.simulation.humans import sketch_for

    program = sketch_for(task)
    return SimulatedUser(bundled_scenario(task, program), rng, tick_ms, program=program,
                         **options)  # type: ignore[arg-type]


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
        """The run's length in ticks."""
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
