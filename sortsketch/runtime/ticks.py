"""Tick sampling of source streams, exactly as the recording format samples a file.

Tick ``t`` covers ``[t * tick_ms, (t + 1) * tick_ms)`` after the origin. It is
computed when the scheduler reaches its end, ``(t + 1) * tick_ms``, from:

- for a number or bool input, the last value received before the end
  (NaN / false before the first one);
- for an event input, whether at least one value was received in the interval.

Every value is stamped with its arrival time in ms since the origin, quantized
to the microsecond (the resolution of the schedulers' ``datetime`` clocks). A
value stamped at or after the end belongs to the next tick even if it arrived
before the tick's action ran, so the order in which the scheduler runs
same-time actions cannot change the result. Because the stamps are what the
record driver writes and :mod:`sortsketch.traces.sampling` reads them with the
same rule, a live session and its replay cannot disagree.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

import reactivex
from reactivex import Observable
from reactivex.abc import DisposableBase, ObserverBase, SchedulerBase
from reactivex.disposable import CompositeDisposable, SerialDisposable

from sortsketch.traces.recording import Record

MS = timedelta(milliseconds=1)


def elapsed_ms(scheduler: SchedulerBase, origin: datetime) -> float:
    """Milliseconds from ``origin`` to the scheduler's now, quantized to 1 µs."""
    return round((scheduler.now - origin) / MS, 3)


@dataclass(frozen=True)
class Tick:
    """The sampled inputs of tick ``t`` and the raw values received in its interval.

    Attributes:
        t: tick index, from 0.
        end_ms: ``(t + 1) * tick_ms``, when it was computed.
        inputs: a value for every input (float, bool).
        received: ``Record(ms, stream, value)`` of every value stamped in the
            interval, in arrival order (what the record driver writes).
    """

    t: int
    end_ms: float
    inputs: Mapping[str, Any]
    received: Sequence[Record] = field(default_factory=tuple)


def _blank(kind: str) -> Any:
    return math.nan if kind == "number" else False


def _value(kind: str, value: Any) -> Any:
    if kind == "number":
        return math.nan if value is None else float(value)
    return bool(value)


def _close_tick(
    t: int,
    end: float,
    pending: list[Record],
    current: dict[str, Any],
    kinds: Mapping[str, str],
) -> Tick:
    """Tick ``t``, ending at ``end`` ms, from the values stamped before its end.

    Takes those records out of ``pending`` (in arrival order) and keeps each
    number or bool input's last value in ``current`` (its value in later
    ticks too); an event input is true when it fired in the interval.
    """
    inside = [r for r in pending if r.t < end]
    del pending[: len(inside)]
    fired = {r.stream for r in inside}
    for record in inside:
        if kinds[record.stream] not in ("event", "raw"):
            current[record.stream] = _value(kinds[record.stream], record.value)
    inputs = {
        name: (name in fired) if kinds[name] == "event" else current[name] for name in current
    }
    return Tick(t, end, inputs, tuple(inside))


def sample_ticks(
    streams: Mapping[str, Sequence[Observable[Any]]],
    kinds: Mapping[str, str],
    tick_ms: float,
    scheduler: SchedulerBase,
    origin: datetime,
) -> Observable[Tick]:
    """Per-tick samples of ``streams`` (several observables per name are merged).

    Args:
        streams: input name -> the observables feeding it.
        kinds: input name -> ``"number"``, ``"bool"`` or ``"event"``; every
            input gets a value each tick, streams or not. A stream of kind
            ``"raw"`` is not an input: its values are only passed on in
            ``received`` (so the record driver keeps them).
        tick_ms: tick length in ms.
        scheduler: the clock (virtual in tests and replay).
        origin: the time of tick 0's start.

    Returns:
        A cold observable: each subscription samples on its own.
    """
    if not tick_ms > 0:
        raise ValueError(f"tick_ms must be > 0, got {tick_ms}")
    unknown = [n for n in streams if n not in kinds]
    if unknown:
        raise ValueError(f"stream {unknown[0]!r} is not an input")

    def subscribe(
        observer: ObserverBase[Tick], _: SchedulerBase | None = None
    ) -> DisposableBase:
        pending: list[Record] = []
        current = {name: _blank(kind) for name, kind in kinds.items() if kind != "raw"}
        timer = SerialDisposable()
        disposables = CompositeDisposable(timer)

        def receiver(name: str) -> Any:
            def on_next(value: Any) -> None:
                pending.append(Record(elapsed_ms(scheduler, origin), name, value))

            return on_next

        def tick(t: int) -> None:
            sampled = _close_tick(t, (t + 1) * tick_ms, pending, current, kinds)
            schedule(t + 1)
            observer.on_next(sampled)

        def schedule(t: int) -> None:
            due = origin + timedelta(milliseconds=(t + 1) * tick_ms)
            timer.disposable = scheduler.schedule_absolute(due, lambda _s, _st: tick(t))

        for name, observables in streams.items():
            for obs in observables:
                disposables.add(obs.subscribe(on_next=receiver(name), scheduler=scheduler))
        schedule(0)
        return disposables

    return reactivex.create(subscribe)

