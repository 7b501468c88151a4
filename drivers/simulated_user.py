"""Simulated-user driver: a :class:`~sortsketch.simulation.user.SimulatedUser` as every sensor.

The user is a scenario's person (``--user sim --scenario FILE``) or, for a
bundled sketch, its bundled scenario.

The sink is ``main``'s ``user`` stream (a
:class:`~sortsketch.runtime.main.TickOutput` per tick, ``t = -1`` for
``init``). On each one the user observes what the robot did and at once senses
the next tick, so the values are stamped at the start of the tick they belong
to: tick ``t + 1``'s sensor values (every tick), taps and ``sayFinished``
(only when they fire, as events are) are emitted when tick ``t`` ends. Taps
from the touchscreen page merge with these, since ``main`` merges streams of
the same name.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from reactivex import Observable, Subject
from reactivex.abc import DisposableBase

from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.simulation.scenario import Scenario, scenario_for
from sortsketch.simulation.user import SimulatedUser, user_for_task

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver


class SimulatedUserSource:
    """Streams named like the sketch's inputs, and how the interaction is going."""

    def __init__(self, user: SimulatedUser):
        """One stream per input of ``user``'s program; :meth:`setup` starts the dialogue."""
        self.user = user
        self.last_tick = -1
        self._subjects: dict[str, Subject[Any]] = {
            name: Subject() for name in user.program.inputs
        }
        self._subscription: DisposableBase | None = None

    def streams(self) -> dict[str, Observable[Any]]:
        """Input name -> what the user does on it (hot: emitted as ticks arrive)."""
        return dict(self._subjects)

    @property
    def done(self) -> bool:
        """Whether the user considers the interaction over (after the last tick seen)."""
        return self.last_tick >= 0 and self.user.done(self.last_tick)

    def setup(self, sink: Observable[Any]) -> None:
        """Watch every tick of ``sink`` and answer it with the user's inputs of the next."""
        self._subscription = sink.subscribe(self._on_tick)

    def _on_tick(self, r: Any) -> None:
        self.user.observe(r.t, r.state, r.outputs)
        self.last_tick = r.t
        if r.t >= 0 and self.user.done(r.t):
            return
        kinds = self.user.program.inputs
        for name, value in self.user.sense(r.t + 1).items():
            if kinds[name] != "event" or value:
                self._subjects[name].on_next(value)

    def dispose(self) -> None:
        """Stop watching the ticks (idempotent)."""
        if self._subscription is not None:
            self._subscription.dispose()
            self._subscription = None


def make_simulated_user_driver(
    task: str,
    seed: int | np.random.Generator,
    tick_ms: float = 100,
    *,
    program: Program | None = None,
    scenario: Scenario | None = None,
) -> Driver[Any, SimulatedUserSource]:
    """A driver for a simulated user: ``scenario``'s person for ``program``; without a
    scenario, the bundled scenario named like ``program`` (or, without a program, the
    bundled sketch and scenario of ``task``).

    Raises:
        UsageError: an unknown task, a scenario for another sketch, a bad seed or
            tick (checked now).
    """
    if isinstance(seed, bool):
        raise UsageError(f"seed must be an integer, got {seed!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if scenario is None and program is None:
        user = user_for_task(task, rng, tick_ms)
    else:
        if program is None:
            raise UsageError("a scenario needs the program it simulates a person for")
        if scenario is None:
            scenario = scenario_for(program)
        user = SimulatedUser(scenario, rng, tick_ms, program=program)

    def simulated_user_driver(sink: Observable[Any]) -> SimulatedUserSource:
        source = SimulatedUserSource(user)
        source.setup(sink)
        return source

    return simulated_user_driver
