"""A recording run back through ``main``, and compared with what it recorded.

:func:`replay` feeds a recording's inputs to ``make_main(program, holes)`` on virtual
time and returns the state trace and outputs per tick; :func:`recorded_outputs` reads the
outputs the recording itself holds, in the same form; :func:`compare` puts the two side
by side (``sortsketch replay`` prints its verdict). :func:`recorded_holes` and
:func:`check_recorded_states` read and check what a recording says it ran.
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
from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.language import Program
from sortsketch.runtime.main import TickOutput, make_main
from sortsketch.runtime.run import make_time_driver, run
from sortsketch.session.interactions import VIRTUAL_EPOCH
from sortsketch.traces.recording import Recording

__all__ = [
    "Comparison",
    "Output",
    "Replayed",
    "check_recorded_states",
    "compare",
    "recorded_holes",
    "recorded_outputs",
    "replay",
]

Output = tuple[int, str, Value]
"""An output as ``(tick, name, value)``; tick ``-1`` is ``init``'s."""


@dataclass
class Replayed:
    """A recording run back through ``main``: states and outputs per tick."""

    states: list[str]
    outputs: list[Output]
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
    outputs: list[Output] = []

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
) -> list[Output]:
    """The outputs a recording holds, as ``(tick, name, value)`` (``-1`` for ``init``)."""
    found: list[Output] = []
    for record in recording.records:
        if record.stream in program.outputs:
            tick = -1 if record.t == 0 else int(record.t // program.tick_ms)
            if tick < n_ticks:
                found.append((tick, record.stream, record.value))
    return found


def recorded_holes(program: Program, recording: Recording, label: str) -> dict[str, Value]:
    """The holes the recording ran with (:meth:`Program.bind_recorded`: values outside
    a hole's range or grid are kept as they are); the initial ones if it names none.

    Raises:
        SortsketchError: the header's holes are not an object of ``program``'s holes
            (the message starts with ``label``, the recording as the user named it).
    """
    recorded = recording.header.get("holes")
    if recorded is None:
        return program.initial_holes()
    if not isinstance(recorded, dict):
        raise SortsketchError(f"{label}: the header's holes must be a JSON object")
    try:
        return program.bind_recorded(recorded)
    except SortsketchError as e:
        raise SortsketchError(f"{label}: header: {e}") from None


def check_recorded_states(program: Program, recording: Recording) -> None:
    """Every recorded state is one of the sketch's (else a located one-line error)."""
    from sortsketch.traces.sampling import STATE_STREAM

    data = recording.stream(STATE_STREAM)
    for value, line in zip(data.values, data.lines, strict=True):
        if isinstance(value, str) and value and value not in program.states:
            shown = value if len(value) <= 40 else value[:37] + "..."
            known = ", ".join(program.states)
            raise TraceFormatError(
                recording.path, int(line),
                f"recorded state {shown!r} is not a state of {program.name} ({known})",
            )


def _tick_of(t_ms: float, stream: str, program: Program) -> int:
    """The tick a recorded output or state belongs to (``-1``: ``init``, at time 0)."""
    return -1 if t_ms == 0 and stream in program.outputs else int(t_ms // program.tick_ms)


def _last_tick_records(
    program: Program, recording: Recording, last: int, streams: set[str]
) -> list[tuple[str, Any]]:
    """The recorded outputs and state changes of tick ``last`` (with ``init``'s when it
    is tick 0), in file order."""
    ticks = {last, -1} if last == 0 else {last}
    return [
        (r.stream, r.value) for r in recording.records
        if r.stream in streams and _tick_of(r.t, r.stream, program) in ticks
    ]


def _replayed_last_tick(result: Replayed, last: int, outputs: bool) -> list[tuple[str, Any]]:
    """What the record driver writes for tick ``last`` of the replay (with ``init``'s when
    it is tick 0): its outputs (if ``outputs``), then the state if it changed."""
    ticks = {last, -1} if last == 0 else {last}
    found = [(name, value) for t, name, value in result.outputs if t in ticks] if outputs else []
    previous = result.states[last - 1] if last > 0 else None
    if result.states[last] != previous:
        found.append(("state", result.states[last]))
    return found


@dataclass(frozen=True)
class Comparison:
    """A replay beside its recording: whether it reproduces it, and where it first does not.

    Attributes:
        n_ticks: the ticks replayed (the last one is ``n_ticks - 1``).
        recorded_states: the recorded state of each tick (as far as the file goes).
        replayed_states: the replayed state of each tick.
        overlap: of the recorded states with the replayed ones, over the ticks compared.
        has_outputs: the recording holds the sketch's outputs, so they are compared too
            (an imported JS recording keeps the authors' own output streams: states only).
        first_differing_tick: the first tick but the last whose states differ, or None.
        output_difference: ``(k, recorded, replayed)``: the first output, before the last
            tick, that differs (the ``k``-th from 0; None where one side has no more), or
            None if the outputs agree (or are not compared).
        recorded_tail: the records of the last tick in the file (outputs, then the state
            if it changed), as ``(stream, value)``.
        replayed_tail: the same for the replay.
        tail_agrees: the last tick agrees (in full with the end record; else as far as the
            file goes).
        cut: the file has no end record and its last tick stops short of the replayed one
            while agreeing as far as it goes (a run killed while writing it).
    """

    n_ticks: int
    recorded_states: list[str]
    replayed_states: list[str]
    overlap: float
    has_outputs: bool
    first_differing_tick: int | None
    output_difference: tuple[int, Output | None, Output | None] | None
    recorded_tail: list[tuple[str, Any]]
    replayed_tail: list[tuple[str, Any]]
    tail_agrees: bool
    cut: bool

    @property
    def reproduces(self) -> bool:
        """Every tick's state, the outputs (when compared) and the last tick agree."""
        return (self.first_differing_tick is None and self.output_difference is None
                and self.tail_agrees)


def compare(program: Program, recording: Recording, result: Replayed, label: str) -> Comparison:
    """Compare ``result`` (:func:`replay` of ``recording``) with what ``recording`` holds.

    States are compared tick by tick, and outputs too when the recording holds any of
    the sketch's outputs. A recording with an end record (a run that ended cleanly) is
    compared in full, its last tick included. Without one (a run killed, an older file)
    the last tick is compared as far as the recording goes: a run killed while writing
    the records of its last tick (its inputs, outputs, then the state) leaves some of
    them out, so the recorded ones must be the first of the replayed ones.

    Raises:
        SortsketchError: nothing to compare (no tick ran, or no state stream); the
            message starts with ``label``, the recording as the user named it.
    """
    from sortsketch.repair.corrections import overlap
    from sortsketch.traces.sampling import STATE_STREAM, sample_states

    n = result.n_ticks
    states = sample_states(recording, n, program.tick_ms)
    if n == 0 and recording.end is not None:
        raise SortsketchError(f"{label}: its end record says no tick ran: nothing to replay")
    if n == 0:
        raise SortsketchError(f"{label}: a header and no records: nothing to replay")
    if states is None and n > 1:
        raise SortsketchError(f"{label}: no state stream to compare with")
    if states is None:  # cut before its first tick's state: that tick is the last
        states = result.states[:1]
    # outputs are compared unless the recording holds none of them while the replay
    # emits some (an imported JS recording keeps the authors' own output streams)
    has_outputs = not result.outputs or any(
        name in recording.stream_names for name in program.outputs
    )
    streams = {STATE_STREAM, *(program.outputs if has_outputs else ())}
    # every tick but the last in full; the last in full too if the file has its end
    # record, else as far as the file goes (a killed run may cut it short)
    last = n - 1
    diff = [t for t in range(last) if states[t] != result.states[t]]
    outputs = [o for o in recorded_outputs(program, recording, n) if o[0] < last and last > 0]
    replayed_outputs = [o for o in result.outputs if o[0] < last and last > 0]
    difference = None
    if has_outputs and outputs != replayed_outputs:
        first = next(
            (i for i, (a, b) in enumerate(zip(outputs, replayed_outputs, strict=False))
             if a != b),
            min(len(outputs), len(replayed_outputs)),
        )
        difference = (first, outputs[first] if first < len(outputs) else None,
                      replayed_outputs[first] if first < len(replayed_outputs) else None)
    recorded_tail = _last_tick_records(program, recording, last, streams)
    replayed_tail = _replayed_last_tick(result, last, has_outputs)
    whole = recording.end is not None
    tail_agrees = recorded_tail == replayed_tail[: None if whole else len(recorded_tail)]
    cut = not whole and tail_agrees and len(recorded_tail) < len(replayed_tail)
    compared = result.states if not cut else result.states[:last]
    return Comparison(
        n, list(states), list(result.states), overlap(states[: len(compared)], compared),
        has_outputs, diff[0] if diff else None, difference, recorded_tail, replayed_tail,
        tail_agrees, cut,
    )
