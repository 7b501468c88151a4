"""drivers/record.py: what the record driver writes, read back as a reader would.

The record driver's sink is ``main``'s stream of records; each is written as it
comes, ``#end`` records are kept (not written) and the latest becomes the file's
end record when the run ends cleanly (``dispose``). A run cut short (a tick half
written, a record that failed) has no end record, like a killed run's file.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from reactivex.subject import Subject

from sortsketch.drivers.record import (
    RecordSource,
    check_recording_dir,
    free_path,
    make_record_driver,
    recording_header,
)
from sortsketch.errors import SortsketchError
from sortsketch.language import load
from sortsketch.traces.recording import END_STREAM, Record, read_recording

HEADER = {"program": "neck", "tick_ms": 100, "holes": {"minTiltAngle": 40}}

#  t (ms) | stream        | value
#  0      | say           | "hello"          init's output
#  0      | headTiltAngle | -12.5            tick 0
#  100    | #end          | 1                tick 0 ended (kept, not written)
#  150    | goBackTapped  | true             tick 1
#  200    | #end          | 2                tick 1 ended
RECORDS = [
    Record(0.0, "say", "hello"),
    Record(0.0, "headTiltAngle", -12.5),
    Record(100.0, END_STREAM, 1),
    Record(150.0, "goBackTapped", True),
    Record(200.0, END_STREAM, 2),
]


def record(path: Path, records: list[Record], header: dict[str, object] = HEADER) -> RecordSource:
    """Run the record driver over ``records`` and end the run (dispose)."""
    sink: Subject[Record] = Subject()
    source = make_record_driver(path, header)(sink)
    for r in records:
        sink.on_next(r)
    source.dispose()
    return source


def test_every_record_is_written_in_order_and_the_last_end_closes_the_file(
    tmp_path: Path,
) -> None:
    source = record(tmp_path / "run.jsonl", RECORDS)
    assert (source.count, source.n_ticks, source.end_ms) == (3, 2, 200.0)
    back = read_recording(tmp_path / "run.jsonl")
    assert back.header == {"sortsketch": "recording", "version": 1, **HEADER}
    assert back.records == [r for r in RECORDS if r.stream != END_STREAM]
    assert back.end == Record(200.0, END_STREAM, 2)


def test_a_run_disposed_mid_tick_has_no_end_record(tmp_path: Path) -> None:
    """Records of tick 2 were written but not its end: the file reads as cut short."""
    source = record(tmp_path / "cut.jsonl", [*RECORDS, Record(250.0, "headTiltAngle", 3.0)])
    back = read_recording(source.path)
    assert back.end is None
    assert back.records[-1] == Record(250.0, "headTiltAngle", 3.0)


def test_a_run_disposed_before_init_ended_has_no_end_record(tmp_path: Path) -> None:
    back = read_recording(record(tmp_path / "early.jsonl", RECORDS[:1]).path)
    assert (back.records, back.end) == ([Record(0.0, "say", "hello")], None)


def test_a_record_that_cannot_be_written_leaves_the_file_cut_short(tmp_path: Path) -> None:
    sink: Subject[Record] = Subject()
    source = make_record_driver(tmp_path / "bad.jsonl", HEADER)(sink)
    for r in RECORDS[:3]:
        sink.on_next(r)
    with pytest.raises(ValueError, match="infinite"):
        sink.on_next(Record(150.0, "headTiltAngle", float("inf")))
    sink.on_next(Record(200.0, END_STREAM, 2))  # the tick "ends", but part of it is missing
    source.dispose()
    back = read_recording(tmp_path / "bad.jsonl")
    assert back.end is None and len(back.records) == 2


def test_dispose_is_idempotent_and_stops_writing(tmp_path: Path) -> None:
    sink: Subject[Record] = Subject()
    source = make_record_driver(tmp_path / "once.jsonl", HEADER)(sink)
    sink.on_next(RECORDS[0])
    source.dispose()
    source.dispose()
    sink.on_next(RECORDS[1])  # after the end: not written, no error
    assert read_recording(tmp_path / "once.jsonl").records == [RECORDS[0]]


def test_an_existing_recording_is_refused_before_the_driver_runs(tmp_path: Path) -> None:
    path = tmp_path / "taken.jsonl"
    path.write_text("mine\n")
    with pytest.raises(SortsketchError, match="file exists; refusing to overwrite a recording"):
        make_record_driver(path, HEADER)
    assert path.read_text() == "mine\n"


def test_a_recording_folder_that_is_a_file_is_one_clear_line(tmp_path: Path) -> None:
    blocker = tmp_path / "notes"
    blocker.write_text("")
    with pytest.raises(SortsketchError, match=r"notes: not a folder \(cannot record into it\)$"):
        check_recording_dir(blocker)
    with pytest.raises(SortsketchError, match="a parent is not a folder"):
        check_recording_dir(blocker / "deeper")
    with pytest.raises(SortsketchError, match="not a folder"):
        make_record_driver(blocker / "run.jsonl", HEADER)
    assert check_recording_dir(tmp_path / "new" / "folder").is_dir()


def test_free_path_reserves_a_fresh_name_each_time_and_the_driver_writes_into_it(
    tmp_path: Path,
) -> None:
    first, second = free_path(tmp_path, "../neck run"), free_path(tmp_path, "../neck run")
    assert (first.name, second.name) == ("_neck_run.jsonl", "_neck_run-2.jsonl")
    assert first.parent == tmp_path and first.stat().st_size == 0
    record(first, RECORDS)  # the reserved (empty) file is this process's to write
    assert read_recording(first).end is not None


def test_a_reserved_name_never_written_is_removed_at_exit(tmp_path: Path) -> None:
    script = ("import sys; from pathlib import Path; from sortsketch.drivers.record import "
              "free_path; print(free_path(Path(sys.argv[1]), 'unused'))")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True,
                          text=True, check=True)
    reserved = Path(done.stdout.strip())
    assert reserved.name == "unused.jsonl"
    assert not reserved.exists() and os.listdir(tmp_path) == []


def test_the_header_names_the_program_its_hash_tick_and_holes() -> None:
    program = load("neck")
    header = recording_header(program, {"minTiltAngle": 42.5}, seed=7)
    assert header == {"program": "neck", "sketch_hash": program.content_hash, "tick_ms": 100.0,
                      "holes": {"minTiltAngle": 42.5}, "seed": 7}
