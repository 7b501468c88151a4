"""Tests of the JSONL recording writer and reader (sortsketch.traces.recording)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.traces.recording import (
    END_STREAM,
    Record,
    RecordingWriter,
    TruncatedRecordingWarning,
    read_json_array,
    read_json_file,
    read_recording,
    ticks_before,
    write_json_atomic,
)

HEADER = {
    "program": "neck",
    "tick_ms": 100,
    "holes": {"minLevel": 0.2},
    "started": "2024-05-01T10:00:00Z",
}
HEADER_LINE = (
    '{"sortsketch":"recording","version":1,"program":"neck","tick_ms":100,'
    '"holes":{"minLevel":0.2},"started":"2024-05-01T10:00:00Z"}\n'
)


def write_text(path: Path, *lines: str, newline_at_end: bool = True) -> Path:
    path.write_text("\n".join(lines) + ("\n" if newline_at_end else ""), encoding="utf-8")
    return path


def test_writer_writes_compact_lines_with_header_first(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with RecordingWriter(path, HEADER) as writer:
        writer.write(0, "state", "S1")
        writer.write(12.5, "faceAngle", float("nan"))
        writer.write(100, "pose", {"x": np.float64(1.5), "ok": np.bool_(True), "n": np.int64(3)})
    assert path.read_text() == (
        HEADER_LINE
        + '{"t":0,"stream":"state","value":"S1"}\n'
        + '{"t":12.5,"stream":"faceAngle","value":null}\n'
        + '{"t":100,"stream":"pose","value":{"x":1.5,"ok":true,"n":3}}\n'
    )


def test_writer_constructor_does_no_io(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    RecordingWriter(path, HEADER)
    assert not path.exists()


def test_writer_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text("precious\n")
    with pytest.raises(SortsketchError) as info:
        RecordingWriter(path, HEADER).open()
    assert str(info.value) == f"{path}: file exists; refusing to overwrite a recording"
    assert path.read_text() == "precious\n"


def test_writer_rejects_time_going_backwards(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "r.jsonl", HEADER) as writer:
        writer.write(100, "a", 1)
        with pytest.raises(ValueError, match="previous t"):
            writer.write(99, "a", 1)


def test_writer_rejects_infinite_values_and_contradicting_headers(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "r.jsonl", HEADER) as writer, pytest.raises(ValueError):
        writer.write(0, "a", math.inf)
    with pytest.raises(ValueError, match="version"):
        RecordingWriter(tmp_path / "s.jsonl", {"version": 2}).open()


def test_write_then_read_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    records = [(0.0, "state", "S1"), (0.0, "x", [1, {"a": None}]), (250.25, "tap", True)]
    with RecordingWriter(path, HEADER) as writer:
        for record in records:
            writer.write(*record)
    recording = read_recording(path)
    assert recording.header == {"sortsketch": "recording", "version": 1, **HEADER}
    assert recording.records == records
    assert recording.lines == [2, 3, 4]
    assert recording.stream_names == ["state", "x", "tap"]
    tap = recording.stream("tap")
    assert tap.times.tolist() == [250.25] and tap.values == [True] and tap.lines.tolist() == [4]
    assert recording.stream("absent").times.shape == (0,)


def test_truncated_last_line_is_dropped_with_a_warning(tmp_path: Path) -> None:
    path = write_text(
        tmp_path / "r.jsonl",
        HEADER_LINE.strip(),
        '{"t":0,"stream":"state","value":"S1"}',
        '{"t":100,"stream":"state","val',
        newline_at_end=False,
    )
    with pytest.warns(TruncatedRecordingWarning) as caught:
        recording = read_recording(path)
    assert str(caught[0].message) == (
        f"{path}:3: last line is truncated (writer interrupted?); dropped it"
    )
    assert recording.records == [(0.0, "state", "S1")]


def test_truncated_last_line_cut_inside_a_utf8_character_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    whole = '{"t":0,"stream":"say","value":"é"}'.encode()
    path.write_bytes(HEADER_LINE.encode() + whole[: whole.index("é".encode()) + 1])
    with pytest.warns(TruncatedRecordingWarning):
        assert read_recording(path).records == []


def test_complete_last_line_without_newline_is_kept(tmp_path: Path) -> None:
    path = write_text(
        tmp_path / "r.jsonl",
        HEADER_LINE.strip(),
        '{"t":5,"stream":"a","value":1}',
        newline_at_end=False,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_recording(path).records == [(5.0, "a", 1)]


def test_malformed_line_before_the_last_is_an_error(tmp_path: Path) -> None:
    path = write_text(
        tmp_path / "r.jsonl",
        HEADER_LINE.strip(),
        '{"t":0,"stream":"a","value":1',
        '{"t":5,"stream":"a","value":1}',
    )
    with pytest.raises(TraceFormatError) as info:
        read_recording(path)
    assert str(info.value) == (
        f"{path}:2: error: not valid JSON (Expecting ',' delimiter at column 30)"
    )


@pytest.mark.parametrize(
    ("lines", "line", "message"),
    [
        ([], 1, "empty file (no recording header)"),
        (["[1, 2]"], 1, "the header must be a JSON object"),
        (["{not json"], 1, "the header is not valid JSON"),
        (
            ['{"version":1}'],
            1,
            'not a sortsketch recording (the header lacks "sortsketch": "recording")',
        ),
        (
            ['{"sortsketch":"recording","version":2}'],
            1,
            "unsupported recording version 2 (expected 1)",
        ),
        (['{"sortsketch":"recording"}'], 1, "unsupported recording version null (expected 1)"),
        (
            ['{"sortsketch":"recording","version":1,"tick_ms":0}'],
            1,
            '"tick_ms" must be a positive number, got 0',
        ),
        ([HEADER_LINE.strip(), "[1]", "{}"], 2, "a record must be a JSON object"),
        ([HEADER_LINE.strip(), '{"t":1,"value":2}', "{}"], 2, 'record lacks the key "stream"'),
        (
            [HEADER_LINE.strip(), '{"t":true,"stream":"a","value":2}'],
            2,
            '"t" must be a non-negative number, got True',
        ),
        (
            [HEADER_LINE.strip(), '{"t":-1,"stream":"a","value":2}'],
            2,
            '"t" must be a non-negative number, got -1',
        ),
        (
            [HEADER_LINE.strip(), '{"t":1,"stream":"","value":2}'],
            2,
            '"stream" must be a non-empty string',
        ),
        (
            [
                HEADER_LINE.strip(),
                '{"t":100,"stream":"a","value":2}',
                '{"t":99.5,"stream":"b","value":2}',
            ],
            3,
            "time goes backwards: t=99.5 ms after t=100 ms",
        ),
    ],
)
def test_malformed_recordings_name_file_and_line(
    tmp_path: Path, lines: list[str], line: int, message: str
) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text("".join(f"{x}\n" for x in lines))
    with pytest.raises(TraceFormatError) as info:
        read_recording(path)
    assert str(info.value) == f"{path}:{line}: error: {message}"


def test_missing_recording_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError) as info:
        read_recording(tmp_path / "nope.jsonl")
    assert str(info.value) == f"{tmp_path / 'nope.jsonl'}: no such file"


WRITER_SCRIPT = textwrap.dedent(
    """
    import sys
    from sortsketch.traces.recording import RecordingWriter

    writer = RecordingWriter(sys.argv[1], {"program": "kill", "tick_ms": 100})
    writer.open()
    t = 0
    while True:
        writer.write(t, "blob", "x" * 5000)
        t += 1
        if t == 200:
            print("written", flush=True)
    """
)


def test_kill_9_loses_at_most_the_line_being_written(tmp_path: Path) -> None:
    path = tmp_path / "killed.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER_SCRIPT, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline() == "written\n"
    finally:
        proc.kill()  # SIGKILL: no cleanup, no close(), no flush at exit
        proc.wait()
    assert proc.returncode == -9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedRecordingWarning)
        recording = read_recording(path)
    assert recording.header["program"] == "kill"
    times = [record.t for record in recording.records]
    assert len(times) >= 200
    assert times == list(range(len(times)))
    assert all(record.value == "x" * 5000 for record in recording.records)


def test_read_json_array_locates_items_by_line(tmp_path: Path) -> None:
    path = tmp_path / "a.json"
    path.write_text('[\n  {"a": 1},\n\n  "b", [2,\n 3]\n  , 4]\n')
    assert read_json_array(path, "thing") == [(2, {"a": 1}), (4, "b"), (4, [2, 3]), (6, 4)]
    path.write_text('{"a": 1}')
    with pytest.raises(TraceFormatError) as info:
        read_json_array(path, "a thing")
    assert str(info.value) == f"{path}:1: error: a thing must be a JSON array"
    path.write_text("[1,\n2,,]")
    with pytest.raises(TraceFormatError) as info:
        read_json_array(path, "a thing")
    assert str(info.value) == f"{path}:2: error: invalid JSON: Expecting value"


def test_write_json_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    path.write_text("old")
    write_json_atomic(path, [{"x": float("nan")}])
    assert json.loads(path.read_text()) == [{"x": None}]
    assert os.listdir(tmp_path) == ["c.json"]


def test_writer_refuses_what_the_reader_would_refuse(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    deep: list[object] = []
    for _ in range(100):
        deep = [deep]
    with RecordingWriter(path, HEADER) as writer:
        with pytest.raises(ValueError, match="beyond the 24 h"):
            writer.write(86_400_001, "x", 1)
        with pytest.raises(ValueError, match="longer than a recording line may be"):
            writer.write(0, "x", "y" * 1_100_000)
        with pytest.raises(ValueError, match="nested deeper than 64 levels"):
            writer.write(0, "x", deep)
        writer.write(86_400_000, "x", 1)
    assert [r.t for r in read_recording(path).records] == [86_400_000.0]


def test_writer_errors_about_the_folder_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    for path, reason in (
        (tmp_path / "none" / "r.jsonl", "no such directory"),
        (tmp_path / "file" / "r.jsonl", "no such directory (a parent is a file)"),
    ):
        with pytest.raises(SortsketchError) as info:
            RecordingWriter(path, HEADER).open()
        assert str(info.value) == f"{path}: {reason}"


def test_a_reserved_recording_is_written_only_while_still_empty(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    path.write_bytes(b"")
    with RecordingWriter(path, HEADER, reserved=True) as writer:
        writer.write(0, "x", 1)
    assert len(read_recording(path).records) == 1
    with pytest.raises(SortsketchError) as info:
        RecordingWriter(path, HEADER, reserved=True).open()
    assert str(info.value) == f"{path}: file exists; refusing to overwrite a recording"
    assert len(read_recording(path).records) == 1


def test_free_path_reserves_distinct_names_and_the_driver_writes_into_them(
    tmp_path: Path,
) -> None:
    from sortsketch.drivers.record import free_path, make_record_driver

    first = free_path(tmp_path, "neck-sim-seed1")
    second = free_path(tmp_path, "neck-sim-seed1")
    assert (first.name, second.name) == ("neck-sim-seed1.jsonl", "neck-sim-seed1-2.jsonl")
    assert first.read_bytes() == b"" and second.read_bytes() == b""
    make_record_driver(first, {"program": "neck"})  # reserved by us: accepted
    (tmp_path / "other.jsonl").write_bytes(b"")
    with pytest.raises(SortsketchError, match="refusing to overwrite a recording"):
        make_record_driver(tmp_path / "other.jsonl", {"program": "neck"})
    assert free_path(tmp_path, "../../etc/passwd").parent == tmp_path  # names are not paths


RESERVER = """
import sys
from pathlib import Path
from sortsketch.drivers.record import free_path, make_record_driver
import reactivex

