"""drivers/replay.py: a recording's inputs re-emitted on a virtual clock, exactly.

Each record of a replayed input is emitted at ``origin + t`` ms, the origin being
the scheduler's now when the driver is called; the streams are cold (each
subscription schedules its own records). The test of the record driver's file
is this reader: record, read back, replay, and the same values come at the same
times.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from reactivex.scheduler import HistoricalScheduler
from reactivex.subject import Subject

from sortsketch.drivers.record import make_record_driver
from sortsketch.drivers.replay import make_replay_driver
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.traces.recording import END_STREAM, Record, RecordingWriter

INPUTS: dict[str, Any] = {"headTiltAngle": "number", "goBackTapped": "event", "nextTapped": "event"}
START = datetime(2026, 1, 1, 12, 0, 0)

#  t (ms)  | stream        | value
#  0       | say           | "hi"        an output: not replayed
#  0       | headTiltAngle | 0.0
#  100     | headTiltAngle | -30.0
#  250.5   | goBackTapped  | true        a time between ticks, to the microsecond
#  300     | headTiltAngle | -45.25
#  400     | #end          | 4
RECORDS = [
    Record(0.0, "say", "hi"),
    Record(0.0, "headTiltAngle", 0.0),
    Record(100.0, "headTiltAngle", -30.0),
    Record(250.5, "goBackTapped", True),
    Record(300.0, "headTiltAngle", -45.25),
    Record(400.0, END_STREAM, 4),
]


def recorded(path: Path) -> Path:
    """``RECORDS`` written by the record driver, as a run writes them."""
    sink: Subject[Record] = Subject()
    source = make_record_driver(path, {"program": "neck", "tick_ms": 100})(sink)
    for r in RECORDS:
        sink.on_next(r)
    source.dispose()
    return path


def replay_all(path: Path, scheduler: HistoricalScheduler, **options: Any) -> list[Record]:
    """Every replayed value as ``Record(ms after START, stream, value)``, in emission order."""
    source = make_replay_driver(path, INPUTS, scheduler, 100.0, **options)(Subject())
    seen: list[Record] = []
    for name, stream in source.streams().items():
        stream.subscribe(lambda v, name=name: seen.append(
            Record((scheduler.now - START) / timedelta(milliseconds=1), name, v)))
    scheduler.start()
    return seen


def test_record_then_replay_gives_the_same_inputs_at_the_same_times(tmp_path: Path) -> None:
    path = recorded(tmp_path / "run.jsonl")
    seen = replay_all(path, HistoricalScheduler(START))
    inputs = [r for r in RECORDS if r.stream in INPUTS]
    assert sorted(seen) == sorted(inputs)
    assert [r for r in seen if r.stream == "headTiltAngle"] == inputs[:2] + inputs[3:]


def test_the_origin_is_the_schedulers_now_when_the_driver_is_called(tmp_path: Path) -> None:
    path = recorded(tmp_path / "run.jsonl")
    scheduler = HistoricalScheduler(START)
    driver = make_replay_driver(path, INPUTS, scheduler, 100.0)
    scheduler.advance_by(timedelta(seconds=5))  # created earlier, called later
    source = driver(Subject())
    assert source.origin == START + timedelta(seconds=5)
    times: list[datetime] = []
    source.streams()["goBackTapped"].subscribe(lambda _: times.append(scheduler.now))
    scheduler.start()
    assert times == [START + timedelta(seconds=5, microseconds=250_500)]


def test_streams_are_cold_and_a_disposed_subscription_gets_no_more(tmp_path: Path) -> None:
    path = recorded(tmp_path / "run.jsonl")
    scheduler = HistoricalScheduler(START)
    stream = make_replay_driver(path, INPUTS, scheduler, 100.0)(Subject()).streams()[
        "headTiltAngle"]
    first: list[float] = []
    second: list[float] = []
    stream.subscribe(first.append)
    stopped = stream.subscribe(second.append)
    scheduler.advance_to(START + timedelta(milliseconds=150))
    stopped.dispose()
    scheduler.start()
    assert first == [0.0, -30.0, -45.25]
    assert second == [0.0, -30.0]


def test_the_source_spans_the_recordings_ticks_and_names_only_inputs_it_holds(
    tmp_path: Path,
) -> None:
    path = recorded(tmp_path / "run.jsonl")
    source = make_replay_driver(path, INPUTS, HistoricalScheduler(START), 100.0)(Subject())
    assert source.n_ticks == 4  # the end record's count, not the last record's tick
    assert source.names == ["headTiltAngle", "goBackTapped"]  # nextTapped never recorded


def test_without_drops_an_input_and_an_unknown_name_is_one_line(tmp_path: Path) -> None:
    path = recorded(tmp_path / "run.jsonl")
    seen = replay_all(path, HistoricalScheduler(START), without=["goBackTapped"])
    assert {r.stream for r in seen} == {"headTiltAngle"}
    with pytest.raises(UsageError, match="^cannot drop input 'tapped': the sketch has no such"):
        make_replay_driver(path, INPUTS, HistoricalScheduler(START), 100.0, without=["tapped"])


def test_a_value_that_does_not_fit_its_input_is_a_located_error_before_the_run(
    tmp_path: Path,
) -> None:
    path = tmp_path / "bad.jsonl"
    with RecordingWriter(path, {"program": "neck", "tick_ms": 100}) as w:
        w.write(0, "headTiltAngle", 1.0)
        w.write(100, "headTiltAngle", "left")
    with pytest.raises(SortsketchError, match=rf"^{path}:3: "):
        make_replay_driver(path, INPUTS, HistoricalScheduler(START), 100.0)
