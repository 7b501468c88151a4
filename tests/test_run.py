"""run(main, drivers): proxies, one main call, sinks replicated, dispose reaches every source."""

from typing import Any

import reactivex
from reactivex import Observable

from sortsketch.runtime.run import run


class Source:
    def __init__(self, sink: Observable[Any]):
        self.seen: list[Any] = []
        self.disposed = False
        sink.subscribe(self.seen.append)

    def dispose(self) -> None:
        self.disposed = True


def test_sinks_reach_their_drivers_and_dispose_reaches_every_source() -> None:
    calls: list[dict[str, Any]] = []

    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        calls.append(sources)
        return {"a": reactivex.of(1, 2), "b": reactivex.of("x"), "nobody": reactivex.of(0)}

    running = run(main, {"a": Source, "b": Source})
    assert len(calls) == 1
    assert running.sources["a"].seen == [1, 2]
    assert running.sources["b"].seen == ["x"]
    running.dispose()
    assert running.sources["a"].disposed and running.sources["b"].disposed
