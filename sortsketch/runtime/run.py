"""``run(main, drivers)``: wire a pure ``main`` to its drivers, Cycle.js style.

1. make one sink proxy (a :class:`~reactivex.subject.Subject`) per driver;
2. call every driver with its proxy and collect the sources;
3. call ``main(sources)`` once;
4. replicate each sink of ``main`` into the proxy of the driver of that name
   (sinks without a driver are left unsubscribed);
5. return a ``dispose`` that stops the replication and disposes every source
   (closing ports, turning the arm's torque off), in reverse driver order.

A driver is any callable taking its sink observable and returning its source.
Time is a driver too (:func:`make_time_driver`): its source tells ``main``
the scheduler and the origin of tick 0.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from reactivex import Observable, Subject
from reactivex.abc import SchedulerBase
from reactivex.disposable import CompositeDisposable

Driver = Callable[[Observable[Any]], Any]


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


@dataclass
class Running:
    """What :func:`run` returns: the sources (for inspection) and ``dispose``."""

    sources: dict[str, Any]
    _replication: CompositeDisposable

    def dispose(self) -> None:
        """Stop the sinks, then dispose every source that can be, last driver first."""
        self._replication.dispose()
        for source in reversed(list(self.sources.values())):
            dispose = getattr(source, "dispose", None)
            if callable(dispose):
                dispose()


def run(main: Callable[[dict[str, Any]], Mapping[str, Observable[Any]]],
        drivers: Mapping[str, Driver]) -> Running:
    """Run ``main`` against ``drivers``; see the module docstring for the steps."""
    proxies: dict[str, Subject[Any]] = {name: Subject() for name in drivers}
    sources = {name: driver(proxies[name]) for name, driver in drivers.items()}
    sinks = main(sources)
    replication = CompositeDisposable(
        [sink.subscribe(proxies[name]) for name, sink in sinks.items() if name in proxies]
    )
    return Running(sources, replication)