folder, count, keep = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "keep"
for _ in range(count):
    path = free_path(folder, "qa-sim-seed1")
    print(path.name, flush=True)
if keep:  # record into the last one; the others stay unused
    make_record_driver(path, {"program": "qa"})(reactivex.empty()).dispose()
sys.stdin.readline()  # hold the reservations until the test has seen both processes' names
"""


def test_concurrent_same_seed_runs_get_distinct_recordings_and_unused_ones_vanish(
    tmp_path: Path,
) -> None:
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", RESERVER, str(tmp_path), "30", keep],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )
        for keep in ("keep", "drop")
    ]
    outputs: list[list[str]] = []
    for proc in procs:
        assert proc.stdout is not None
        outputs.append([proc.stdout.readline().strip() for _ in range(30)])
    names = outputs[0] + outputs[1]
    assert len(set(names)) == 60  # while both hold their names, no name is handed out twice
    for proc in procs:
        proc.communicate("\n", timeout=300)
    assert [proc.returncode for proc in procs] == [0, 0]
    kept = outputs[0][-1]
    assert os.listdir(tmp_path) == [kept]  # the empty reservations are removed at exit
    assert read_recording(tmp_path / kept).header["program"] == "qa"


def test_a_recording_folder_that_is_a_file_is_one_line(tmp_path: Path) -> None:
    from sortsketch.drivers.record import check_recording_dir

    (tmp_path / "recordings").write_text("")
    with pytest.raises(SortsketchError) as info:
        check_recording_dir(tmp_path / "recordings")
    assert str(info.value) == f"{tmp_path / 'recordings'}: not a folder (cannot record into it)"
    with pytest.raises(SortsketchError) as info:
        check_recording_dir(tmp_path / "recordings" / "sub")
    assert str(info.value) == (
        f"{tmp_path / 'recordings' / 'sub'}: cannot create the recording folder "
        f"(a parent is not a folder)"
    )


def test_read_json_file_applies_the_limits_and_locates_literals(tmp_path: Path) -> None:
    path = tmp_path / "h.json"
    path.write_text('{"name": "1e400",\n "level": 1e400}')
    with pytest.raises(TraceFormatError) as info:
        read_json_file(path, "holes file")
    assert str(info.value) == f"{path}:2: error: invalid JSON: the number 1e400 is out of range"
    path.write_text('{"level": 3, "deep": "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[["}')
    assert read_json_file(path, "holes file")["level"] == 3  # brackets in strings do not nest


def test_the_end_record_is_the_last_line_and_reads_back_apart_from_the_records(
    tmp_path: Path,
) -> None:
    path = tmp_path / "r.jsonl"
    with RecordingWriter(path, HEADER) as writer:
        writer.write(0, "state", "idle")
        writer.write(150, "nextTapped", True)
        writer.write_end(1000, 10)
        with pytest.raises(RuntimeError, match="end record already"):
            writer.write(1000, "nextTapped", True)
        with pytest.raises(RuntimeError, match="end record already"):
            writer.write_end(1100, 11)
    assert path.read_text().splitlines()[-1] == '{"t":1000,"stream":"#end","value":10}'
    recording = read_recording(path)
    assert recording.end == Record(1000.0, END_STREAM, 10) and recording.end_line == 4
    assert recording.records == [Record(0.0, "state", "idle"), Record(150.0, "nextTapped", True)]
    assert recording.stream_names == ["state", "nextTapped"] and recording.last_t == 150.0


def test_a_recording_without_an_end_record_reads_as_before(tmp_path: Path) -> None:
    path = write_text(tmp_path / "r.jsonl", HEADER_LINE.rstrip("\n"),
                      '{"t":0,"stream":"state","value":"idle"}')
    recording = read_recording(path)
    assert recording.end is None and recording.end_line is None
    assert recording.records == [Record(0.0, "state", "idle")]


def test_the_writer_keeps_the_end_stream_for_the_end_record(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "r.jsonl", HEADER) as writer:
        with pytest.raises(ValueError, match="the end record's stream"):
            writer.write(0, END_STREAM, 3)
        writer.write(250, "state", "idle")
        with pytest.raises(ValueError, match="after the last record"):
            writer.write_end(250, 3)
        with pytest.raises(ValueError, match=">= the previous t"):
            writer.write_end(200, 2)
        with pytest.raises(ValueError, match="integer >= 0"):
            writer.write_end(300, -1)
    assert (tmp_path / "r.jsonl").read_text().count("\n") == 2  # header, one record


def test_a_run_that_ended_before_its_first_tick_ends_at_zero(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with RecordingWriter(path, HEADER) as writer:
        writer.write(0, "say", "Hi")  # init's outputs are stamped 0
        writer.write_end(0, 0)
    recording = read_recording(path)
    assert recording.end == Record(0.0, END_STREAM, 0)
    assert recording.records == [Record(0.0, "say", "Hi")]


def test_the_end_stream_cannot_be_a_sketch_name() -> None:
    from sortsketch.language import compile_source

    source = 'program p; tick 100; states "a"; input {}: event;\ntransition {{ }}\n'
    assert compile_source(source.format(END_STREAM.lstrip("#"))).inputs == {"end": "event"}
    with pytest.raises(SortsketchError, match="unexpected character '#'"):
        compile_source(source.format(END_STREAM))


@pytest.mark.parametrize(
    ("end", "tick", "expected"),
    [(0, 100, 0), (1000, 100, 10), (1000, 300, 4), (999.999, 100, 10), (1000.001, 100, 11),
     (0.7, 0.1, 7), (26000.0, 100 / 3, 780), (223.2, 0.3, 744)],
)
def test_ticks_before_counts_the_ticks_that_start_before_the_end(
    end: float, tick: float, expected: int
) -> None:
    assert ticks_before(end, tick) == expected
    assert (expected - 1) * tick < end <= expected * tick or end == expected == 0


def record_driven(path: Path, records: list[Record]) -> Path:
    """Feed ``records`` to the record driver (as ``main``'s sink would), then dispose it."""
    from reactivex.subject import Subject

    from sortsketch.drivers.record import make_record_driver

    sink: Subject[Record] = Subject()
    source = make_record_driver(path, {"program": "p", "tick_ms": 100})(sink)
    try:
        for record in records:
            sink.on_next(record)
    finally:
        source.dispose()
    return path


# What main hands the driver for init and two ticks: each tick's records, then its end.
TWO_TICKS = [
    Record(0.0, "say", "Hi"), Record(0.0, END_STREAM, 0),
    Record(20.0, "level", 1.0), Record(99.999, "state", "a"), Record(100.0, END_STREAM, 1),
    Record(199.999, "say", "Bye"), Record(200.0, END_STREAM, 2),
]


def test_the_record_driver_writes_the_last_tick_end_once_when_disposed(tmp_path: Path) -> None:
    path = record_driven(tmp_path / "r.jsonl", TWO_TICKS)
    recording = read_recording(path)
    assert recording.end == Record(200.0, END_STREAM, 2) and recording.end_line == 6
    assert [r.stream for r in recording.records] == ["say", "level", "state", "say"]


def test_a_record_driver_disposed_in_the_middle_of_a_tick_writes_no_end_record(
    tmp_path: Path,
) -> None:
    # a Ctrl-C between a tick's records and its end: the tick may be cut short
    path = record_driven(tmp_path / "r.jsonl", [*TWO_TICKS[:5], Record(150.0, "level", 2.0)])
    recording = read_recording(path)
    assert recording.end is None and recording.last_t == 150.0


def test_a_record_that_cannot_be_written_leaves_the_file_without_an_end_record(
    tmp_path: Path,
) -> None:
    path = tmp_path / "r.jsonl"
    with pytest.raises(ValueError, match="infinite"):
        record_driven(path, [*TWO_TICKS[:2], Record(20.0, "level", [1.0, math.inf]),
                             Record(100.0, END_STREAM, 1)])
    assert read_recording(path).end is None


def test_a_record_driver_disposed_before_init_writes_only_the_header(tmp_path: Path) -> None:
    path = record_driven(tmp_path / "r.jsonl", [])
    assert path.read_text().count("\n") == 1 and read_recording(path).end is None
