"""``run(main, drivers)``: wire a pure ``main`` to its drivers, Cycle.js style.

1. make one sink proxy (a :class:`~reactivex.subject.Subject`) per driver;
2. call every driver with its proxy and collect the sources;
3. call ``main(sources)`` once;
4. replicate each sink of ``main`` into the proxy of the driver of that name
   (sinks without a driver are left unsubscribed);
5. return a ``dispose`` that stops the replication and disposes every source
   (closing ports, turning the arm's torque off), in reverse driver order.

Calling a driver opens its device, so startup is a sequence that can fail
half-way (an arm port that does not exist after the camera opened): if a
driver, ``main`` or a sink's subscription raises, or Ctrl-C arrives, the
sources made so far are disposed, last first, and the error propagates. No
device is left open, and no worker thread is left inside a C library when the
process exits (a daemon thread in OpenCV at exit aborts the process with
"terminate called without an active exception").

A driver is any callable taking its sink observable and returning its source.
Time is a driver too (:func:`make_time_driver`): its source tells ``main``
the scheduler and the origin of tick 0.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from reactivex import Observable, Subject
from reactivex.abc import SchedulerBase
from reactivex.disposable import CompositeDisposable

Driver = Callable[[Observable[Any]], Any]

log = logging.getLogger(__name__)


@dataclass
class TimeSourceImpl:
    """The time source: a scheduler and the moment the run started on it."""

    scheduler: SchedulerBase
    origin: datetime


def make_time_driver(scheduler: SchedulerBase) -> Driver:
    """A driver whose source is the run's clock; the origin is *now* on ``scheduler``."""

    def time_driver(_sink: Observable[Any]) -> TimeSourceImpl:
        return TimeSourceImpl(scheduler, scheduler.now)

    return time_driver


def dispose_sources(sources: Mapping[str, Any]) -> BaseException | None:
    """Dispose every source that has a ``dispose``, last first; one failing does not
    stop the others. Returns the first error (logged), or None."""
    first: BaseException | None = None
    for name, source in reversed(list(sources.items())):
        dispose = getattr(source, "dispose", None)
        if not callable(dispose):
            continue
        try:
            dispose()
        except Exception as error:  # noqa: BLE001 (the others must still be released)
            log.warning("disposing %s failed: %s", name, error)
            first = first or error
    return first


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
        drivers: Mapping[str, Driver]) -> Running:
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
        for name, sink in sinks.items():
            if name in proxies:
                replication.add(sink.subscribe(proxies[name]))
    except BaseException:
        replication.dispose()
        dispose_sources(sources)
        raise
    return Running(sources, replication)
