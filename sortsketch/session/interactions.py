"""One interaction of the paper's Fig. 1 loop: on virtual time, on real time, on the robot.

- :func:`interact` runs one interaction of a sketch with the simulated user,
  recording it, on a virtual clock advanced tick by tick as fast as the CPU
  allows (the same ``main`` and drivers a live run uses, minus the hardware).
- :class:`RealtimeInteraction` runs one on real time instead: an asyncio
  loop and its scheduler, the face page served so that a person can watch and
  tap (their taps merge with the simulated user's), until the user is done or
  a duration cap.
- :class:`RobotInteraction` runs one on the robot's own devices, with a real
  person, until a final state, a cap or the page's **Done** button.

Each is an :class:`Interact`, which :func:`~sortsketch.session.loop.repair_loop`
calls once per turn; :mod:`sortsketch.session.ros` adds the ROS 2 one.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any, Protocol

from reactivex import Observable
from reactivex import operators as ops
from reactivex.abc import DisposableBase
from reactivex.scheduler import HistoricalScheduler
from reactivex.scheduler.eventloop import AsyncIOScheduler

from sortsketch.drivers.record import make_record_driver, recording_header
from sortsketch.drivers.simulated_user import SimulatedUserSource, make_simulated_user_driver
from sortsketch.drivers.touchscreen import TouchscreenSource, make_touchscreen_driver, tap_inputs
from sortsketch.engine.interpreter import Value
from sortsketch.language import Program
from sortsketch.runtime.main import Main, TickOutput, make_main
from sortsketch.runtime.run import Driver, make_time_driver, run
from sortsketch.simulation.scenario import Scenario

__all__ = [
    "DONE_LABEL",
    "VIRTUAL_EPOCH",
    "Interact",
    "Interaction",
    "OnItsOwnLoop",
    "RealtimeInteraction",
    "RobotInteraction",
    "interact",
    "max_ticks_of",
    "with_done_button",
]

VIRTUAL_EPOCH = datetime(2020, 7, 12)


@dataclass
class Interaction:
    """One recorded interaction with the simulated user."""

    path: Path | None
    states: list[str]
    truth: list[str]
    taps: int
    n_ticks: int


class Interact(Protocol):
    """One interaction of the loop: :func:`interact` or a :class:`RealtimeInteraction`."""

    def __call__(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """Run one interaction of ``program`` with ``holes``, recording it to
        ``record_path`` (with ``header_extra`` in its header), and say what happened."""
        ...


def max_ticks_of(max_ms: float | None, tick_ms: float) -> float:
    """The number of ticks a cap of ``max_ms`` allows (at least one; ``inf`` for no cap)."""
    if max_ms is None:
        return math.inf
    if not max_ms > 0:
        raise ValueError(f"max_ms must be > 0, got {max_ms}")
    return max(1, math.ceil(max_ms / tick_ms - 1e-9))


def _interaction_drivers(
    program: Program,
    holes: Mapping[str, Value],
    seed: int,
    record_path: Path | None,
    header_extra: Mapping[str, Any],
    scheduler: Any,
    scenario: Scenario | None = None,
) -> dict[str, Driver]:
    """The clock, the simulated user (``scenario``'s person, else the bundled sketch's)
    and (with a path) the record driver of one interaction."""
    drivers: dict[str, Driver] = {
        "time": make_time_driver(scheduler),
        "user": make_simulated_user_driver(
            program.name, seed, program.tick_ms, program=program, scenario=scenario
        ),
    }
    if record_path is not None:
        extra = dict(header_extra)
        if scenario is not None:
            extra.setdefault("scenario", Path(scenario.path).name)
        header = recording_header(program, holes, user="sim", seed=seed, **extra)
        drivers["record"] = make_record_driver(record_path, header)
    return drivers


def _probed(program: Program, holes: Mapping[str, Value],
            on_tick: Callable[[TickOutput], None]) -> Main:
    """``make_main(program, holes)`` with ``on_tick`` subscribed to its ``ticks`` sink."""
    main = make_main(program, holes)

    def with_probe(sources: Mapping[str, Any]) -> dict[str, Observable[Any]]:
        sinks = main(sources)
        sinks["ticks"].subscribe(on_tick)
        return sinks

    return with_probe


def interact(
    program: Program,
    holes: Mapping[str, Value],
    seed: int,
    record_path: Path | None,
    *,
    extra_drivers: Mapping[str, Driver] | None = None,
    header_extra: Mapping[str, Any] | None = None,
    max_ms: float | None = None,
    scenario: Scenario | None = None,
) -> Interaction:
    """Run ``program`` with the simulated user (``scenario``'s person; by default the
    bundled sketch's bundled one) until they are done (or ``max_ms``), on virtual time."""
    scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
    bound = program.bind(holes)
    max_ticks = max_ticks_of(max_ms, program.tick_ms)
    drivers = _interaction_drivers(
        program, bound, seed, record_path, header_extra or {}, scheduler, scenario
    )
    drivers.update(extra_drivers or {})
    states: list[str] = []
    running = run(_probed(program, bound, lambda r: states.append(r.state)), drivers)
    user: SimulatedUserSource = running.sources["user"]
    step = timedelta(milliseconds=program.tick_ms)
    try:
        while not user.done and len(states) < max_ticks:
            scheduler.advance_by(step)
    finally:
        running.dispose()
    return Interaction(record_path, states, user.user.truth(), user.user.taps, len(states))


class OnItsOwnLoop:
    """An :class:`Interact` whose interaction is a coroutine, :meth:`interact`: each
    call runs it to its end on a fresh asyncio loop (blocking for as long as it takes
    in real time), so the loop can call it like :func:`interact`."""

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """The interaction, on the running loop (each subclass has its own)."""
        raise NotImplementedError

    def __call__(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """Run :meth:`interact` to its end on a fresh asyncio loop."""
        return asyncio.run(
            self.interact(program, holes, seed, record_path, header_extra=header_extra)
        )

    # where the face page is served and whom it tells: fields of every subclass
    host: str
    port: int
    allow_remote: bool
    token: str | None
    on_start: Callable[[str], None] | None

    def page_driver(self, taps: Sequence[str]) -> Driver[dict[str, Any], TouchscreenSource]:
        """The touchscreen driver of the face page at :attr:`host`:attr:`port`, firing ``taps``.

        Raises:
            UsageError: a bad address, or beyond loopback without :attr:`allow_remote`.
        """
        return make_touchscreen_driver(taps, self.host, self.port,
                                       allow_remote=self.allow_remote, token=self.token)

    def check(self) -> None:
        """Check the flags now (a bad value is a :class:`UsageError`), opening nothing."""
        self.page_driver([])

    def page_served(self, screen: TouchscreenSource) -> None:
        """Keep the port and token the page got (an open page reconnects to the next
        interaction there) and tell :attr:`on_start` its URL."""
        self.port, self.token = screen.port, screen.token
        if self.on_start is not None:
            self.on_start(screen.url)

    async def serve_until(
        self,
        main: Main,
        drivers: Mapping[str, Driver],
        over: asyncio.Event,
        record_path: Path | None,
        watch: Callable[[TouchscreenSource], Sequence[DisposableBase]] | None = None,
    ) -> None:
        """Run ``main`` with ``drivers`` and serve its face page until ``over`` is set.

        The ``screen`` source is started once the drivers are open (a
        :class:`~sortsketch.errors.SortsketchError` if its port is taken); the port and
        token it got are kept in :attr:`port` and :attr:`token`, so a page left open
        reconnects to the next interaction, and :attr:`on_start` hears its URL. ``watch``
        subscribes to the page's streams before it is served. However it ends, the
        subscriptions and the run are disposed and the page stopped; if the page was
        never served, the recording's stub at ``record_path`` is removed.
        """
        running = run(main, drivers)
        screen: TouchscreenSource = running.sources["screen"]
        subscriptions = list(watch(screen)) if watch is not None else []
        served = False
        try:
            await screen.start()  # SortsketchError if the port is taken
            served = True
            self.page_served(screen)
            await over.wait()
        finally:
            for subscription in subscriptions:
                subscription.dispose()
            running.dispose()
            await screen.stop()
            if not served and record_path is not None:
                record_path.unlink(missing_ok=True)  # no interaction: leave no stub file


@dataclass
class RealtimeInteraction(OnItsOwnLoop):
    """Interactions on real time with the face page served, as an :class:`Interact`.

    Each call runs one interaction on a fresh asyncio loop: the
    :class:`~reactivex.scheduler.eventloop.AsyncIOScheduler` is the run's clock,
    the simulated user plays the user, and the touchscreen page is served on
    ``host:port`` for the length of the interaction, so a person can watch and
    tap (their taps reach the program as the simulated user's do). The port
    and the access token found by the first call are kept, so a page left open
    reconnects by itself to the next interaction after the repair in between.

    Attributes:
        host, port: where to serve the face page (port 0: a free port, once).
        allow_remote: serve beyond loopback (then a token is required).
        token: the page's access token (generated by the driver when remote).
        max_ms: cap on each interaction's length (``None``: until the user is done).
        on_start: called with the page's URL once it is served.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    token: str | None = None
    max_ms: float | None = None
    on_start: Callable[[str], None] | None = None
    scenario: Scenario | None = None

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """The interaction on the running loop: serve, run until done or the cap, stop."""
        scheduler = AsyncIOScheduler(asyncio.get_running_loop())
        bound = program.bind(holes)
        max_ticks = max_ticks_of(self.max_ms, program.tick_ms)
        taps = tap_inputs(program)
        drivers = _interaction_drivers(
            program, bound, seed, record_path, {"clock": "real", **(header_extra or {})},
            scheduler, self.scenario,
        )
        drivers["screen"] = self.page_driver(taps)
        states: list[str] = []
        over = asyncio.Event()
        users: list[SimulatedUserSource] = []

        def on_tick(r: TickOutput) -> None:
            states.append(r.state)
            if len(states) >= max_ticks or (users and users[0].done):
                over.set()

        def with_user(sources: Mapping[str, Any]) -> dict[str, Observable[Any]]:
            users.append(sources["user"])
            return probed(sources)

        probed = _probed(program, bound, on_tick)
        await self.serve_until(with_user, drivers, over, record_path)
        user = users[0]
        return Interaction(record_path, states, user.user.truth(), user.user.taps, len(states))


DONE_LABEL = "Done"
"""The button ``run`` and ``session`` with ``--user robot`` add to the face page: the person
ends the interaction."""


def with_done_button(main: Main) -> Main:
    """``main`` with a :data:`DONE_LABEL` button after the sketch's own on the face page
    (its tap arrives on the page's ``tap_input(DONE_LABEL)`` stream, not as an input)."""

    def with_done(screen: dict[str, Any]) -> dict[str, Any]:
        return {**screen, "buttons": [*screen["buttons"], DONE_LABEL]}

    def main_with_done(sources: Mapping[str, Any]) -> dict[str, Observable[Any]]:
        sinks = dict(main(sources))
        sinks["screen"] = sinks["screen"].pipe(ops.map(with_done))
        return sinks

    return main_with_done


@dataclass
class RobotInteraction(OnItsOwnLoop):
    """Interactions on the robot, as an :class:`Interact`: the paper's loop on hardware.

    Each call runs one interaction on a fresh asyncio loop with the real drivers
    (camera, microphone, speech, the arm with ``arm``, and the touchscreen page
    on ``host:port``), recording it. It ends when the robot has been in one of
    ``final`` (default: the sketch's last state) for ``final_ms``, after
    ``max_ms``, or when the person taps the **Done** button the page shows next
    to the sketch's own buttons. The person's taps on the sketch's buttons are
    in the recording, so the repair loop derives the corrected trace from them.
    The port and token found by the first call are kept, so an open page
    reconnects to the next interaction by itself.

    There is no simulated person, so :attr:`Interaction.truth` is empty.
    """

    camera: str = "0"
    mic: str | None = None
    arm: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    token: str | None = None
    max_ms: float | None = None
    final: tuple[str, ...] | None = None
    final_ms: float = 2000.0
    on_start: Callable[[str], None] | None = None

    def check(self) -> None:
        """Check the flags now (a bad value is a :class:`UsageError`), opening nothing."""
        from sortsketch.session.robot import robot_drivers

        robot_drivers(self.camera, self.mic, self.arm, HistoricalScheduler(VIRTUAL_EPOCH))
        super().check()

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """The interaction on the running loop: open the devices, serve, run, close."""
        from sortsketch.drivers.touchscreen import tap_input
        from sortsketch.session.robot import robot_drivers

        scheduler = AsyncIOScheduler(asyncio.get_running_loop())
        bound = program.bind(holes)
        final = set(self.final or (program.states[-1],))
        unknown = sorted(final - set(program.states))
        if unknown:
            from sortsketch.errors import UsageError

            raise UsageError(f"final state '{unknown[0]}' is not a state of {program.name}")
        max_ticks = max_ticks_of(self.max_ms, program.tick_ms)
        final_ticks = max(1, math.ceil(self.final_ms / program.tick_ms - 1e-9))
        taps = tap_inputs(program)
        done_input = tap_input(DONE_LABEL)
        drivers: dict[str, Driver] = dict(robot_drivers(self.camera, self.mic, self.arm, scheduler))
        drivers["screen"] = self.page_driver([*taps, done_input])
        if record_path is not None:
            header = recording_header(program, bound, user="robot", seed=seed, clock="real",
                                      **(header_extra or {}))
            drivers["record"] = make_record_driver(record_path, header)
        drivers["time"] = make_time_driver(scheduler)  # after the devices: tick 0 once open
        states: list[str] = []
        over = asyncio.Event()
        tapped = [0]

        def on_tick(r: TickOutput) -> None:
            states.append(r.state)
            in_final = 0
            for state in reversed(states):
                if state not in final or in_final >= final_ticks:
                    break
                in_final += 1
            if len(states) >= max_ticks or in_final >= final_ticks:
                over.set()

        def watch(screen: TouchscreenSource) -> list[DisposableBase]:
            streams = screen.streams()
            count = [streams[name].subscribe(lambda _: tapped.__setitem__(0, tapped[0] + 1))
                     for name in taps if name in streams]
            return [streams[done_input].subscribe(lambda _: over.set()), *count]

        main = with_done_button(_probed(program, bound, on_tick))
        await self.serve_until(main, drivers, over, record_path, watch)
        return Interaction(record_path, states, [], tapped[0], len(states))


