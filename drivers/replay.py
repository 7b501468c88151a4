"""Replay driver: a recording's input streams, re-emitted on a (virtual) scheduler.

Each record of an input stream is emitted at ``origin + t`` ms, the origin
being the scheduler's now when the driver is called (the same instant as the
time driver's origin in :func:`~sortsketch.runtime.run.run`). Times are whole
microseconds in the file and in ``timedelta``, so every value lands in the
tick it was recorded in. On a virtual-time scheduler the replay runs as fast
as the CPU allows.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Collection, Mapping
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, Any

import reactivex
from reactivex import Observable
from reactivex.abc import DisposableBase, ObserverBase, SchedulerBase
from reactivex.disposable import CompositeDisposable

from sortsketch.errors import UsageError
from sortsketch.traces.recording import Recording, read_recording
from sortsketch.traces.sampling import InputKind, recording_ticks, trace_from_recording

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver


class ReplaySource:
    """Streams of the recorded inputs; ``n_ticks`` is how many ticks the recording spans
    (up to its end record, if it has one)."""

    def __init__(
        self, recording: Recording, names: Collection[str], scheduler: SchedulerBase,
        origin: datetime, tick_ms: float,
    ):
        """Replay the streams ``names`` of ``recording`` on ``scheduler``, time 0 at ``origin``."""
        self.recording = recording
        self.names = list(names)
        self.scheduler = scheduler
        self.origin = origin
        self.n_ticks = recording_ticks(recording, tick_ms)

    def _stream(self, name: str) -> Observable[Any]:
        data = self.recording.stream(name)

        def subscribe(
            observer: ObserverBase[Any], _: SchedulerBase | None = None
        ) -> DisposableBase:
            def emit(value: Any) -> Callable[[SchedulerBase, Any], None]:
                return lambda _s, _st: observer.on_next(value)

            return CompositeDisposable([
                self.scheduler.schedule_absolute(
                    self.origin + timedelta(milliseconds=float(t)), emit(value)
                )
                for t, value in zip(data.times.tolist(), data.values, strict=True)
            ])

        return reactivex.create(subscribe)

    def streams(self) -> dict[str, Observable[Any]]:
        """One cold stream per replayed name: each subscription schedules its records."""
        return {name: self._stream(name) for name in self.names}


def make_replay_driver(
    recording: str | os.PathLike[str] | Recording,
    inputs: Mapping[str, InputKind],
    scheduler: SchedulerBase,
    tick_ms: float,
    without: Collection[str] = (),
) -> Driver[object, ReplaySource]:
    """A driver replaying the streams of ``inputs`` found in ``recording``.

    Every replayed value is checked now against its input's kind, as loading
    the recording as a trace checks it, so that a bad value is a located error
    before the run rather than an exception inside it.

    Raises:
        UsageError: a name in ``without`` is not an input.
        SortsketchError / TraceFormatError: the file is missing or malformed, or
            a value does not fit its input (``FILE:LINE: error: ...``).
    """
    unknown = [w for w in without if w not in inputs]
    if unknown:
        raise UsageError(f"cannot drop input '{unknown[0]}': the sketch has no such input")
    loaded = recording if isinstance(recording, Recording) else read_recording(recording)
    names = [n for n in inputs if n not in without and n in loaded.stream_names]
    trace_from_recording(loaded, {n: inputs[n] for n in names}, tick_ms)

    def replay_driver(_sink: Observable[Any]) -> ReplaySource:
        return ReplaySource(loaded, names, scheduler, scheduler.now, tick_ms)

    return replay_driver
