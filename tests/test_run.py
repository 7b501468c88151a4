"""run(main, drivers): proxies, one main call, sinks replicated, dispose reaches every source."""

from typing import Any

import pytest
import reactivex
from reactivex import Observable
from reactivex import operators as ops
from reactivex.subject import ReplaySubject, Subject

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


# Cycle.js run/test/run.ts "should forbid cross-driver synchronous races (#592)": a driver
# that answers a sink synchronously, on wiring, while main's other sinks are still being
# wired. Whichever order main lists its sinks in, the answer reaches the sink built on it.


class Echo:
    """A driver answering every request on its sink at once, on its source."""

    def __init__(self, sink: Observable[str]):
        self.answers: Subject[str] = Subject()
        self.requests: list[str] = []
        sink.subscribe(self._answer)

    def _answer(self, request: str) -> None:
        self.requests.append(request)
        self.answers.on_next(f"answer to {request}")


@pytest.mark.parametrize("order", [("echo", "screen"), ("screen", "echo")])
def test_a_driver_answering_synchronously_during_wiring_reaches_every_sink(
    order: tuple[str, str],
) -> None:
    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        sinks = {"echo": reactivex.of("ping", "pong"),
                 "screen": sources["echo"].answers.pipe(ops.map(str.upper))}
        return {name: sinks[name] for name in order}

    running = run(main, {"echo": Echo, "screen": Source})
    assert running.sources["echo"].requests == ["ping", "pong"]
    assert running.sources["screen"].seen == ["ANSWER TO PING", "ANSWER TO PONG"]


def test_a_sink_fed_back_from_its_own_driver_keeps_its_order() -> None:
    """A cycle through one driver: each answer is the next request (tick 1, 2, 3)."""

    def depth(answer: str) -> int:
        return answer.count("answer")

    def request(depth: int) -> str:
        return "answer to " * depth + "go"

    def more(depth: int) -> bool:
        return depth < 3

    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        answers = sources["echo"].answers.pipe(
            ops.map(depth), ops.take_while(more), ops.map(request))
        return {"echo": reactivex.concat(reactivex.of("go"), answers)}

    running = run(main, {"echo": Echo})
    assert running.sources["echo"].requests == [
        "go", "answer to go", "answer to answer to go"]


def test_what_a_driver_emits_while_it_is_called_is_lost_unless_it_replays() -> None:
    """The documented rule: before main subscribes, a hot source's emission has no
    listener; a replaying one keeps it."""

    def opener(subject: Subject[str]) -> Any:
        def driver(sink: Observable[Any]) -> Subject[str]:
            subject.on_next("hello")
            return subject

        return driver

    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        return {"screen": reactivex.merge(sources["hot"], sources["replaying"])}

    running = run(main, {"hot": opener(Subject()), "replaying": opener(ReplaySubject()),
                         "screen": Source})
    assert running.sources["screen"].seen == ["hello"]  # the replaying source's only


def test_dispose_stops_the_sinks_before_the_sources_and_disposes_last_first() -> None:
    events: list[str] = []
    ticks: Subject[int] = Subject()

    def driver(name: str) -> Any:
        def make(sink: Observable[Any]) -> Any:
            source = Source(sink)
            sink.subscribe(lambda x: events.append(f"{name} got {x}"))
            source.dispose = lambda: events.append(f"{name} disposed")  # type: ignore[method-assign]
            return source

        return make

    running = run(lambda sources: {"a": ticks, "b": ticks}, {"a": driver("a"), "b": driver("b"),
                                                            "c": lambda sink: object()})
    ticks.on_next(1)
    running.dispose()
    ticks.on_next(2)  # after dispose: reaches no driver
    assert events == ["a got 1", "b got 1", "b disposed", "a disposed"]


def test_a_driver_failing_on_a_sink_item_during_wiring_disposes_every_source() -> None:
    """A driver raising while it handles what a sink emits at once: run raises that
    error, after disposing every source, last first, the failing one too."""
    disposed: list[str] = []

    def driver(name: str, fails: bool = False) -> Any:
        def make(sink: Observable[Any]) -> Any:
            def on_next(x: Any) -> None:
                if fails:
                    raise OSError(f"{name} cannot show {x}")

            sink.subscribe(on_next)
            source = Source(reactivex.empty())
            source.dispose = lambda: disposed.append(name)  # type: ignore[method-assign]
            return source

        return make

    with pytest.raises(OSError, match="screen cannot show 1"):
        run(lambda sources: {"screen": reactivex.of(1)},
            {"camera": driver("camera"), "screen": driver("screen", True), "arm": driver("arm")})
    assert disposed == ["arm", "screen", "camera"]


def test_a_sink_error_reaches_its_driver_and_only_its_driver() -> None:
    errors: dict[str, list[str]] = {"a": [], "b": []}

    def driver(name: str) -> Any:
        def make(sink: Observable[Any]) -> Any:
            sink.subscribe(on_next=lambda x: None,
                           on_error=lambda e: errors[name].append(str(e)))
            return object()

        return make

    def main(sources: dict[str, Any]) -> dict[str, Observable[Any]]:
        return {"a": reactivex.throw(ValueError("a broke")), "b": reactivex.of(1)}

    run(main, {"a": driver("a"), "b": driver("b")})
    assert errors == {"a": ["a broke"], "b": []}
