"""Scenario files: a simulated person for any sketch, written as TOML (format version 2).

A scenario says who the robot meets: the person's **intentions** (what they
are doing), how long each lasts and what follows it, what every sensor input
of the sketch reads during each one, which state the person wants the robot
to be in, and how they give feedback. :class:`~sortsketch.simulation.user.SimulatedUser`
runs any sketch against any scenario; the three bundled tasks are three
bundled scenario files (``sortsketch/scenarios/*.toml``). The format is
documented in ``docs/scenarios.md``; in short::

    format = "sortsketch-scenario"
    version = 3                  # 1 and 2 are read too (no [person], no [open_loop], ...)
    start = "engaged"            # the first intention
    max_s = 120                  # the interaction's cap
    final = ["stop"]             # over this long after the robot reaches one:
    final_s = 2
    accept_final = true          # once the robot is in a final state, the person wants it

    [feedback]
    reaction_ms = [700, 1500]    # noticing the robot is wrong (uniform bounds)
    patience_ms = [1500, 3000]   # waiting for the robot to move on before Next
    miss = 0.0                   # probability of missing a tap (or { back = P, next = P })
    wrong = 0.0                  # probability of tapping the other button
    go_along = 0.0               # robot skipped ahead: follow it instead of tapping Go back
    late = { probability = 0.0, ms = [1000, 3000] }   # a tap this much later (version 3)
    early = { probability = 0.0, ms = [0, 300] }      # Next this soon, not after patience

    [person]                     # version 3: who the person is beyond their intentions
    out_of_view = { per_min = 0.0, ms = [1000, 4000] }   # leaves the camera: face inputs NaN
    background_db = { voiceLevel = [-78, -62] }          # a noisier room on an input
    jitter = { faceYawAngle = 5 }                        # noisier readings: + N(0, SD)

    [reference]                  # a well-behaved robot's holes (open-loop runs)
    maxEngagedAngle = 20

    [inputs]                     # defaults for every intention
    voiceLevel = { uniform = [-90, -75] }

    [intentions.engaged]
    want = "read"                # a state, or "next" (the state after the wanted one)
    duration_ms = [3000, 7000]
    next = { looking_away = 0.5, speaking = 0.5 }
    inputs.faceYawAngle = { uniform = [-10, 10] }

    [open_loop]                  # the Fig. 5 experiment's traces (paper Sec. IV-B)
    changes = 5                  # stop once the truth has changed this often ...
    tail_ms = 1000               # ... this long after that change
    speech = { utterance_ms = [2200, 3200] }   # each sentence U(2.2, 3.2) s
    intentions.engaged = { times = 3 }         # at most two pauses

``[open_loop]`` is the setup of the open-loop traces, over the rest of the
file: the experiment's person is the closed-loop one with these settings
replaced (:attr:`Scenario.open_loop`), so the paper's fixed stop rule and
timing do not change the repair sessions.

TOML because the standard library reads it (:mod:`tomllib`), it has
comments, and it has tables for the nested per-intention sections; JSON has
no comments and YAML needs a dependency. tomllib gives no positions for
values, so a bad value's line is found by a scan of the text for its table
and key (:func:`_line_of`); every error is ``FILE:LINE: error: MESSAGE``.

Names in a scenario (intentions, inputs, states) are names, never paths.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.language import Program

__all__ = [
    "FACE_INPUTS",
    "FORMAT",
    "SENSOR_MODELS",
    "SPEAKER_INPUT",
    "VERSION",
    "Distribution",
    "Duration",
    "Intention",
    "OutOfView",
    "Scenario",
    "Sometimes",
    "bundled_scenario",
    "bundled_scenario_names",
    "bundled_scenario_text",
    "scenario_for",
    "load_scenario",
    "with_sensor_model",
    "with_settings",
    "parse_scenario",
    "scenario_template",
]

FORMAT = "sortsketch-scenario"
VERSION = 3
READS = (1, 2, 3)
"""The versions read: 2 added ``[open_loop]`` and ``[speech] utterance_ms``; 3 added
``[person]`` and ``[feedback]``'s ``go_along``, ``late``, ``early`` and per-button ``miss``."""
SENSOR_MODELS = ("paper", "realistic")
"""How sensor values are drawn (:func:`with_sensor_model`): ``paper``, per intention as the
paper describes (Sec. IV-B: no pauses, no dropouts, no room, no leaving the camera's view);
``realistic``, everything the scenario says."""
FACE_INPUTS: dict[str, float | bool] = {
    "faceYawAngle": math.nan, "headTiltAngle": math.nan, "facePresent": False,
}
"""What the camera driver reports without a face (``drivers/camera.py`` ``STREAM_NAMES``):
the inputs that leaving the camera's view blanks, and their value then."""
SPEAKER_INPUT = "sayFinished"
"""The event the simulated speaker fires when an utterance ends; never in a scenario."""
MAX_MS = 24 * 3600 * 1000.0

_TOP_KEYS = {
    "format", "version", "description", "start", "max_s", "final", "final_s",
    "accept_final", "feedback", "speech", "reference", "inputs", "intentions", "open_loop",
    "person",
}
_FEEDBACK_KEYS = {"reaction_ms", "patience_ms", "miss", "wrong", "go_along", "late", "early"}
_FEEDBACK_V3 = ("go_along", "late", "early")
_PERSON_KEYS = {"out_of_view", "background_db", "jitter"}
_BUTTONS = ("back", "next")
_SPEECH_KEYS = {"ms_per_char", "min_ms", "utterance_ms"}
_OPEN_LOOP_KEYS = {"changes", "tail_ms", "start", "max_s", "speech", "intentions"}
_INTENTION_KEYS = {
    "want", "want_after_ms", "duration_ms", "next", "until", "delay_ms", "next_by_state",
    "times", "back_taps", "inputs", "description",
}
_DIST_KEYS = {"uniform", "normal", "choice", "mirror", "missing", "pauses", "probability"}


