"""A recording run back through ``main``: what ``replay`` and the tests compare with it.

:func:`replay` feeds a recording's inputs to ``make_main(program, holes)`` on virtual
time and returns the state trace and outputs per tick; :func:`recorded_outputs` reads the
outputs the recording itself holds, in the same form.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from reactivex.scheduler import HistoricalScheduler

from sortsketch.drivers.replay import make_replay_driver
from sortsketch.engine.interpreter import Value
from sortsketch.language import Program
from sortsketch.runtime.main import TickOutput, make_main
from sortsketch.runtime.run import make_time_driver, run
from sortsketch.session.interactions import VIRTUAL_EPOCH
from sortsketch.traces.recording import Recording

__all__ = ["Replayed", "recorded_outputs", "replay"]


@dataclass
class Replayed:
    """A recording run back through ``main``: states and outputs per tick."""

    states: list[str]
    outputs: list[tuple[int, str, Value]]
    n_ticks: int


def replay(
    program: Program,
    recording: str | os.PathLike[str] | Recording,
    holes: Mapping[str, Value],
    without: Collection[str] = (),
) -> Replayed:
    """Replay the recorded inputs through ``make_main(program, holes)`` on virtual time.

    The replay runs as many ticks as the recording spans: up to its end record
    if it has one (quiet last ticks included), else up to its last record's tick.

    ``holes`` run as they are, in their hole's range and grid or not (see
    :meth:`Program.admitting`; a recording's header is bound with
    :meth:`Program.bind_recorded`); an unknown name or a value of the wrong
    type is a :class:`UsageError`.

    Raises:
        SortsketchError: bad holes (as above, or a temporal operator's duration
            the engines refuse, located in the sketch), or a missing or
            malformed recording.
    """
    program = program.admitting(holes)
    scheduler = HistoricalScheduler(VIRTUAL_EPOCH)
    replay_driver = make_replay_driver(
        recording, program.inputs, scheduler, program.tick_ms, without
    )
    main = make_main(program, holes)
    states: list[str] = []
    outputs: list[tuple[int, str, Value]] = []

    def probe(r: TickOutput) -> None:
        if r.t >= 0:
            states.append(r.state)
        outputs.extend((r.t, name, value) for name, value in r.outputs)

    def with_probe(sources: dict[str, Any]) -> dict[str, Any]:
        sinks = main(sources)
        sinks["user"].subscribe(probe)
        return sinks

    running = run(with_probe, {"time": make_time_driver(scheduler), "replay": replay_driver})
    n_ticks = running.sources["replay"].n_ticks
    try:
        scheduler.advance_to(VIRTUAL_EPOCH + timedelta(milliseconds=n_ticks * program.tick_ms))
    finally:
        running.dispose()
    return Replayed(states[:n_ticks], [o for o in outputs if o[0] < n_ticks], n_ticks)


def recorded_outputs(
    program: Program, recording: Any, n_ticks: int
) -> list[tuple[int, str, Value]]:
    """The outputs a recording holds, as ``(tick, name, value)`` (``-1`` for ``init``)."""
    found: list[tuple[int, str, Value]] = []
    for record in recording.records:
        if record.stream in program.outputs:
            tick = -1 if record.t == 0 else int(record.t // program.tick_ms)
            if tick < n_ticks:
                found.append((tick, record.stream, record.value))
    return found
