"""The one thread that talks to the arm's hardware.

The SDK blocks and busy-waits, and its PortHandler is not thread-safe, so every
bus operation runs as a job on a :class:`BusWorker`, in order; the stream side
collects the outcomes from futures on later ticks and never blocks.

The worker is a daemon thread of our own, not a ``concurrent.futures`` executor:
an executor refuses new jobs once interpreter shutdown begins, before ``atexit``
handlers run, and the arm's torque-off at exit is such a job.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

T = TypeVar("T")


class BusWorker:
    """One daemon thread running bus jobs in order; jobs report through futures."""

    def __init__(self, name: str):
        """A worker whose thread will be called ``name``; started by :meth:`start`."""
        self._name = name
        self._jobs: queue.SimpleQueue[tuple[Future[Any], Callable[[], Any]] | None] = (
            queue.SimpleQueue()
        )
        self._thread: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        """Whether the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start the thread."""
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], T]) -> Future[T]:
        """Queue ``job``; its result or exception arrives in the returned future."""
        future: Future[T] = Future()
        self._jobs.put((future, job))
        return future

    def stop(self, timeout: float) -> None:
        """Finish queued jobs, then end the thread (waits up to ``timeout`` seconds)."""
        if self._thread is None:
            return
        self._jobs.put(None)
        self._thread.join(timeout)
        self._thread = None

    def _run(self) -> None:
        while (item := self._jobs.get()) is not None:
            future, job = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(job())
            except BaseException as error:  # noqa: BLE001 (delivered to the future's reader)
                future.set_exception(error)
