"""Tick sampling on virtual time: last value before the tick's end, events within it."""

import math

from reactivex.testing import ReactiveTest, TestScheduler

from sortsketch.runtime.ticks import sample_ticks

on_next = ReactiveTest.on_next


def test_values_at_the_tick_end_belong_to_the_next_tick() -> None:
    # tick_ms = 1000 (one virtual second); origin 200 s.
    # tick | x received      | x  | tap
    #  0   | 200.5 -> 1.0    | 1  | no
    #  1   | 201.0 -> 2.0    | 2  | yes (201.2)
    #  2   | -               | 2  | no
    s = TestScheduler()
    x = s.create_hot_observable(on_next(200.5, 1.0), on_next(201.0, 2.0))
    tap = s.create_hot_observable(on_next(201.2, True))
    kinds = {"x": "number", "tap": "event", "b": "bool"}
    res = s.start(
        lambda: sample_ticks({"x": [x], "tap": [tap]}, kinds, 1000, s, s.to_datetime(200.0)),
        disposed=203.5,
    )
    ticks = [m.value.value for m in res.messages]
    assert [t.t for t in ticks] == [0, 1, 2]
    assert [t.inputs["x"] for t in ticks] == [1.0, 2.0, 2.0]
    assert [t.inputs["tap"] for t in ticks] == [False, True, False]
    assert [t.inputs["b"] for t in ticks] == [False, False, False]
    assert [m.time for m in res.messages] == [201.0, 202.0, 203.0]
    assert [r.t for r in ticks[1].received] == [1000.0, 1200.0]


def test_number_before_its_first_value_is_nan_and_streams_merge() -> None:
    s = TestScheduler()
    a = s.create_hot_observable(on_next(201.5, True))
    b = s.create_hot_observable(on_next(201.7, True))
    res = s.start(
        lambda: sample_ticks(
            {"tap": [a, b]}, {"y": "number", "tap": "event"}, 1000, s, s.to_datetime(200.0)
        ),
        disposed=202.5,
    )
    ticks = [m.value.value for m in res.messages]
    assert math.isnan(ticks[0].inputs["y"])
    assert [t.inputs["tap"] for t in ticks] == [False, True]
    assert len(ticks[1].received) == 2
