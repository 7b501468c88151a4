"""The behaviour as a pure stream function: ``make_main(program, holes)`` -> ``main``.

``main(sources) -> sinks`` reads as intent -> model -> view:

- **intent**: every source's ``streams()`` named like one of the program's
  inputs feed that input (streams of the same name merge: taps from the page
  and from the simulated user both reach ``nextTapped``); they are sampled per
  tick by :func:`~sortsketch.runtime.ticks.sample_ticks` on the scheduler of
  ``sources["time"]``; the other streams (``facePresent``, say) feed nothing
  but are recorded;
- **model**: the streaming :class:`~sortsketch.engine.interpreter.Interpreter`
  steps once per tick;
- **view**: the tick results become one sink per driver.

Sinks (keys match the driver names :func:`~sortsketch.runtime.run.run` is given):

=========== ================================================================
``ticks``   a :class:`TickOutput` per tick (state, outputs, lets)
``state``   the state at tick 0 and at every change
``speech``  the texts of ``say``
``arm``     the names of ``gesture``
``screen``  ``{"show", "buttons", "state"}`` snapshots, at start and on change
``user``    the :class:`TickOutput` stream again, for the simulated user
``record``  :class:`~sortsketch.traces.recording.Record` of every source value
            received and every output and state change, with its tick time;
            after each tick (and ``init``) an ``END_STREAM`` record saying how
            many ticks ran and where the last ended, which the record driver
            keeps back and writes once, as the end record, when disposed
=========== ================================================================

The outputs of ``init`` are emitted at time 0; those of tick ``t`` and its
state are stamped ``(t + 1) * tick_ms - 0.001`` ms (1 µs before the tick's
end, after any input of the tick), so a recording sampled by
:mod:`sortsketch.traces.sampling` gives each tick the state it ended in.
Same sources on the same scheduler give the same sinks: nothing here reads a
clock or a random generator.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol

import reactivex
from reactivex import Observable
from reactivex import operators as ops
from reactivex.abc import DisposableBase, ObserverBase, SchedulerBase
from reactivex.disposable import CompositeDisposable

from sortsketch.engine.interpreter import Interpreter, Value
from sortsketch.language import Program
from sortsketch.runtime.run import StreamSource
from sortsketch.runtime.ticks import Tick, sample_ticks
from sortsketch.traces.recording import END_STREAM, Record

STAMP_BEFORE_END_MS = 0.001
Sources = Mapping[str, Any]
Sinks = dict[str, Observable[Any]]
Main = Callable[[Sources], Sinks]


class TimeSource(Protocol):
    """What ``main`` needs of ``sources["time"]``: a scheduler and the origin of tick 0."""

    scheduler: SchedulerBase
    origin: datetime


@dataclass(frozen=True)
class TickOutput:
    """What tick ``t`` produced; ``t = -1`` is ``init`` (state is the start state)."""

    t: int
    stamp_ms: float
    state: str
    outputs: tuple[tuple[str, Value], ...]
    lets: Mapping[str, Value]
    inputs: Mapping[str, Any]
    received: tuple[Record, ...] = ()


def source_streams(sources: Sources) -> dict[str, list[Observable[Any]]]:
    """Stream name -> every source stream of that name (in source order)."""
    found: dict[str, list[Observable[Any]]] = {}
    for source in sources.values():
        if not isinstance(source, StreamSource):
            continue
        for name, observable in source.streams().items():
            found.setdefault(name, []).append(observable)
    return found


def buttons_of(text: Any) -> list[str]:
    """``"Go back,Next"`` -> ``["Go back", "Next"]``; ``""`` -> none."""
    return [label.strip() for label in str(text).split(",") if label.strip()]


def make_main(program: Program, holes: Mapping[str, Value] | None = None) -> Main:
    """The behaviour of ``program`` with ``holes`` bound (checked now) as a stream function."""
    bound = program.bind(holes)
    Interpreter(program, bound)  # compile once now: bad holes raise before any driver runs

    def main(sources: Sources) -> Sinks:
        time: TimeSource = sources["time"]
        streams = source_streams(sources)
        # streams that feed no input (e.g. facePresent) are still recorded
        kinds: dict[str, str] = {name: "raw" for name in streams}
        kinds.update(program.inputs)
        ticks = sample_ticks(streams, kinds, program.tick_ms, time.scheduler, time.origin)
        model = _model(program, bound, ticks, time).pipe(ops.share())
        return _view(model, program.tick_ms)

    return main


def _model(
    program: Program, holes: Mapping[str, Value], ticks: Observable[Tick], time: TimeSource
) -> Observable[TickOutput]:
    """Init at the origin, then one interpreter step per tick; a fresh interpreter per
    subscription. Init is scheduled rather than emitted at once so that every sink
    subscribed in the same instant (``run`` subscribes them one after the other) sees it."""

    def subscribe(
        observer: ObserverBase[TickOutput], scheduler: SchedulerBase | None = None
    ) -> DisposableBase:
        interpreter = Interpreter(program, holes)

        def start(_scheduler: SchedulerBase, _state: Any) -> DisposableBase | None:
            init = interpreter.reset()
            observer.on_next(TickOutput(-1, 0.0, interpreter.state, init, {}, {}))
            return None

        def step(tick: Tick) -> None:
            result = interpreter.step(tick.inputs)
            stamp = round(tick.end_ms - STAMP_BEFORE_END_MS, 3)
            observer.on_next(
                TickOutput(
                    tick.t, stamp, result.state, result.outputs, result.lets,
                    tick.inputs, tuple(tick.received),
                )
            )

        return CompositeDisposable(
            time.scheduler.schedule_absolute(time.origin, start),
            ticks.subscribe(step, observer.on_error, observer.on_completed, scheduler=scheduler),
        )

    return reactivex.create(subscribe)


def _output(model: Observable[TickOutput], name: str) -> Observable[Value]:
    """The values of output ``name``, in emission order (several per tick possible)."""

    def values(r: TickOutput) -> Observable[Value]:
        return reactivex.from_iterable([v for n, v in r.outputs if n == name])

    flat: Callable[[Observable[TickOutput]], Observable[Value]] = ops.flat_map(values)
    return model.pipe(flat)


_RecordsAcc = tuple[str | None, list[Record]]
"""The records fold: the last state recorded, and the records of the latest tick."""


def _records(model: Observable[TickOutput], tick_ms: float) -> Observable[Record]:
    """Per tick, in time order: the inputs received, the outputs, the state if it changed,
    then ``Record((t + 1) * tick_ms, END_STREAM, t + 1)``: the ticks run so far (the
    tick's end computed as :func:`~sortsketch.runtime.ticks.sample_ticks` does)."""

    def fold(acc: _RecordsAcc, r: TickOutput) -> _RecordsAcc:
        previous = acc[0]
        out = list(r.received)
        out.extend(Record(r.stamp_ms, name, value) for name, value in r.outputs)
        if r.t >= 0 and r.state != previous:
            out.append(Record(r.stamp_ms, "state", r.state))
            previous = r.state
        out.append(Record((r.t + 1) * tick_ms if r.t >= 0 else 0.0, END_STREAM, r.t + 1))
        return previous, out

    def records_of(acc: _RecordsAcc) -> Observable[Record]:
        return reactivex.from_iterable(acc[1])

    start: _RecordsAcc = (None, [])
    scan: Callable[[Observable[TickOutput]], Observable[_RecordsAcc]] = ops.scan(fold, start)
    flat: Callable[[Observable[_RecordsAcc]], Observable[Record]] = ops.flat_map(records_of)
    return model.pipe(scan, flat)


def _screen(model: Observable[TickOutput]) -> Observable[dict[str, Any]]:
    def fold(screen: dict[str, Any], r: TickOutput) -> dict[str, Any]:
        updated = dict(screen, state=r.state)
        for name, value in r.outputs:
            if name == "show":
                updated["show"] = value
            elif name == "buttons":
                updated["buttons"] = buttons_of(value)
        return updated

    return model.pipe(
        ops.scan(fold, {"show": "", "buttons": [], "state": ""}),
        ops.distinct_until_changed(),
    )


def _is_tick(r: TickOutput) -> bool:
    """A tick's result, not ``init``'s."""
    return r.t >= 0


def _state_of(r: TickOutput) -> str:
    return r.state


def _view(model: Observable[TickOutput], tick_ms: float) -> Sinks:
    ticks: Observable[TickOutput] = model.pipe(ops.filter(_is_tick))
    to_state: Callable[[Observable[TickOutput]], Observable[str]] = ops.map(_state_of)
    changes: Callable[[Observable[str]], Observable[str]] = ops.distinct_until_changed()
    states: Observable[str] = ticks.pipe(to_state, changes)
    return {
        "ticks": ticks,
        "state": states,
        "speech": _output(model, "say"),
        "arm": _output(model, "gesture"),
        "screen": _screen(model),
        "user": model,
        "record": _records(model, tick_ms),
    }