class _BadKeyError(Exception):
    """A problem at a key path of the scenario, located by :func:`_line_of` later."""

    def __init__(self, path: Sequence[str], message: str):
        super().__init__(message)
        self.path = tuple(path)
        self.message = message


# distributions ------------------------------------------------------------------


@dataclass(frozen=True)
class Duration:
    """A duration in ms: ``U(low, high)`` (``low == high`` for a constant)."""

    low: float
    high: float

    def draw_ms(self, rng: np.random.Generator) -> float:
        """One draw in ms (no draw from ``rng`` for a constant)."""
        return self.low if self.low == self.high else float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class Pauses:
    """Gaps in a signal (speech pauses): each plain tick starts one with ``probability``;
    a pause lasts ``ms`` and reads ``value``; a plain tick always follows it."""

    probability: float
    ms: Duration
    value: Distribution


@dataclass(frozen=True)
class Sometimes:
    """A delay that happens to some taps: with ``probability``, ``ms`` (``late``, ``early``)."""

    probability: float
    ms: Duration


@dataclass(frozen=True)
class OutOfView:
    """Leaving the camera's view: on average ``per_min`` times a minute in view, for ``ms``.

    While away, each of ``inputs`` reads what the camera driver reports without
    a face (:data:`FACE_INPUTS`: NaN angles, ``facePresent`` false).
    """

    per_min: float
    ms: Duration
    inputs: tuple[str, ...]


@dataclass(frozen=True)
class Distribution:
    """What one input reads on each tick of an intention.

    ``kind``: ``"constant"`` (``value``; NaN is "no face"), ``"uniform"`` /
    ``"normal"`` (``a, b``: bounds, or mean and SD), ``"choice"`` (``values``,
    equally likely) or ``"probability"`` (a bool or event: true with
    probability ``a``). ``mirror``: the value's sign is drawn once per episode
    of the intention (looking away to one side). ``missing``: the probability
    of NaN on a tick (the face lost). ``pauses``: see :class:`Pauses`.
    """

    kind: str
    a: float = 0.0
    b: float = 0.0
    value: float | bool = 0.0
    values: tuple[float, ...] = ()
    mirror: bool = False
    missing: float = 0.0
    pauses: Pauses | None = None


