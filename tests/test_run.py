"""run(main, drivers): proxies, one main call, sinks replicated, dispose reaches every source."""

from typing import Any

import pytest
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


class Failing:
    """A driver whose device cannot be opened."""

    def __init__(self, sink: Observable[Any]):
        raise OSError("no such device")


def test_a_driver_that_fails_to_open_disposes_the_ones_opened_before_it_last_first() -> None:
    disposed: list[str] = []

    def opener(name: str) -> Any:
        def driver(sink: Observable[Any]) -> Any:
            source = Source(sink)
            source.dispose = lambda: disposed.append(name)  # type: ignore[method-assign]
            return source

        return driver

    mains: list[Any] = []

    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        mains.append(sources)
        return {}

    with pytest.raises(OSError, match="no such device"):
        run(main, {"camera": opener("camera"), "mic": opener("mic"), "arm": Failing,
                   "screen": opener("screen")})
    assert disposed == ["mic", "camera"]
    assert mains == [], "main is not called when a driver fails"


def test_main_failing_or_ctrl_c_during_startup_disposes_every_source() -> None:
    def broken_main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        raise KeyboardInterrupt

    sources: list[Source] = []

    def driver(sink: Observable[Any]) -> Source:
        sources.append(Source(sink))
        return sources[-1]

    with pytest.raises(KeyboardInterrupt):
        run(broken_main, {"a": driver, "b": driver})
    assert [s.disposed for s in sources] == [True, True]


def test_a_sink_that_raises_when_replicated_disposes_every_source() -> None:
    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        return {"a": reactivex.of(1), "b": reactivex.throw(ValueError("bad sink"))}

    made: list[Source] = []

    def driver(sink: Observable[Any]) -> Source:
        made.append(Source(sink))  # subscribes without on_error: the error is raised
        return made[-1]

    with pytest.raises(ValueError, match="bad sink"):
        run(main, {"a": driver, "b": driver})
    assert made[0].seen == [1]
    assert [s.disposed for s in made] == [True, True]


def test_one_failing_dispose_does_not_keep_the_others_from_running() -> None:
    order: list[str] = []

    def driver(name: str, fails: bool = False) -> Any:
        def make(sink: Observable[Any]) -> Any:
            source = Source(sink)

            def dispose() -> None:
                order.append(name)
                if fails:
                    raise OSError(f"{name} is stuck")

            source.dispose = dispose  # type: ignore[method-assign]
            return source

        return make

    running = run(lambda sources: {}, {"a": driver("a"), "b": driver("b", True), "c": driver("c")})
    with pytest.raises(OSError, match="b is stuck"):
        running.dispose()
    assert order == ["c", "b", "a"]
