"""``run(main, drivers)``: wire a pure ``main`` to its drivers, Cycle.js style.

1. make one sink proxy (a :class:`~reactivex.subject.Subject`) per driver;
2. call every driver with its proxy and collect the sources;
3. call ``main(sources)`` once;
4. replicate each sink of ``main`` into the proxy of the driver of that name
   (sinks without a driver are left unsubscribed): every sink is subscribed
   first, what it emits held, and only then is each released into its proxy in
   order (Cycle.js's ``replicateMany``, its issue #592). A sink emitting while
   sinks are being wired reaches its driver, and whatever that driver's source
   emits in answer reaches every sink of ``main``, whichever order they come in;
5. return a ``dispose`` that stops the replication and disposes every source
   (closing ports, turning the arm's torque off), in reverse driver order.

Calling a driver opens its device, so startup is a sequence that can fail
half-way (an arm port that does not exist after the camera opened): if a
driver, ``main`` or a sink's subscription raises, or Ctrl-C arrives, the
sources made so far are disposed, last first, and the error propagates. No
device is left open, and no worker thread is left inside a C library when the
process exits (a daemon thread in OpenCV at exit aborts the process with
"terminate called without an active exception").

What a source emits while its driver is being called, before ``main`` has
subscribed to it, is the driver's business: a hot stream loses it, so a driver
emits on its scheduler (as every driver here does) or through a replaying stream.

A driver is any callable taking its sink observable and returning its source
(:class:`Driver`, typed by what its sink carries and what source it returns).
A source is any object; what ``run`` and ``main`` rely on is named by
protocols: a source with ``streams()`` (:class:`StreamSource`) feeds ``main``'s
inputs, one with ``dispose()`` (:class:`DisposableSource`) is released at the
end. Time is a driver too (:func:`make_time_driver`): its source tells ``main``
the scheduler and the origin of tick 0.

The sources reach ``main`` (and :attr:`Running.sources`) as one mapping keyed by
driver name, whose values are ``Any``: each name has its own source type, and
Python's type system cannot tie a key to a value type the way Cycle.js's
TypeScript does. The code reading a source names the protocol it relies on
(``time: TimeSource = sources["time"]``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol, TypeVar, runtime_checkable

from reactivex import Notification, Observable, Subject
from reactivex.abc import ObserverBase, SchedulerBase
from reactivex.disposable import CompositeDisposable
from reactivex.notification import OnCompleted, OnError, OnNext

SinkT_contra = TypeVar("SinkT_contra", contravariant=True)
SourceT_co = TypeVar("SourceT_co", covariant=True)

log = logging.getLogger(__name__)


class Driver(Protocol[SinkT_contra, SourceT_co]):
    """A device or service: called once with its sink, it opens and returns its source.

    ``Driver[str, ArmSource]`` takes the observable of gesture names ``main``
    sends it and returns an :class:`~sortsketch.drivers.arm.ArmSource`; a
    driver that ignores its sink takes ``Observable[object]``. Any one-argument
    function (or class) of that shape is a driver.
    """

    def __call__(self, sink: Observable[SinkT_contra], /) -> SourceT_co:
        """Open the device, subscribe to ``sink`` and return the source."""
        ...


@runtime_checkable
class StreamSource(Protocol):
    """A source whose named streams feed ``main`` (camera, microphone, touchscreen...)."""

    def streams(self) -> Mapping[str, Observable[Any]]:
        """Stream name -> observable; names like the program's inputs feed them."""
        ...


@runtime_checkable
class DisposableSource(Protocol):
    """A source holding a device or a thread, released by ``dispose()`` when the run ends."""

    def dispose(self) -> None:
        """Release what the driver opened (ports, threads); called once, last driver first."""
        ...


@dataclass
class TimeSourceImpl:
    """The time source: a scheduler and the moment the run started on it."""

    scheduler: SchedulerBase
    origin: datetime


def make_time_driver(scheduler: SchedulerBase) -> Driver[object, TimeSourceImpl]:
    """A driver whose source is the run's clock; the origin is *now* on ``scheduler``."""

    def time_driver(_sink: Observable[object]) -> TimeSourceImpl:
        return TimeSourceImpl(scheduler, scheduler.now)

    return time_driver


def dispose_sources(sources: Mapping[str, object]) -> BaseException | None:
    """Dispose every source that has a ``dispose``, last first.

    One failing does not stop the others.

    Returns:
        The first error (each is logged), or None.
    """
    first: BaseException | None = None
    for name, source in reversed(list(sources.items())):
        if not isinstance(source, DisposableSource):
            continue
        try:
            source.dispose()
        except Exception as error:  # noqa: BLE001 (the others must still be released)
            log.warning("disposing %s failed: %s", name, error)
            first = first or error
    return first


class _Held(ObserverBase[Any]):
    """A sink's observer that holds what the sink emits until :meth:`release`.

    Then it passes the held notifications to its proxy in order, and later ones
    straight through (one emitted on another thread meanwhile waits its turn).
    """

    def __init__(self, proxy: Subject[Any]) -> None:
        self._proxy = proxy
        self._held: list[Notification[Any]] | None = []
        self._lock = threading.Lock()

    def _pass(self, notification: Notification[Any]) -> None:
        with self._lock:
            if self._held is not None:
                self._held.append(notification)
                return
        notification.accept(self._proxy)

    def on_next(self, value: Any) -> None:
        self._pass(OnNext(value))

    def on_error(self, error: Exception) -> None:
        self._pass(OnError(error))

    def on_completed(self) -> None:
        self._pass(OnCompleted())

    def release(self) -> None:
        """Deliver what was held (and what arrives meanwhile), then stop holding."""
        while True:
            with self._lock:
                batch = self._held or []
                self._held = [] if batch else None
            if not batch:
                return
            for notification in batch:
                notification.accept(self._proxy)


@dataclass
class Running:
    """What :func:`run` returns: the sources (for inspection) and ``dispose``."""

    sources: dict[str, Any]
    _replication: CompositeDisposable

    def dispose(self) -> None:
        """Stop the sinks, then dispose every source that can be, last driver first.

        Raises:
            Exception: the first error of a source's ``dispose``, after all were tried.
        """
        self._replication.dispose()
        error = dispose_sources(self.sources)
        if error is not None:
            raise error


def run(main: Callable[[dict[str, Any]], Mapping[str, Observable[Any]]],
        drivers: Mapping[str, Driver[Any, object]]) -> Running:
    """Run ``main`` against ``drivers``; see the module docstring for the steps.

    Raises:
        BaseException: whatever a driver, ``main`` or a subscription raised, after the
            sources made so far were disposed in reverse order.
    """
    proxies: dict[str, Subject[Any]] = {name: Subject() for name in drivers}
    sources: dict[str, Any] = {}
    replication = CompositeDisposable()
    try:
        for name, driver in drivers.items():
            sources[name] = driver(proxies[name])
        sinks = main(sources)
        held = {name: _Held(proxies[name]) for name in sinks if name in proxies}
        for name, observer in held.items():
            replication.add(sinks[name].subscribe(observer))
        for observer in held.values():
            observer.release()
    except BaseException:
        replication.dispose()
        dispose_sources(sources)
        raise
    return Running(sources, replication)
