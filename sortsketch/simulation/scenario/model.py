"""A scenario's data model: the checked, frozen form of a scenario file.

:class:`Scenario` holds the person (:class:`Intention` by name, how they give
feedback, who they are beyond their intentions); :class:`Distribution` says what
one input reads during an intention. Nothing here reads TOML: the readers
(:mod:`sortsketch.simulation.scenario.parse`) build these, and
:class:`~sortsketch.simulation.user.SimulatedUser` runs them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sortsketch.language import Program

__all__ = [
    "FACE_INPUTS",
    "FORMAT",
    "MAX_MS",
    "READS",
    "SPEAKER_INPUT",
    "VERSION",
    "Distribution",
    "Duration",
    "Intention",
    "OutOfView",
    "Pauses",
    "Scenario",
    "Sometimes",
    "sensor_inputs",
]


FORMAT = "sortsketch-scenario"
VERSION = 3
READS = (1, 2, 3)
"""The versions read: 2 added ``[open_loop]`` and ``[speech] utterance_ms``; 3 added
``[person]`` and ``[feedback]``'s ``go_along``, ``late``, ``early`` and per-button ``miss``."""
FACE_INPUTS: dict[str, float | bool] = {
    "faceYawAngle": math.nan, "headTiltAngle": math.nan, "facePresent": False,
}
"""What the camera driver reports without a face (``drivers/camera.py`` ``STREAM_NAMES``):
the inputs that leaving the camera's view blanks, and their value then."""
SPEAKER_INPUT = "sayFinished"
"""The event the simulated speaker fires when an utterance ends; never in a scenario."""
MAX_MS = 24 * 3600 * 1000.0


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


def sensor_inputs(program: Program) -> list[str]:
    """The inputs a scenario describes: all but the feedback taps and ``sayFinished``."""
    fed = {name for name, _ in program.feedback} | {SPEAKER_INPUT}
    return [name for name in program.inputs if name not in fed]
