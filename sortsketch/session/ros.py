"""Running a sketch on a ROS 2 robot: a live run, and the session loop's interaction.

- :func:`with_ros_sink` gives ``main`` the sink the ROS driver listens to: every tick
  result (``init`` included), from which it publishes the mapped outputs and the state.
- :func:`run_on_ros` runs a sketch on the running asyncio loop with the ROS driver of a
  mapping (and any other drivers: the touchscreen for taps, the robot's devices), the
  loop's :class:`~reactivex.scheduler.eventloop.AsyncIOScheduler` as the clock, the
  record driver writing the run, until a duration or a stop event; every driver is
  disposed however it ends (the node destroyed, rclpy shut down, the recording closed).
- :class:`RosInteraction` is one interaction of
  :func:`~sortsketch.session.loop.repair_loop` on the robot: a real person, reached
  through the robot's topics, instead of the simulated user; the taps come from a mapped
  topic or the face page.

Both read no clock: rclpy callbacks hand messages to the loop, the tick sampler samples
them on the loop's scheduler, exactly as it samples every other source.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reactivex.scheduler.eventloop import AsyncIOScheduler

from sortsketch.drivers.record import make_record_driver, recording_header
from sortsketch.drivers.ros2 import RosMapping, make_ros_driver
from sortsketch.engine.interpreter import Value
from sortsketch.language import Program
from sortsketch.runtime.main import Main, TickOutput, make_main
from sortsketch.runtime.run import Driver, Running, make_time_driver, run
from sortsketch.session.interactions import Interaction, OnItsOwnLoop, max_ticks_of

ROS_DRIVER = "ros"
"""The name of the ROS driver (and of the sink :func:`with_ros_sink` adds)."""


def with_ros_sink(main: Main) -> Main:
    """``main`` with a ``ros`` sink: every :class:`TickOutput`, ``init``'s included
    (the ROS driver publishes the outputs of each and the state when it changes)."""

    def main_with_ros(sources: Mapping[str, Any]) -> dict[str, Any]:
        sinks = main(sources)
        sinks[ROS_DRIVER] = sinks["user"]
        return sinks

    return main_with_ros


@dataclass
class RosRun:
    """What a run on ROS did, tick by tick.

    Attributes:
        states: the state after each tick.
        inputs: the sampled inputs of each tick.
        outputs: ``(tick, name, value)`` of every output (``-1``: ``init``).
        taps: ticks on which a feedback input fired.
        path: the recording, if one was made.
    """

    states: list[str] = field(default_factory=list)
    inputs: list[Mapping[str, Any]] = field(default_factory=list)
    outputs: list[tuple[int, str, Value]] = field(default_factory=list)
    taps: int = 0
    path: Path | None = None

    @property
    def n_ticks(self) -> int:
        """How many ticks ran."""
        return len(self.states)


async def run_on_ros(
    program: Program,
    holes: Mapping[str, Value],
    mapping: RosMapping,
    *,
    max_ms: float | None = None,
    record_path: Path | None = None,
    header: Mapping[str, Any] | None = None,
    extra_drivers: Mapping[str, Driver] | None = None,
    stop: asyncio.Event | None = None,
    on_tick: Callable[[TickOutput], None] | None = None,
    on_start: Callable[[Mapping[str, Any]], None] | None = None,
) -> RosRun:
    """Run ``program`` with ``holes`` on ROS until ``max_ms`` of ticks or ``stop`` is set.

    Drivers are opened in order, ``extra_drivers`` first (devices), then the ROS node,
    the recording and the clock; a source with ``start``/``stop`` coroutines (the
    touchscreen) is started after they are open and stopped at the end. ``run`` closes
    the ones already open if one fails to open.

    Args:
        program, holes: the sketch and its holes (checked before anything opens).
        mapping: from :func:`~sortsketch.drivers.ros2.load_mapping`.
        max_ms: how long to run (``None``: until ``stop``).
        record_path: where to record (``None``: no recording).
        header: extra header fields of the recording.
        extra_drivers: other drivers to run beside the ROS one.
        stop: set it to end the run early (a signal handler, a test).
        on_tick: called with each tick's result on the loop.
        on_start: called with the sources once every driver is open and served.

    Returns:
        The :class:`RosRun`, also when ``stop`` ended it.

    Raises:
        SortsketchError: the node (or another driver) cannot be opened.
    """
    if max_ms is None and stop is None:
        raise ValueError("run_on_ros needs max_ms or a stop event")
    loop = asyncio.get_running_loop()
    scheduler = AsyncIOScheduler(loop)
    bound = program.bind(holes)
    main = with_ros_sink(make_main(program, bound))
    max_ticks = max_ticks_of(max_ms, program.tick_ms) if max_ms is not None else math.inf
    result = RosRun(path=record_path)
    over = stop or asyncio.Event()
    probe = _probe(result, program, max_ticks, over, on_tick)

    def probed(sources: Mapping[str, Any]) -> dict[str, Any]:
        sinks = main(sources)
        sinks["user"].subscribe(probe)
        return sinks

    drivers: dict[str, Driver] = dict(extra_drivers or {})
    drivers[ROS_DRIVER] = make_ros_driver(mapping, scheduler, loop.call_soon_threadsafe)
    if record_path is not None:
        fields = {"user": "ros", "clock": "real", "ros_node": mapping.node, **(header or {})}
        drivers["record"] = make_record_driver(record_path, recording_header(program, bound, **fields))
    drivers["time"] = make_time_driver(scheduler)  # last: tick 0 starts once all are open
    await _serve_until(run(probed, drivers), over, on_start)
    return result


def _probe(
    result: RosRun,
    program: Program,
    max_ticks: float,
    over: asyncio.Event,
    on_tick: Callable[[TickOutput], None] | None,
) -> Callable[[TickOutput], None]:
    """What :func:`run_on_ros` does with each tick's result: add it to ``result``,
    hand it to ``on_tick``, and set ``over`` once ``max_ticks`` ticks have run
    (``init``'s outputs are kept, but it is no tick)."""
    feedback = {name for name, _kind in program.feedback}

    def probe(r: TickOutput) -> None:
        result.outputs.extend((r.t, name, value) for name, value in r.outputs)
        if r.t < 0:
            return
        result.states.append(r.state)
        result.inputs.append(r.inputs)
        result.taps += any(r.inputs.get(name) is True for name in feedback)
        if on_tick is not None:
            on_tick(r)
        if len(result.states) >= max_ticks:
            over.set()

    return probe


async def _serve_until(
    running: Running,
    over: asyncio.Event,
    on_start: Callable[[Mapping[str, Any]], None] | None,
) -> None:
    """Start the sources that serve something (``start``/``stop`` coroutines: the
    touchscreen), call ``on_start``, wait for ``over``; then dispose every driver
    and stop the sources started, however the wait ended."""
    served = [s for s in running.sources.values() if callable(getattr(s, "start", None))
              and asyncio.iscoroutinefunction(s.start)]
    started: list[Any] = []
    try:
        for source in served:
            await source.start()
            started.append(source)
        if on_start is not None:
            on_start(running.sources)
        await over.wait()
    finally:
        try:
            running.dispose()
        finally:
            for source in reversed(started):
                with contextlib.suppress(Exception):
                    await source.stop()


@dataclass
class RosInteraction(OnItsOwnLoop):
    """One interaction of the repair loop on a ROS 2 robot, as an
    :class:`~sortsketch.session.interactions.Interact`.

    The person in front of the robot is the user: their face, voice and taps arrive on
    the mapping's topics (and taps from the face page too, served when ``page`` is
    set). There is no simulated user, so no known wish: the
    interaction's ``truth`` is empty, and it lasts ``max_ms``.

    Attributes:
        mapping: the checked mapping.
        max_ms: the length of each interaction, in ms.
        page: serve the face page at ``host:port`` (beyond loopback with
            ``allow_remote``). The port (port 0: a free one) and access token the first
            interaction got are kept, so a page left open reconnects to the next
            interaction by itself.
        on_start: called with the face page's URL once it is served.
        token: the page's access token (generated by the driver when remote).
    """

    mapping: RosMapping
    max_ms: float
    page: bool = False
    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    on_start: Callable[[str], None] | None = None
    token: str | None = None

    async def interact(
        self,
        program: Program,
        holes: Mapping[str, Value],
        seed: int,
        record_path: Path | None,
        *,
        header_extra: Mapping[str, Any] | None = None,
    ) -> Interaction:
        """The interaction on the running loop."""
        from sortsketch.drivers.touchscreen import tap_inputs

        # every tap, mapped or not: the page's and the robot's merge, as in ``run``
        extra: dict[str, Driver] = {"screen": self.page_driver(tap_inputs(program))} \
            if self.page else {}
        header = {"seed": seed, **(header_extra or {})}
        result = await run_on_ros(program, holes, self.mapping, max_ms=self.max_ms,
                                  record_path=record_path, header=header, extra_drivers=extra,
                                  on_start=self._announce)
        return Interaction(record_path, result.states, [], result.taps, result.n_ticks)

    def _announce(self, sources: Mapping[str, Any]) -> None:
        if self.page:
            self.page_served(sources["screen"])


__all__ = ["ROS_DRIVER", "RosInteraction", "RosRun", "run_on_ros", "with_ros_sink"]
