"""How the simulated person's sensor inputs are drawn, tick by tick.

Each input is drawn from the person's current intention's distribution; what makes
consecutive ticks coherent is kept per input (:class:`SensorDraws`): the side of a
mirrored value, drawn once per episode, and the remaining ticks of a pause in speech.
"""

from __future__ import annotations

import math

import numpy as np

from sortsketch.simulation.scenario import Distribution

__all__ = ["SensorDraws", "whole_ticks"]


def whole_ticks(ms: float, tick_ms: float) -> int:
    """A duration in whole ticks, at least one."""
    return max(1, round(ms / tick_ms))


class SensorDraws:
    """One input's draws, keeping what makes consecutive ticks coherent: the side of a
    mirrored value (drawn once per episode) and the remaining ticks of a pause."""

    def __init__(self, tick_ms: float):
        self.tick_ms = tick_ms
        self.side = 1.0
        self.pause_ticks = 0
        self.resumed = False

    def new_episode(self, rng: np.random.Generator, dist: Distribution) -> None:
        """A new intention began: draw the side of a mirrored value again."""
        if dist.mirror:
            self.side = 1.0 if rng.random() < 0.5 else -1.0

    def draw(self, dist: Distribution, rng: np.random.Generator) -> float | bool:
        """This tick's value of an input drawn from ``dist``, pauses and all."""
        if dist.pauses is None:
            self.pause_ticks, self.resumed = 0, False
            return self._plain(dist, rng)
        pauses = dist.pauses
        if self.pause_ticks == 0 and not self.resumed and rng.random() < pauses.probability:
            self.pause_ticks = whole_ticks(pauses.ms.draw_ms(rng), self.tick_ms)
        if self.pause_ticks > 0:
            self.pause_ticks -= 1
            self.resumed = self.pause_ticks == 0  # a pause is followed by a plain tick
            return self._plain(pauses.value, rng)
        self.resumed = False
        return self._plain(dist, rng)

    def _plain(self, dist: Distribution, rng: np.random.Generator) -> float | bool:
        kind = dist.kind
        if kind == "probability":
            return bool(rng.random() < dist.a)
        if kind == "constant":
            return dist.value
        if kind == "uniform":
            value = float(rng.uniform(dist.a, dist.b))
        elif kind == "normal":
            value = float(rng.normal(dist.a, dist.b))
        else:
            value = float(dist.values[int(rng.integers(len(dist.values)))])
        if dist.mirror:
            value *= self.side
        if dist.missing and rng.random() < dist.missing:
            return math.nan
        return value
