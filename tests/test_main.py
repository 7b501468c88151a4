"""make_main on TestScheduler: init outputs, state changes, and purity."""

from dataclasses import dataclass
from typing import Any

from reactivex.testing import ReactiveTest, TestScheduler

from sortsketch.language import load
from sortsketch.runtime.main import buttons_of, make_main
from sortsketch.runtime.run import TimeSourceImpl

on_next = ReactiveTest.on_next
HOLES = {"engagedWindow": 0, "maxEngagedAngle": 20, "speakingWindow": 0}


@dataclass
class Scripted:
    streams_: dict[str, Any]

    def streams(self) -> dict[str, Any]:
        return self.streams_


def _sinks(s: TestScheduler, sink: str) -> list[Any]:
    # storytelling, tick 100 ms; origin 200 s:
    # yaw 0 at 200.05 (read), 50 at 203.0 -> tick 30 pauses (wait), 0 at 204.0 -> tick 40 reads
    yaw = s.create_hot_observable(on_next(200.05, 0.0), on_next(203.0, 50.0), on_next(204.0, 0.0))
    voice = s.create_hot_observable(on_next(200.05, -80.0))
    main = make_main(load("storytelling"), HOLES)
    sources = {"time": TimeSourceImpl(s, s.to_datetime(200.0)),
               "sim": Scripted({"faceYawAngle": yaw, "voiceLevel": voice})}
    res = s.start(lambda: main(sources)[sink], disposed=205)
    return [(round(m.time, 3), m.value.value) for m in res.messages]


def test_state_sink_emits_tick_zero_and_every_change() -> None:
    assert _sinks(TestScheduler(), "state") == [(200.1, "read"), (203.1, "wait"), (204.1, "read")]


def test_speech_sink_says_the_first_sentence_at_start_and_again_on_resume() -> None:
    said = _sinks(TestScheduler(), "speech")
    assert [t for t, _ in said] == [200.0, 204.1]
    assert said[0][1] == said[1][1]
    assert said[0][1].startswith("Once upon a time")


def test_main_is_pure_same_sources_same_sinks() -> None:
    assert _sinks(TestScheduler(), "record") == _sinks(TestScheduler(), "record")


def test_record_sink_stamps_a_tick_state_just_before_the_tick_end() -> None:
    records = [r for _, r in _sinks(TestScheduler(), "record") if r.stream == "state"]
    assert [(r.t, r.value) for r in records] == [(99.999, "read"), (3099.999, "wait"),
                                                 (4099.999, "read")]


def test_buttons_text_splits_on_commas() -> None:
    assert buttons_of("Go back,Next") == ["Go back", "Next"]
    assert buttons_of("") == []


def test_source_streams_that_feed_no_input_are_recorded_but_not_sampled() -> None:
    s = TestScheduler()
    yaw = s.create_hot_observable(on_next(200.05, 0.0))
    present = s.create_hot_observable(on_next(200.05, True), on_next(200.25, False))
    main = make_main(load("storytelling"), HOLES)
    sources = {"time": TimeSourceImpl(s, s.to_datetime(200.0)),
               "camera": Scripted({"faceYawAngle": yaw, "facePresent": present})}
    res = s.start(lambda: main(sources)["record"], disposed=201)
    raw = [(m.value.value.t, m.value.value.value) for m in res.messages
           if m.value.value.stream == "facePresent"]
    assert raw == [(50.0, True), (250.0, False)]
    s = TestScheduler()
    present = s.create_hot_observable(on_next(200.05, True))
    sources = {"time": TimeSourceImpl(s, s.to_datetime(200.0)),
               "camera": Scripted({"facePresent": present})}
    ticks = s.start(lambda: main(sources)["ticks"], disposed=200.55)
    inputs = [m.value.value.inputs for m in ticks.messages]
    assert len(inputs) == 5
    assert all(set(i) == set(load("storytelling").inputs) for i in inputs)
