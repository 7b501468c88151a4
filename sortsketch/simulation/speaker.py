"""The simulated robot's speaker: queued utterances, each firing ``sayFinished`` when it ends.

The simulated person stands in for the robot's speaker (:mod:`sortsketch.simulation.user`):
each ``say`` is spoken for ``max(min_ms, ms_per_char * len(text))`` (or a duration drawn
from the scenario's ``utterance_ms``), starting when it is said or when the one before
ends, whichever is later, as the speech driver queues them.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from sortsketch.simulation.scenario import Duration

__all__ = ["Speaker"]


class Speaker:
    """The robot's speaker: queued utterances, each firing ``sayFinished`` when it ends."""

    def __init__(self, tick_ms: float, ms_per_char: float, min_ms: float,
                 utterance: Duration | None = None, rng: np.random.Generator | None = None):
        self.tick_ms = tick_ms
        self.ms_per_char = ms_per_char
        self.min_ms = min_ms
        self.utterance = utterance
        self.rng = rng
        self._free_ms = 0.0
        self._pending: deque[int] = deque()

    def say(self, t: int, text: str) -> int:
        """Queue ``text`` said on tick ``t`` (-1 for init); the tick its ``sayFinished`` fires."""
        start = max((t + 1) * self.tick_ms, self._free_ms)
        if self.utterance is not None and self.rng is not None:
            length = self.utterance.draw_ms(self.rng)
        else:
            length = max(self.min_ms, self.ms_per_char * len(text))
        self._free_ms = start + length
        tick = math.floor(self._free_ms / self.tick_ms)
        self._pending.append(tick)
        return tick

    def finished(self, t: int) -> bool:
        """Whether an utterance ends during tick ``t`` (ticks are asked in order)."""
        fired = False
        while self._pending and self._pending[0] <= t:
            fired = self._pending.popleft() == t or fired
        return fired

    def idle(self, t: int) -> bool:
        """Whether everything said has ended by tick ``t`` (its ``sayFinished`` fired)."""
        return math.floor(self._free_ms / self.tick_ms) <= t
