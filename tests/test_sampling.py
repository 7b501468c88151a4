"""Tests of per-tick sampling and trace loading (sortsketch.traces.sampling)."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sortsketch.errors import SortsketchError, TraceFormatError, UsageError
from sortsketch.traces.recording import Record, Recording, RecordingWriter, read_recording
from sortsketch.traces.sampling import (
    InputKind,
    NoInputsWarning,
    load_trace,
    recording_ticks,
    require_ticks,
    tick_count,
    trace_from_recording,
)
from sortsketch.traces.targets import load_target

DATA = Path(__file__).parent / "data" / "traces"
NECK_INPUTS: dict[str, InputKind] = {
    "faceAngle": "number",
    "nextTapped": "event",
    "userPresent": "bool",
}


# Slow reference: the spec, one tick and one record at a time.
def reference_ticks(times: list[float], tick: float) -> int:
    if not times:
        return 0
    last = max(times)
    k = 0
    while (k + 1) * tick <= last:
        k += 1
    return k + 1


def reference_sample(
    records: list[tuple[float, str, Any]], name: str, kind: str, n_ticks: int, tick: float
) -> list[Any]:
    out: list[Any] = []
    for t in range(n_ticks):
        if kind == "event":
            out.append(any(s == name and t * tick <= r < (t + 1) * tick for r, s, _ in records))
            continue
        value: Any = math.nan if kind == "number" else False
        for r, s, v in records:
            if s == name and r < (t + 1) * tick:
                value = (math.nan if v is None else float(v)) if kind == "number" else v
        out.append(value)
    return out


def test_jsonl_sampling_follows_the_spec_tick_by_tick() -> None:
    # tick interval   faceAngle (last <end)  nextTapped  userPresent  state
    # 0   [0,100)     -3.5                   no          true         S1
    # 1   [100,200)   -31.25 (at 199.9)      no          true         S1
    # 2   [200,300)   -31.25                 yes (200)   false        S2
    # 3   [300,400)   12                     yes (399)   false        S2
    trace = load_trace(DATA / "neck.jsonl", NECK_INPUTS, 100)
    assert trace.n_ticks == 4
    assert trace.inputs["faceAngle"].dtype == np.float64
    assert trace.inputs["faceAngle"].tolist() == [-3.5, -31.25, -31.25, 12.0]
    assert trace.inputs["nextTapped"].tolist() == [False, False, True, True]
    assert trace.inputs["userPresent"].tolist() == [True, True, False, False]
    assert trace.states == ["S1", "S1", "S2", "S2"]
    assert trace.header is not None and trace.header["sketch_hash"] == "abc"
    assert trace.tick_ms == 100.0


def test_csv_and_jsonl_of_the_same_interaction_agree() -> None:
    csv = load_trace(DATA / "neck.csv", NECK_INPUTS, 100)
    jsonl = load_trace(DATA / "neck.jsonl", NECK_INPUTS, 100)
    assert csv.n_ticks == jsonl.n_ticks == 4
    assert csv.states == jsonl.states
    assert csv.header is None
    assert csv.inputs["nextTapped"].tolist() == [False, False, True, False]  # one tap only
    assert csv.inputs["userPresent"].tolist() == jsonl.inputs["userPresent"].tolist()


def test_recording_is_sampled_at_the_sketch_tick_not_the_header_tick() -> None:
    # header says 100 ms; at 200 ms per tick: [0,200) [200,400)
    trace = load_trace(DATA / "neck.jsonl", NECK_INPUTS, 200)
    assert trace.n_ticks == 2
    assert trace.inputs["faceAngle"].tolist() == [-31.25, 12.0]
    assert trace.inputs["nextTapped"].tolist() == [False, True]
    assert trace.states == ["S1", "S2"]


def test_an_absent_stream_is_nan_or_false_throughout() -> None:
    trace = load_trace(
        DATA / "neck.jsonl", {"faceAngle": "number", "voice": "number", "tap": "event"}, 100
    )
    assert np.isnan(trace.inputs["voice"]).all() and trace.inputs["voice"].shape == (4,)
    assert not trace.inputs["tap"].any() and trace.inputs["tap"].dtype == bool


def test_a_recording_without_any_input_warns() -> None:
    with pytest.warns(NoInputsWarning) as caught:
        trace = load_trace(DATA / "neck.jsonl", {"voice": "number"}, 100)
    assert str(caught[0].message) == (
        f"{DATA / 'neck.jsonl'}: none of the sketch's inputs (voice) occur in this recording "
        "(it has: state, faceAngle, userPresent, nextTapped, js.poses)"
    )
    assert trace.n_ticks == 4


def test_without_blanks_inputs_and_needs_no_csv_column(tmp_path: Path) -> None:
    for path in (DATA / "neck.jsonl", DATA / "neck.csv"):
        trace = load_trace(path, NECK_INPUTS, 100, without=["nextTapped", "faceAngle"])
        assert not trace.inputs["nextTapped"].any()
        assert np.isnan(trace.inputs["faceAngle"]).all()
        assert trace.inputs["userPresent"].any()
    path = tmp_path / "t.csv"
    path.write_text("a\n1\n")
    trace = load_trace(path, {"a": "bool", "b": "event"}, 100, without={"b"})
    assert trace.inputs["b"].tolist() == [False]


def test_without_an_unknown_input_is_a_usage_error() -> None:
    with pytest.raises(UsageError) as info:
        load_trace(DATA / "neck.csv", NECK_INPUTS, 100, without=["nose"])
    assert str(info.value) == (
        "cannot drop input 'nose': the sketch has no such input "
        "(inputs: faceAngle, nextTapped, userPresent)"
    )


def test_csv_lacking_an_input_column_names_it() -> None:
    with pytest.raises(TraceFormatError) as info:
        load_trace(DATA / "neck.csv", {"noseAngle": "number"}, 100)
    assert str(info.value) == (
        f"{DATA / 'neck.csv'}:1: error: missing column 'noseAngle' (number input of the sketch)"
    )


def test_csv_time_column_is_checked_against_the_sketch_tick() -> None:
    with pytest.raises(TraceFormatError) as info:
        load_trace(DATA / "neck.csv", NECK_INPUTS, 50)
    assert str(info.value) == (
        f"{DATA / 'neck.csv'}:3: error: column t: 100 ms, expected 50 ms (row 1 at 50 ms/tick)"
    )


@pytest.mark.parametrize(
    ("value", "kind", "message"),
    [
        ('"high"', "number", 'stream x: value "high" is not a number or null'),
        ("true", "number", "stream x: value True is not a number or null"),
        ("1", "bool", "stream x: value 1 is not true or false"),
        ("null", "bool", "stream x: value None is not true or false"),
    ],
)
def test_wrong_typed_values_name_the_line(
    tmp_path: Path, value: str, kind: InputKind, message: str
) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text(
        '{"sortsketch":"recording","version":1}\n{"t":0,"stream":"x","value":null}\n'.replace(
            "null", "true" if kind == "bool" else "1"
        )
        + f'{{"t":5,"stream":"x","value":{value}}}\n'
    )
    with pytest.raises(TraceFormatError) as info:
        load_trace(path, {"x": kind}, 100)
    assert str(info.value) == f"{path}:3: error: {message}"
    load_trace(path, {"x": "event"}, 100)  # an event's value may be anything


def test_states_must_start_at_tick_zero_and_be_names(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    path.write_text(
        '{"sortsketch":"recording","version":1}\n{"t":250,"stream":"state","value":"S1"}\n'
    )
    with pytest.raises(TraceFormatError) as info:
        load_trace(path, {}, 100)
    assert str(info.value) == (
        f"{path}:2: error: stream state: first state at t=250 ms, after tick 0 "
        "(the state must be recorded at the start)"
    )
    path.write_text('{"sortsketch":"recording","version":1}\n{"t":0,"stream":"state","value":3}\n')
    with pytest.raises(TraceFormatError, match="3 is not a state name"):
        load_trace(path, {}, 100)


def test_file_errors_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError) as info:
        load_trace(tmp_path / "gone.jsonl", {}, 100)
    assert str(info.value) == f"{tmp_path / 'gone.jsonl'}: no such file"
    with pytest.raises(SortsketchError) as info:
        load_trace(tmp_path / "trace.txt", {}, 100)
    assert str(info.value) == (
        f"{tmp_path / 'trace.txt'}: unknown trace format '.txt' (expected .csv or .jsonl)"
    )
    with pytest.raises(UsageError):
        load_trace(DATA / "neck.csv", {}, 0)


def test_header_only_recording_has_no_ticks(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    with RecordingWriter(path, {"program": "p"}):
        pass
    trace = load_trace(path, {"a": "number", "b": "event"}, 100)
    assert trace.n_ticks == 0 and trace.inputs["a"].shape == (0,) and trace.states is None


@pytest.mark.parametrize(
    ("last", "tick", "expected"),
    [
        (None, 100, 0),
        (0, 100, 1),
        (99.99, 100, 1),
        (100, 100, 2),
        (0.7, 0.1, 7),
        # floor(x / tick) rounds up to 780 / 743 here, but x < 780 * tick
        (26000.0, 100 / 3, 780),
        (222.89999999999998, 0.3, 743),
    ],
)
def test_tick_count_is_floor_plus_one_consistent_with_intervals(
    last: float | None, tick: float, expected: int
) -> None:
    assert tick_count(last, tick) == expected
    if last is not None:  # the last record lies in the last tick's interval
        assert (expected - 1) * tick <= last < expected * tick


KINDS: dict[str, InputKind] = {"n": "number", "b": "bool", "e": "event"}
values_for = {
    "n": st.one_of(st.none(), st.floats(-1e6, 1e6)),
    "b": st.booleans(),
    "e": st.one_of(st.none(), st.booleans(), st.text(max_size=3)),
}


@st.composite
def recordings(draw: st.DrawFn) -> list[tuple[float, str, Any]]:
    stamps = draw(
        st.lists(
            st.one_of(
                st.floats(0, 2000, allow_nan=False), st.integers(0, 20).map(lambda k: k * 50.0)
            ),
            max_size=40,
        )
    )
    out = []
    for t in sorted(stamps):
        stream = draw(st.sampled_from(["n", "b", "e", "other"]))
        value = draw(values_for.get(stream, st.just(1)))
        out.append((t, stream, value))
    return out


@settings(max_examples=200, deadline=None)
@given(records=recordings(), tick=st.sampled_from([100.0, 50.0, 33.3, 0.1, 7.0, 100 / 3]))
def test_vectorized_sampling_equals_the_per_tick_reference(
    records: list[tuple[float, str, Any]], tick: float
) -> None:
    recording = Recording(
        path="mem.jsonl",
        header={},
        records=[Record(*r) for r in records],
        lines=list(range(2, 2 + len(records))),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoInputsWarning)
        trace = trace_from_recording(recording, KINDS, tick)
    n_ticks = reference_ticks([r[0] for r in records], tick)
    assert trace.n_ticks == n_ticks
    for name, kind in KINDS.items():
        expected = reference_sample(records, name, kind, n_ticks, tick)
        got = trace.inputs[name]
        assert got.shape == (n_ticks,)
        if kind == "number":
            np.testing.assert_array_equal(got, np.array(expected, dtype=np.float64))
        else:
            assert got.tolist() == expected


def test_sampling_a_long_recording_is_fast(tmp_path: Path) -> None:
    # an hour at 30 Hz of numbers, plus taps: ~108k records
    rng = np.random.default_rng(0)
    times = np.sort(rng.uniform(0, 3_600_000, 108_000))
    records = [Record(float(t), "n" if k % 10 else "e", float(k)) for k, t in enumerate(times)]
    recording = Recording("long.jsonl", {}, records, list(range(len(records))))
    trace = trace_from_recording(recording, {"n": "number", "e": "event"}, 100)
    assert trace.n_ticks == math.floor(times[-1] / 100) + 1
    assert 10_000 < trace.inputs["e"].sum() <= 10_800


# Targets (sortsketch.traces.targets) reuse the same readers and state sampling.


def test_targets_in_all_three_formats_agree() -> None:
    assert load_target(DATA / "target.csv", 100) == ["S1", "S2", "S2"]
    assert load_target(DATA / "target.json", 100) == ["S1", "S2", "S2"]
    assert load_target(DATA / "neck.jsonl", 100) == ["S1", "S1", "S2", "S2"]


def test_recording_target_takes_the_requested_length_holding_the_last_state() -> None:
    assert load_target(DATA / "neck.jsonl", 100, n_ticks=6) == ["S1", "S1"] + ["S2"] * 4
    assert load_target(DATA / "neck.jsonl", 100, n_ticks=2) == ["S1", "S1"]


def test_explicit_targets_of_the_wrong_length_are_rejected() -> None:
    with pytest.raises(TraceFormatError) as info:
        load_target(DATA / "target.json", 100, n_ticks=4)
    assert (
        str(info.value) == f"{DATA / 'target.json'}: error: the target has 3 ticks, the trace has 4"
    )


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("t.json", '["S1",\n 2]', "{path}:2: error: target item 1: 2 is not a state name"),
        ("t.json", '{"S1": 1}', "{path}:1: error: a target must be a JSON array"),
        (
            "t.csv",
            "t,state\n0,S1\n50,S2\n",
            "{path}:3: error: column t: 50 ms, expected 100 ms (row 1 at 100 ms/tick)",
        ),
        ("t.csv", "t\n0\n", "{path}:1: error: missing column 'state'"),
        (
            "t.jsonl",
            '{"sortsketch":"recording","version":1}\n{"t":0,"stream":"a","value":1}\n',
            "{path}: error: the recording has no 'state' stream",
        ),
    ],
)
def test_malformed_targets_are_rejected(tmp_path: Path, name: str, text: str, message: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(TraceFormatError) as info:
        load_target(path, 100)
    assert str(info.value) == message.format(path=path)


def test_unknown_target_format_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError, match=r"unknown target format '\.txt'"):
        load_target(tmp_path / "t.txt", 100)


def test_tick_count_of_huge_times_is_an_error_not_a_hang() -> None:
    # 1e300 / 100 rounds so that (k + 1) * 100 == 1e300 forever: the old loop never ended
    for last, tick in ((1e300, 100), (1734280000000, 100), (86_400_000, 1e-3)):
        with pytest.raises(SortsketchError) as info:
            tick_count(last, tick)
        assert "; a trace may have at most 10000000 ticks" in str(info.value)
    with pytest.raises(TraceFormatError) as info:
        tick_count(1e300, 100, "r.jsonl")
    assert str(info.value) == (
        "r.jsonl: error: 1e+298 ticks of 100 ms; a trace may have at most 10000000 ticks"
    )
    assert tick_count(86_400_000, 10) == 8_640_001  # 24 h at 10 ms is within the limit


@settings(max_examples=300, deadline=None)
@given(
    ticks=st.integers(0, 9_999_990),
    offset=st.floats(0, 1, exclude_max=True),
    tick=st.sampled_from([100.0, 33.3, 0.1, 7.0, 100 / 3, 1.0]),
)
def test_tick_count_agrees_with_the_interval_test_up_to_the_limit(
    ticks: int, offset: float, tick: float
) -> None:
    last = (ticks + offset) * tick
    count = tick_count(last, tick)
    assert (count - 1) * tick <= last < count * tick


def test_require_ticks_passes_traces_with_ticks_and_names_empty_ones(tmp_path: Path) -> None:
    trace = load_trace(DATA / "neck.csv", NECK_INPUTS, 100)
    assert require_ticks(trace) is trace
    path = tmp_path / "r.jsonl"
    with RecordingWriter(path, {"program": "p"}):
        pass
    with pytest.raises(TraceFormatError) as info:
        require_ticks(load_trace(path, NECK_INPUTS, 100), "compare")
    assert str(info.value) == f"{path}: error: no ticks to compare (the file has a header and no records)"


def test_an_explicit_tick_count_beyond_the_limit_is_refused(tmp_path: Path) -> None:
    recording = read_recording(DATA / "neck.jsonl")
    with pytest.raises(TraceFormatError, match="a trace may have at most 10000000 ticks"):
        trace_from_recording(recording, NECK_INPUTS, 100, n_ticks=10**12)
    with pytest.raises(TraceFormatError, match="a trace may have at most 10000000 ticks"):
        load_target(DATA / "neck.jsonl", 100, n_ticks=10**12)


def quiet_end(path: Path, end: bool) -> Path:
    """A 10-tick run at 100 ms whose inputs stop after tick 1, with or without its end record.

    ========= ===== ===== ===== ... =====
    tick        0     1     2   ...   9
    faceAngle  12    12    12   ...  12     (one record, at 0 ms: held)
    nextTapped  .     x     .   ...   .     (one tap, at 150 ms)
    state      a     b     b    ...   b     (the last change at 199.999 ms)
    ========= ===== ===== ===== ... =====
    """
    with RecordingWriter(path, {"program": "p", "tick_ms": 100}) as writer:
        writer.write(0, "faceAngle", 12)
        writer.write(99.999, "state", "a")
        writer.write(150, "nextTapped", True)
        writer.write(199.999, "state", "b")
        if end:
            writer.write_end(1000, 10)
    return path


def test_an_end_record_gives_the_trace_all_its_ticks_holding_inputs_without_events(
    tmp_path: Path,
) -> None:
    trace = load_trace(quiet_end(tmp_path / "r.jsonl", end=True), NECK_INPUTS, 100)
    assert trace.n_ticks == 10
    assert trace.inputs["faceAngle"].tolist() == [12.0] * 10
    assert trace.inputs["nextTapped"].tolist() == [False, True] + [False] * 8
    assert trace.inputs["userPresent"].tolist() == [False] * 10
    assert trace.states == ["a"] + ["b"] * 9


def test_without_its_end_record_the_same_run_stops_at_its_last_record(tmp_path: Path) -> None:
    trace = load_trace(quiet_end(tmp_path / "r.jsonl", end=False), NECK_INPUTS, 100)
    assert trace.n_ticks == 2 and trace.states == ["a", "b"]


def test_an_end_record_is_sampled_at_the_sketch_tick_too(tmp_path: Path) -> None:
    recording = read_recording(quiet_end(tmp_path / "r.jsonl", end=True))
    # ticks of 300 ms starting before 1000 ms: 0, 300, 600, 900
    assert recording_ticks(recording, 300) == 4
    assert load_trace(recording.path, NECK_INPUTS, 300).n_ticks == 4
    assert recording_ticks(recording, 100) == 10
    assert recording_ticks(read_recording(quiet_end(tmp_path / "k.jsonl", end=False)), 100) == 2


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(0, 100_000),
    tick=st.floats(0.01, 5000, allow_nan=False, allow_infinity=False),
)
def test_tick_count_to_an_end_on_the_grid_is_the_number_of_ticks_run(n: int, tick: float) -> None:
    # the record driver writes the end of tick n - 1 as main computes it: n * tick
    assert tick_count(None, tick, end_ms=n * tick) == n
    assert tick_count(n * tick + 1e6, tick, end_ms=n * tick) == n  # the end decides, not the last


def test_tick_count_to_an_end_beyond_the_limit_is_an_error_not_a_hang() -> None:
    with pytest.raises(TraceFormatError, match="a trace may have at most"):
        tick_count(None, 1e-6, "r.jsonl", end_ms=86_400_000)


def test_importing_the_sampling_module_does_not_load_the_parser() -> None:
    # a fresh interpreter: this one has long since imported lark through other tests
    probe = (
        "import sys, sortsketch.traces.sampling\n"
        "print(sorted(m for m in sys.modules if m == 'lark' or m.startswith(('lark.', "
        "'sortsketch.language'))))"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=60, check=True)
    assert done.stdout.strip() == "[]"