def _number(path: Sequence[str], value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _BadKeyError(path, f"{what} must be a number, not {_shown(value)}")
    return float(value)


def _finite(path: Sequence[str], value: Any, what: str) -> float:
    number = _number(path, value, what)
    if not math.isfinite(number):
        raise _BadKeyError(path, f"{what} must be finite, not {number}")
    return number


def _probability(path: Sequence[str], value: Any, what: str) -> float:
    p = _finite(path, value, what)
    if not 0 <= p <= 1:
        raise _BadKeyError(path, f"{what} must be a probability in [0, 1], not {p:g}")
    return p


def _duration(path: Sequence[str], value: Any, what: str = "a duration") -> Duration:
    """``MS`` or ``[LOW, HIGH]`` (ms, uniform), ``0 <= LOW <= HIGH <= 24 h``."""
    if isinstance(value, list):
        if len(value) != 2:
            raise _BadKeyError(path, f"{what} must be MS or [LOW, HIGH], not a list of {len(value)}")
        low, high = (_finite(path, v, what) for v in value)
    else:
        low = high = _finite(path, value, what)
    if not 0 <= low <= high <= MAX_MS:
        raise _BadKeyError(path, f"{what} must have 0 <= LOW <= HIGH <= 24 h, not [{low:g}, {high:g}]")
    return Duration(low, high)


def _distribution(path: Sequence[str], value: Any, kind: str) -> Distribution:
    """An input's distribution; ``kind`` is the input's (number, bool, event)."""
    if isinstance(value, bool):
        if kind == "number":
            raise _BadKeyError(path, f"input {path[-1]} is a number, not {_shown(value)}")
        return Distribution("constant", value=value)
    if isinstance(value, (int, float)):
        if kind != "number":
            raise _BadKeyError(path, f"input {path[-1]} is a {kind}: give true, false or "
                             "{ probability = P }")
        return Distribution("constant", value=float(value))
    if not isinstance(value, dict):
        raise _BadKeyError(path, f"a distribution must be a number or a table, not {_shown(value)}")
    unknown = sorted(set(value) - _DIST_KEYS)
    if unknown:
        raise _BadKeyError((*path, unknown[0]), f"unknown distribution key '{unknown[0]}' "
                                        f"(keys: {', '.join(sorted(_DIST_KEYS))})")
    shapes = [k for k in ("uniform", "normal", "choice", "probability") if k in value]
    if len(shapes) != 1:
        raise _BadKeyError(path, "a distribution needs exactly one of uniform, normal, choice, "
                         f"probability (got {', '.join(shapes) or 'none'})")
    shape = shapes[0]
    if kind != "number" and shape != "probability":
        raise _BadKeyError(path, f"input {path[-1]} is a {kind}: its distribution is "
                         "{ probability = P }")
    if kind == "number" and shape == "probability":
        raise _BadKeyError(path, f"input {path[-1]} is a number: probability is for bool and event inputs")
    if shape == "probability":
        if set(value) - {"probability"}:
            raise _BadKeyError(path, "a probability distribution takes no other keys")
        return Distribution("probability", a=_probability((*path, shape), value[shape],
                                                          "probability"))
    spec = value[shape]
    at = (*path, shape)
    if shape == "choice":
        if not isinstance(spec, list) or not spec:
            raise _BadKeyError(at, "choice must be a non-empty list of numbers")
        values = tuple(_number(at, v, "a choice") for v in spec)
        a = b = 0.0
    else:
        if not isinstance(spec, list) or len(spec) != 2:
            raise _BadKeyError(at, f"{shape} must be a list of two numbers, not {_shown(spec)}")
        a, b = (_finite(at, v, shape) for v in spec)
        values = ()
        if shape == "uniform" and not a <= b:
            raise _BadKeyError(at, f"uniform needs LOW <= HIGH, not [{a:g}, {b:g}]")
        if shape == "normal" and not b >= 0:
            raise _BadKeyError(at, f"normal needs a standard deviation >= 0, not {b:g}")
    mirror = value.get("mirror", False)
    if not isinstance(mirror, bool):
        raise _BadKeyError((*path, "mirror"), f"mirror must be true or false, not {_shown(mirror)}")
    missing = _probability((*path, "missing"), value.get("missing", 0.0), "missing")
    pauses = None
    if "pauses" in value:
        pauses = _pauses((*path, "pauses"), value["pauses"], kind)
    return Distribution(shape, a, b, values=values, mirror=mirror, missing=missing, pauses=pauses)


def _pauses(path: Sequence[str], value: Any, kind: str) -> Pauses:
    if not isinstance(value, dict):
        raise _BadKeyError(path, "pauses must be a table { probability, ms, value }")
    unknown = sorted(set(value) - {"probability", "ms", "value"})
    if unknown or set(value) != {"probability", "ms", "value"}:
        raise _BadKeyError(path, "pauses takes exactly probability, ms and value")
    inner = _distribution((*path, "value"), value["value"], kind)
    if inner.pauses is not None:
        raise _BadKeyError((*path, "value"), "a pause's value cannot pause again")
    return Pauses(
        _probability((*path, "probability"), value["probability"], "probability"),
        _duration((*path, "ms"), value["ms"], "a pause's length"),
        inner,
    )


# the scenario -----------------------------------------------------------------------


@dataclass(frozen=True)
class Intention:
    """One intention of the person.

    Attributes:
        name: its name (a label, never a path).
        inputs: every sensor input of the sketch → its distribution here.
        want: the state the person wants on entering it, ``"next"`` (the
            state after the one wanted, in the sketch's declaration order) or
            None (unchanged); applied ``want_after_ms`` after it begins.
        duration: how long it lasts (None: until ``until`` or forever).
        next: the intentions that may follow → probability (sums to 1).
        until: ``"asked"``: it lasts until the robot is in the wanted state
            and its speech has ended, then ``delay`` later ends; ``"spoken"``:
            until the robot's speech has ended, wherever it is.
        next_by_state: with ``until``, the robot's state → the intention that
            follows (a state not listed never ends it); else ``next`` does.
        times: it can be entered at most this often; its last visit lasts
            until the end (None: no limit).
        back_taps: whether the person taps Go back during it.
    """

    name: str
    inputs: Mapping[str, Distribution]
    want: str | None = None
    want_after_ms: float = 0.0
    duration: Duration | None = None
    next: Mapping[str, float] = field(default_factory=dict)
    until: str | None = None
    delay: Duration | None = None
    next_by_state: Mapping[str, str] = field(default_factory=dict)
    times: int | None = None
    back_taps: bool = True


@dataclass(frozen=True)
class Scenario:
    """A checked scenario for one sketch (see the module docstring for the format)."""

    path: str
    program: str
    start: str
    intentions: Mapping[str, Intention]
    max_ms: float
    final: tuple[str, ...]
    final_ms: float
    accept_final: bool
    reaction: Duration
    patience: Duration
    miss: float
    wrong: float
    ms_per_char: float
    min_speech_ms: float
    reference: Mapping[str, Any]
    utterance: Duration | None = None
    """Each utterance lasts a duration drawn from this (not by its length) when given."""
    stop_changes: int | None = None
    """Stop ``tail_ms`` after the truth has changed this often (``[open_loop] changes``)."""
    tail_ms: float = 1000.0
    open_loop: Scenario | None = None
    """The person of the open-loop runs: this scenario with ``[open_loop]`` applied
    (None: the file has no ``[open_loop]``; the open loop uses the scenario itself)."""
    miss_by: Mapping[str, float] = field(default_factory=dict)
    """Per button kind (``back``, ``next``): the probability of missing a due tap, for
    ``miss = { back = P }``; a kind not listed uses :attr:`miss`."""
    go_along: float = 0.0
    """When the robot's own transition goes wrong: the probability that the person follows
    it (wants the robot's state) instead of tapping Go back (paper Sec. IV-C)."""
    late: Sometimes | None = None
    """Taps made this much later than the reaction delay or the patience, sometimes."""
    early: Sometimes | None = None
    """A Next tapped this soon after the wish changed instead of after the patience, sometimes."""
    out_of_view: OutOfView | None = None
    background_db: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    """Input → bounds of a uniform room level (dB) heard with that input's own (powers add)."""
    jitter: Mapping[str, float] = field(default_factory=dict)
    """Input → SD of normal noise added to each reading (a noisier sensor)."""

    def miss_of(self, kind: str) -> float:
        """The probability of missing a due tap of button ``kind`` (``back``, ``next``)."""
        return self.miss_by.get(kind, self.miss)


def with_sensor_model(scenario: Scenario, model: str) -> Scenario:
    """``scenario`` with its sensors drawn as ``model`` says (one of :data:`SENSOR_MODELS`).

    ``paper``: every input drawn per intention from its distribution, as the
    paper's simulator does (Sec. IV-B): no speech pauses, no missing readings,
    no leaving the camera's view and no room level of ``[person]`` (a room the
    caller gives :class:`~sortsketch.simulation.user.SimulatedUser` still
    applies). ``realistic``: the scenario unchanged.

    Raises:
        UsageError: an unknown model.
    """
    from sortsketch.errors import UsageError

    if model not in SENSOR_MODELS:
        raise UsageError(f"unknown sensor model '{model[:40]}' (models: {', '.join(SENSOR_MODELS)})")
    if model == "realistic":
        return scenario
    plain = {
        name: replace(it, inputs={k: replace(d, pauses=None, missing=0.0)
                                  for k, d in it.inputs.items()})
        for name, it in scenario.intentions.items()
    }
    open_loop = None if scenario.open_loop is None else with_sensor_model(scenario.open_loop, model)
    return replace(scenario, intentions=plain, out_of_view=None, background_db={}, jitter={},
                   open_loop=open_loop)


def with_settings(
    scenario: Scenario, program: Program, settings: Mapping[str, Mapping[str, Any]]
) -> Scenario:
    """``scenario`` with ``settings`` over its own: the tables ``feedback`` (keys ``miss``,
    ``wrong``, ``go_along``, ``late``, ``early``) and ``person`` (``out_of_view``,
    ``background_db``, ``jitter``) as a version-3 scenario file writes them, checked the same
    way; room levels and jitter add to the scenario's, per input.

    Raises:
        SortsketchError: a bad setting, ``TABLE.KEY: MESSAGE``.
    """
    changes: dict[str, Any] = {}
    try:
        _check_keys((), settings, {"feedback", "person"})
        feedback = _table(("feedback",), settings.get("feedback", {}))
        _check_keys(("feedback",), feedback, {"miss", "wrong", *_FEEDBACK_V3})
        if "miss" in feedback:
            changes["miss"], changes["miss_by"] = _miss(feedback["miss"])
        for key in ("wrong", "go_along"):
            if key in feedback:
                changes[key] = _probability(("feedback", key), feedback[key], key)
        for key in ("late", "early"):
            if key in feedback:
                changes[key] = _sometimes(("feedback", key), feedback[key])
        person = _table(("person",), settings.get("person", {}))
        away, rooms, jitter = _person(person, program)
        if "out_of_view" in person:
            changes["out_of_view"] = away
        changes["background_db"] = {**scenario.background_db, **rooms}
        changes["jitter"] = {**scenario.jitter, **jitter}
    except _BadKeyError as bad:
        raise SortsketchError(f"{'.'.join(bad.path)}: {bad.message}") from None
    return replace(scenario, **changes)


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _name_list(names: Sequence[str]) -> str:
    return ", ".join(names) or "none"


def _table(path: Sequence[str], value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _BadKeyError(path, f"[{'.'.join(path)}] must be a table, not {_shown(value)}")
    return value


def _check_keys(path: Sequence[str], table: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        where = f"[{'.'.join(path)}]" if path else "the scenario"
        raise _BadKeyError((*path, unknown[0]), f"unknown key '{unknown[0]}' in {where} "
                                        f"(keys: {', '.join(sorted(allowed))})")


def sensor_inputs(program: Program) -> list[str]:
    """The inputs a scenario describes: all but the feedback taps and ``sayFinished``."""
    fed = {name for name, _ in program.feedback} | {SPEAKER_INPUT}
    return [name for name in program.inputs if name not in fed]


def _inputs(path: Sequence[str], table: Any, program: Program) -> dict[str, Distribution]:
    table = _table(path, table)
    fed = {name for name, _ in program.feedback}
    out: dict[str, Distribution] = {}
    for name, value in table.items():
        at = (*path, name)
        if name in fed:
            raise _BadKeyError(at, f"input {name} is a feedback tap: the person's taps fill it")
        if name == SPEAKER_INPUT and name in program.inputs:
            raise _BadKeyError(at, f"input {name} is filled by the simulated speaker")
        if name not in program.inputs:
            known = sensor_inputs(program)
            near = _nearest(name, known)
            raise _BadKeyError(at, f"unknown input '{name}': sketch {program.name} has "
                           f"{_name_list(known)}" + (f" (did you mean {near}?)" if near else ""))
        out[name] = _distribution(at, value, program.inputs[name])
    return out


def _nearest(name: str, known: Sequence[str]) -> str | None:
    import difflib

    found = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return found[0] if found else None


def _state(path: Sequence[str], value: Any, program: Program, what: str) -> str:
    if not isinstance(value, str):
        raise _BadKeyError(path, f"{what} must be a state name, not {_shown(value)}")
    if value not in program.states:
        raise _BadKeyError(path, f"{what} '{value}' is not a state of {program.name} "
                         f"({_name_list(program.states)})")
    return value


def _intention(name: str, table: Any, program: Program,
               defaults: Mapping[str, Distribution]) -> Intention:
    path = ("intentions", name)
    table = _table(path, table)
    _check_keys(path, table, _INTENTION_KEYS)
    inputs = {**defaults, **_inputs((*path, "inputs"), table.get("inputs", {}), program)}
    for input_name in sensor_inputs(program):
        if input_name not in inputs:
            if program.inputs[input_name] == "event":
                inputs[input_name] = Distribution("constant", value=False)
                continue
            raise _BadKeyError(path, f"intention '{name}' gives no distribution for input "
                             f"{input_name} (give one here or in [inputs])")
    want = table.get("want")
    if want is not None and want != "next":
        want = _state((*path, "want"), want, program, "want")
    want_after = _duration((*path, "want_after_ms"), table.get("want_after_ms", 0)).low
    duration = None
    if "duration_ms" in table:
        duration = _duration((*path, "duration_ms"), table["duration_ms"])
    nxt: dict[str, float] = {}
    if "next" in table:
        raw = table["next"]
        if isinstance(raw, str):
            raw = {raw: 1.0}
        raw = _table((*path, "next"), raw)
        nxt = {k: _probability((*path, "next", k), v, "a probability") for k, v in raw.items()}
        total = sum(nxt.values())
        if not nxt or abs(total - 1) > 1e-6:
            raise _BadKeyError((*path, "next"), f"next's probabilities must add up to 1, not {total:g}")
    until = table.get("until")
    if until is not None and until not in ("asked", "spoken"):
        raise _BadKeyError((*path, "until"), f"until must be \"asked\" or \"spoken\", not {_shown(until)}")
    by_state: dict[str, str] = {}
    if "next_by_state" in table:
        raw = _table((*path, "next_by_state"), table["next_by_state"])
        for state, follow in raw.items():
            _state((*path, "next_by_state", state), state, program, "next_by_state's")
            if not isinstance(follow, str):
                raise _BadKeyError((*path, "next_by_state", state), "next_by_state maps a state to "
                                                            "an intention's name")
            by_state[state] = follow
        if until is None:
            raise _BadKeyError((*path, "next_by_state"), "next_by_state needs until")
    if until is not None and duration is not None:
        raise _BadKeyError((*path, "until"), "an intention ends by duration_ms or by until, not both")
    if (duration is not None or until is not None) and not nxt and not by_state:
        raise _BadKeyError(path, f"intention '{name}' ends but says nothing about what follows (next)")
    if nxt and by_state:
        raise _BadKeyError((*path, "next"), "give next or next_by_state, not both")
    delay = None
    if "delay_ms" in table:
        if until is None:
            raise _BadKeyError((*path, "delay_ms"), "delay_ms needs until")
        delay = _duration((*path, "delay_ms"), table["delay_ms"])
    times = table.get("times")
    if times is not None and (isinstance(times, bool) or not isinstance(times, int) or times < 1):
        raise _BadKeyError((*path, "times"), f"times must be a whole number >= 1, not {_shown(times)}")
    back_taps = table.get("back_taps", True)
    if not isinstance(back_taps, bool):
        raise _BadKeyError((*path, "back_taps"), "back_taps must be true or false")
    return Intention(name, inputs, want, want_after, duration, nxt, until, delay, by_state,
                     times, back_taps)


def _feedback(table: Any) -> tuple[Duration, Duration, float, float]:
    table = _table(("feedback",), table)
    _check_keys(("feedback",), table, _FEEDBACK_KEYS)
    reaction = _duration(("feedback", "reaction_ms"), table.get("reaction_ms", [700, 1500]))
    patience = _duration(("feedback", "patience_ms"), table.get("patience_ms", [1500, 3000]))
    miss, _ = _miss(table.get("miss", 0.0))
    wrong = _probability(("feedback", "wrong"), table.get("wrong", 0.0), "wrong")
    return reaction, patience, miss, wrong


def _miss(value: Any) -> tuple[float, dict[str, float]]:
    """``miss = P`` (every button) or ``miss = { back = P, next = P }`` (per button)."""
    at = ("feedback", "miss")
    if not isinstance(value, dict):
        return _probability(at, value, "miss"), {}
    unknown = sorted(set(value) - set(_BUTTONS))
    if unknown or not value:
        raise _BadKeyError(at, "miss must be a probability or a table of buttons "
                               f"{{ back = P, next = P }}, not {_shown(value)}")
    return 0.0, {k: _probability((*at, k), v, f"miss.{k}") for k, v in value.items()}


def _sometimes(path: Sequence[str], value: Any) -> Sometimes:
    """``{ probability = P, ms = [LOW, HIGH] }``."""
    what = path[-1]
    if not isinstance(value, dict) or set(value) != {"probability", "ms"}:
        raise _BadKeyError(path, f"{what} must be a table {{ probability = P, ms = [LOW, HIGH] }}, "
                                 f"not {_shown(value)}")
    return Sometimes(_probability((*path, "probability"), value["probability"], "probability"),
                     _duration((*path, "ms"), value["ms"], f"{what}'s ms"))


def _person(
    table: Any, program: Program
) -> tuple[OutOfView | None, dict[str, tuple[float, float]], dict[str, float]]:
    """``[person]``: leaving the camera's view, a room level and a jitter per input."""
    table = _table(("person",), table)
    _check_keys(("person",), table, _PERSON_KEYS)
    away = None
    if "out_of_view" in table:
        at = ("person", "out_of_view")
        raw = table["out_of_view"]
        if not isinstance(raw, dict) or not {"per_min", "ms"} <= set(raw) <= {"per_min", "ms", "inputs"}:
            raise _BadKeyError(at, "out_of_view must be a table { per_min = N, ms = [LOW, HIGH] } "
                                   f"(and optionally inputs = [...]), not {_shown(raw)}")
        per_min = _finite((*at, "per_min"), raw["per_min"], "per_min")
        if not 0 <= per_min <= 600:
            raise _BadKeyError((*at, "per_min"), f"per_min must be in [0, 600], not {per_min:g}")
        camera = [n for n in FACE_INPUTS if n in sensor_inputs(program)]
        names = raw.get("inputs", camera)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise _BadKeyError((*at, "inputs"), "out_of_view's inputs must be a list of input names")
        for name in names:
            if name not in FACE_INPUTS or name not in program.inputs:
                have = [n for n in FACE_INPUTS if n in program.inputs]
                raise _BadKeyError((*at, "inputs"), f"out_of_view blanks camera inputs; '{name}' "
                                                    f"is not one of sketch {program.name}'s "
                                                    f"({_name_list(have)})")
        if not names:
            raise _BadKeyError(at, f"out_of_view: sketch {program.name} has no camera input "
                                   f"({_name_list(list(FACE_INPUTS))})")
        away = OutOfView(per_min, _duration((*at, "ms"), raw["ms"], "out_of_view's ms"),
                         tuple(names))
    rooms: dict[str, tuple[float, float]] = {}
    if "background_db" in table:
        at = ("person", "background_db")
        raw = _table(at, table["background_db"])
        for name, bounds in raw.items():
            if program.inputs.get(name) != "number" or name not in sensor_inputs(program):
                numbers = [n for n in sensor_inputs(program) if program.inputs[n] == "number"]
                raise _BadKeyError((*at, name), f"background_db is for number inputs; '{name}' "
                                                f"is not one of sketch {program.name}'s "
                                                f"({_name_list(numbers)})")
            if not isinstance(bounds, list) or len(bounds) != 2:
                raise _BadKeyError((*at, name), f"a room level must be [LOW, HIGH] in dB, not "
                                                f"{_shown(bounds)}")
            low, high = (_finite((*at, name), v, "a room level") for v in bounds)
            if not low <= high:
                raise _BadKeyError((*at, name), f"a room level needs LOW <= HIGH, not "
                                                f"[{low:g}, {high:g}]")
            rooms[name] = (low, high)
    jitter: dict[str, float] = {}
    if "jitter" in table:
        at = ("person", "jitter")
        for name, sd in _table(at, table["jitter"]).items():
            if program.inputs.get(name) != "number" or name not in sensor_inputs(program):
                numbers = [n for n in sensor_inputs(program) if program.inputs[n] == "number"]
                raise _BadKeyError((*at, name), f"jitter is for number inputs; '{name}' is not "
                                                f"one of sketch {program.name}'s "
                                                f"({_name_list(numbers)})")
            jitter[name] = _finite((*at, name), sd, "a jitter")
            if jitter[name] < 0:
                raise _BadKeyError((*at, name), f"a jitter is a standard deviation >= 0, not "
                                                f"{jitter[name]:g}")
    return away, rooms, jitter


def _reference(table: Any, program: Program, strict: bool) -> dict[str, Any]:
    table = _table(("reference",), table)
    out: dict[str, Any] = {}
    names = [h.name for h in program.holes]
    for name, value in table.items():
        if name not in names:
            if not strict:
                continue
            raise _BadKeyError(("reference", name), f"unknown hole '{name}' ({_name_list(names)})")
        try:
            out[name] = program.hole(name).check_value(value)
        except SortsketchError as e:
            raise _BadKeyError(("reference", name), str(e)) from None
    return out


def _build(data: dict[str, Any], program: Program, path: str, strict: bool) -> Scenario:
    _check_keys((), data, _TOP_KEYS)
    if data.get("format") != FORMAT:
        raise _BadKeyError(("format",), f"not a scenario: format must be \"{FORMAT}\"")
    version = data.get("version")
    if isinstance(version, bool) or version not in READS:
        raise _BadKeyError(("version",), f"scenario version {_shown(version)} is not supported "
                                 f"(this sortsketch reads versions "
                                 f"{', '.join(map(str, READS))})")
    if version < 2:
        for newer in (("open_loop",), ("speech", "utterance_ms")):
            if _holds(data, newer):
                raise _BadKeyError(newer, f"{'.'.join(newer)} needs version = 2")
    if version < 3:
        feedback = data.get("feedback")
        newer3: list[tuple[str, ...]] = [("person",), *(("feedback", k) for k in _FEEDBACK_V3)]
        if isinstance(feedback, dict) and isinstance(feedback.get("miss"), dict):
            newer3.append(("feedback", "miss"))
        for at in newer3:
            if _holds(data, at):
                what = "a per-button miss" if at == ("feedback", "miss") else ".".join(at)
                raise _BadKeyError(at, f"{what} needs version = 3")
    defaults = _inputs(("inputs",), data.get("inputs", {}), program)
    raw = _table(("intentions",), data.get("intentions", {}))
    if not raw:
        raise _BadKeyError(("intentions",), "a scenario needs at least one [intentions.NAME]")
    intentions = {name: _intention(name, table, program, defaults) for name, table in raw.items()}
    for it in intentions.values():
        for key, names in (("next", list(it.next)), ("next_by_state", list(it.next_by_state.values()))):
            for follow in names:
                if follow not in intentions:
                    at = ("intentions", it.name, key)
                    raise _BadKeyError(at, f"unknown intention '{follow}' (intentions: "
                                   f"{_name_list(list(intentions))})")
    start = data.get("start", next(iter(intentions)))
    if not isinstance(start, str) or start not in intentions:
        raise _BadKeyError(("start",), f"start must name an intention ({_name_list(list(intentions))})")
    max_s = _finite(("max_s",), data.get("max_s", 120), "max_s")
    if not 0 < max_s <= 24 * 3600:
        raise _BadKeyError(("max_s",), f"max_s must be in (0, 86400], not {max_s:g}")
    final_raw = data.get("final", [program.states[-1]])
    if not isinstance(final_raw, list):
        raise _BadKeyError(("final",), "final must be a list of states")
    final = tuple(_state(("final",), s, program, "final state") for s in final_raw)
    final_s = _finite(("final_s",), data.get("final_s", 2), "final_s")
    if not 0 <= final_s <= 3600:
        raise _BadKeyError(("final_s",), f"final_s must be in [0, 3600], not {final_s:g}")
    accept = data.get("accept_final", False)
    if not isinstance(accept, bool):
        raise _BadKeyError(("accept_final",), "accept_final must be true or false")
    reaction, patience, miss, wrong = _feedback(data.get("feedback", {}))
    speech = _table(("speech",), data.get("speech", {}))
    _check_keys(("speech",), speech, _SPEECH_KEYS)
    per_char = _finite(("speech", "ms_per_char"), speech.get("ms_per_char", 60), "ms_per_char")
    min_ms = _finite(("speech", "min_ms"), speech.get("min_ms", 800), "min_ms")
    if per_char < 0 or min_ms < 0:
        raise _BadKeyError(("speech",), "speech durations must be >= 0")
    utterance = None
    if "utterance_ms" in speech:
        utterance = _duration(("speech", "utterance_ms"), speech["utterance_ms"],
                              "an utterance's length")
    feedback = _table(("feedback",), data.get("feedback", {}))
    _, miss_by = _miss(feedback.get("miss", 0.0))
    go_along = _probability(("feedback", "go_along"), feedback.get("go_along", 0.0), "go_along")
    late = early = None
    if "late" in feedback:
        late = _sometimes(("feedback", "late"), feedback["late"])
    if "early" in feedback:
        early = _sometimes(("feedback", "early"), feedback["early"])
    away, rooms, jitter = _person(data.get("person", {}), program)
    scenario = Scenario(
        path, program.name, start, intentions, max_s * 1000, final, final_s * 1000, accept,
        reaction, patience, miss, wrong, per_char, min_ms,
        _reference(data.get("reference", {}), program, strict), utterance,
        miss_by=miss_by, go_along=go_along, late=late, early=early, out_of_view=away,
        background_db=rooms, jitter=jitter,
    )
    if "open_loop" in data:
        scenario = replace(scenario, open_loop=_open_loop(data, program, path, strict))
    return scenario


def _open_loop(data: dict[str, Any], program: Program, path: str, strict: bool) -> Scenario:
    """The scenario with ``[open_loop]`` applied: its ``start``, ``max_s``, ``speech`` keys and
    ``intentions.NAME`` keys replace the file's; ``changes`` and ``tail_ms`` set the stop rule.

    A problem in a replaced value is located at its ``[open_loop]`` line.
    """
    over = _table(("open_loop",), data["open_loop"])
    _check_keys(("open_loop",), over, _OPEN_LOOP_KEYS)
    merged = {key: value for key, value in data.items() if key != "open_loop"}
    for key in ("start", "max_s"):
        if key in over:
            merged[key] = over[key]
    if "speech" in over:
        merged["speech"] = {**_table(("speech",), data.get("speech", {})),
                            **_table(("open_loop", "speech"), over["speech"])}
    if "intentions" in over:
        own = _table(("intentions",), data.get("intentions", {}))
        changed = _table(("open_loop", "intentions"), over["intentions"])
        intentions = dict(own)
        for name, table in changed.items():
            if name not in own:
                raise _BadKeyError(("open_loop", "intentions", name),
                                   f"[open_loop] changes intention '{name}', which the scenario "
                                   f"does not define ({_name_list(list(own))})")
            intentions[name] = {**_table(("intentions", name), own[name]),
                                **_table(("open_loop", "intentions", name), table)}
        merged["intentions"] = intentions
    try:
        scenario = _build(merged, program, path, strict)
    except _BadKeyError as bad:
        if _holds(over, bad.path):
            raise _BadKeyError(("open_loop", *bad.path), bad.message) from None
        raise
    changes = over.get("changes")
    if changes is not None and (isinstance(changes, bool) or not isinstance(changes, int)
                                or changes < 1):
        raise _BadKeyError(("open_loop", "changes"), "changes must be a whole number >= 1, "
                                                     f"not {_shown(changes)}")
    tail = _duration(("open_loop", "tail_ms"), over.get("tail_ms", 1000), "tail_ms")
    if tail.low != tail.high:
        raise _BadKeyError(("open_loop", "tail_ms"), "tail_ms must be one number of ms")
    return replace(scenario, stop_changes=changes, tail_ms=tail.low)


def _holds(table: Any, path: Sequence[str]) -> bool:
    """Whether the nested ``table`` has a value at ``path`` or at one of its prefixes."""
    for key in path:
        if not isinstance(table, dict) or key not in table:
            return False
        table = table[key]
    return True


# locating problems ------------------------------------------------------------------

_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-.\"' ]+?)\s*=")


def _split_key(text: str) -> tuple[str, ...]:
    return tuple(part.strip().strip("\"'") for part in text.split("."))


def _line_of(text: str, path: Sequence[str]) -> int | None:
    """The line of ``path`` (a table or key) in TOML ``text``: the best match of a scan
    that follows ``[table]`` headers and ``key =`` lines (inline tables: their key's line)."""
    best, best_len = None, 0
    table: tuple[str, ...] = ()
    target = tuple(path)
    for number, line in enumerate(text.splitlines(), start=1):
        header = _HEADER.match(line)
        if header:
            table = _split_key(header.group(1))
            full = table
        else:
            key = _KEY.match(line)
            if not key:
                continue
            full = table + _split_key(key.group(1))
        common = 0
        for a, b in zip(full, target, strict=False):
            if a != b:
                break
            common += 1
        if common == len(full) and common > best_len:
            best, best_len = number, common
    return best


def parse_scenario(
    text: str, program: Program, path: str = "<scenario>", *, strict_reference: bool = True
) -> Scenario:
    """Parse and check scenario ``text`` against ``program``.

    ``strict_reference=False`` ignores ``[reference]`` holes the sketch lacks (a
    bundled task's scenario for a cut-down copy of its sketch, e.g. the README's).

    Raises:
        TraceFormatError: ``PATH:LINE: error: ...`` (or ``PATH: error: ...`` when
            the problem has no line, e.g. a missing key).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        message = str(e)
        found = re.search(r"\(at line (\d+), column \d+\)", message)
        line = int(found.group(1)) if found else None
        message = re.sub(r"\s*\(at (line \d+, column \d+|end of document)\)", "", message)
        raise TraceFormatError(path, line, f"not valid TOML: {message}") from None
    try:
        return _build(data, program, path, strict_reference)
    except _BadKeyError as bad:
        raise TraceFormatError(path, _line_of(text, bad.path), bad.message) from None


def load_scenario(path: str | Path, program: Program) -> Scenario:
    """Read and check the scenario file ``path`` for ``program`` (within the data limits)."""
    from sortsketch.limits import read_input_bytes

    data = read_input_bytes(path, "scenario")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise TraceFormatError(str(path), None, f"not UTF-8 text (byte {e.start})") from None
    return parse_scenario(text, program, str(path))


def bundled_scenario_names() -> list[str]:
    """The bundled scenarios (``sortsketch/scenarios/NAME.toml``), by name."""
    folder = resources.files("sortsketch.scenarios")
    return sorted(e.name[:-5] for e in folder.iterdir() if e.name.endswith(".toml"))


def bundled_scenario_text(name: str) -> str:
    """The text of the bundled scenario ``name`` (a name, never a path).

    Raises:
        SortsketchError: no bundled scenario of that name.
    """
    names = bundled_scenario_names()
    if name not in names:
        raise SortsketchError(f"no bundled scenario '{name[:40]}' (scenarios: {', '.join(names)})")
    return resources.files("sortsketch.scenarios").joinpath(f"{name}.toml").read_text("utf-8")


def bundled_scenario(name: str, program: Program) -> Scenario:
    """The bundled scenario ``name`` checked against ``program`` (its reference holes
    that ``program`` lacks are ignored)."""
    return parse_scenario(bundled_scenario_text(name), program, f"<bundled scenario {name}>",
                          strict_reference=False)


def scenario_for(program: Program) -> Scenario:
    """The bundled scenario of the task ``program`` is named like.

    Raises:
        SortsketchError: no bundled scenario has that name (the message says how to
            write one).
    """
    if program.name not in bundled_scenario_names():
        raise SortsketchError(
            f"sketch {program.name} has no scenario for the simulated user: give "
            f"--scenario FILE (write one with: sortsketch scenario new {program.filename} "
            f"--out {program.name}.toml), or make a behaviour folder (sortsketch new NAME)"
        )
    return bundled_scenario(program.name, program)


# a starting scenario -------------------------------------------------------------


def _toml_key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else '"' + name + '"'


def _guess(name: str, kind: str) -> str:
    """A starting distribution for an input, by what its name suggests."""
    if kind != "number":
        return "{ probability = 0.0 }" if kind == "event" else "false"
    lowered = name.lower()
    if "yaw" in lowered or "angle" in lowered or "tilt" in lowered:
        return "{ uniform = [-10, 10] }   # degrees"
    if "voice" in lowered or "level" in lowered or "db" in lowered:
        return "{ uniform = [-90, -75] }  # dB, about SPL - 120: a quiet room"
    if "present" in lowered:
        return "1"
    return "{ uniform = [0, 1] }      # EDIT: the range this input reads"


def scenario_template(program: Program) -> str:
    """A starting scenario for ``program``: two intentions, one section per sensor input.

    The text parses (a test reads it back); the person in it wants the
    sketch's first state, then its next ones, and every input reads a guess
    from its name that the comments ask to edit.
    """
    inputs = sensor_inputs(program)
    first = program.states[0]
    second = program.states[1] if len(program.states) > 1 else first
    lines = [
        f"# A simulated person for sketch {program.name} (docs/scenarios.md has the format).",
        "# Edit the intentions, what each one makes the sensors read, and the state",
        "# the person wants the robot in during each.",
        f'format = "{FORMAT}"',
        f"version = {VERSION}",
        'start = "first"',
        "max_s = 60                     # the interaction's cap",
        f'final = ["{program.states[-1]}"]          # over {2} s after the robot reaches it',
        "",
        "[feedback]",
        "reaction_ms = [700, 1500]      # noticing that the robot is wrong",
        "patience_ms = [1500, 3000]     # waiting for it to move on before tapping Next",
        "miss = 0.0                     # probability of missing a tap",
        "wrong = 0.0                    # probability of tapping the other button",
        "",
        "[reference]                    # holes of a robot that behaves well (open-loop runs)",
    ]
    lines += [f"# {h.name} = ..." for h in program.holes]
    lines += ["", "# Defaults for every intention: one line per input of the sketch.", "[inputs]"]
    lines += [f"{_toml_key(name)} = {_guess(name, program.inputs[name])}" for name in inputs]
    lines += [
        "",
        "[intentions.first]",
        f'want = "{first}"',
        "duration_ms = [3000, 6000]",
        'next = { second = 1.0 }',
        "",
        "[intentions.second]",
        f'want = "{second}"               # or "next": the state after the one wanted',
        "duration_ms = [3000, 6000]",
        'next = { first = 1.0 }',
        "[intentions.second.inputs]     # what differs during this intention",
    ]
    lines += [f"# {_toml_key(name)} = ..." for name in inputs]
    return "\n".join(lines) + "\n"
