"""Tests of overlap, implicit and programmer corrections (sortsketch.repair.corrections)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sortsketch.errors import SortsketchError, TraceFormatError, UsageError
from sortsketch.repair.corrections import (
    Correction,
    FeedbackKind,
    LengthMismatchError,
    apply_corrections,
    implicit_correction,
    load_corrections,
    overlap,
    save_corrections,
    window_ticks,
)

DATA = Path(__file__).parent / "data" / "traces"


def taps(n_ticks: int, *ticks: int) -> np.ndarray:
    fired = np.zeros(n_ticks, dtype=bool)
    fired[list(ticks)] = True
    return fired


def test_overlap_is_the_fraction_of_equal_ticks() -> None:
    assert overlap(["A", "B", "B", "C"], ["A", "B", "C", "C"]) == 0.75
    assert overlap([], []) == 1.0
    assert overlap(["A"], ["B"]) == 0.0


def test_overlap_of_different_lengths_is_a_value_error_and_a_user_error() -> None:
    with pytest.raises(LengthMismatchError) as info:
        overlap(["A"], ["A", "B"])
    assert isinstance(info.value, ValueError) and isinstance(info.value, SortsketchError)
    assert str(info.value) == "cannot compare state traces of different lengths (1 and 2 ticks)"


@pytest.mark.parametrize(
    ("window_ms", "tick_ms", "expected"),
    [(0, 100, 0), (1000, 100, 10), (149, 100, 1), (150, 100, 2), (250, 100, 3), (49.9, 100, 0)],
)
def test_window_ticks_rounds_half_up(window_ms: float, tick_ms: float, expected: int) -> None:
    assert window_ticks(window_ms, tick_ms) == expected


def test_window_ticks_rejects_bad_values() -> None:
    with pytest.raises(UsageError, match=">= 0 ms"):
        window_ticks(-1, 100)
    with pytest.raises(UsageError, match="positive"):
        window_ticks(100, 0)


def test_back_feedback_rewrites_the_whole_previous_run() -> None:
    # tick      0  1  2  3  4  5  6
    # recorded  A  A  B  B  B  A  A     "go back" tapped at 5 (B -> A)
    # corrected A  A  A  A  A  A  A     run of B (2..4) was wrong
    recorded = ["A", "A", "B", "B", "B", "A", "A"]
    got = implicit_correction(recorded, [("back", taps(7, 5))], window=1)
    assert got == ["A"] * 7
    assert recorded == ["A", "A", "B", "B", "B", "A", "A"]  # input untouched


def test_back_feedback_can_reach_tick_zero() -> None:
    assert implicit_correction(["B", "B", "A"], [("back", taps(3, 2))], 0) == ["A", "A", "A"]


def test_next_feedback_moves_the_transition_earlier_by_the_window() -> None:
    # tick      0  1  2  3  4  5
    # recorded  A  A  A  A  B  B     "next" tapped at 4 (A -> B), window 2
    # corrected A  A  B  B  B  B
    recorded = ["A", "A", "A", "A", "B", "B"]
    assert implicit_correction(recorded, [("next", taps(6, 4))], 2) == [
        "A",
        "A",
        "B",
        "B",
        "B",
        "B",
    ]
    assert implicit_correction(recorded, [("next", taps(6, 4))], 10) == ["B"] * 6
    assert implicit_correction(recorded, [("next", taps(6, 4))], 0) == recorded


def test_feedback_without_a_state_change_or_a_change_without_feedback_does_nothing() -> None:
    recorded = ["A", "A", "B", "B"]
    assert implicit_correction(recorded, [("next", taps(4, 1, 3))], 2) == recorded
    assert implicit_correction(recorded, [("next", taps(4))], 2) == recorded
    assert implicit_correction(recorded, [("back", taps(4, 0))], 2) == recorded  # i >= 1 only


def test_first_declared_feedback_wins_on_the_same_tick() -> None:
    recorded = ["A", "A", "B", "B", "C"]
    back_then_next: list[tuple[FeedbackKind, np.ndarray]] = [
        ("back", taps(5, 4)),
        ("next", taps(5, 4)),
    ]
    next_then_back: list[tuple[FeedbackKind, np.ndarray]] = [
        ("next", taps(5, 4)),
        ("back", taps(5, 4)),
    ]
    assert implicit_correction(recorded, back_then_next, 1) == ["A", "A", "C", "C", "C"]
    assert implicit_correction(recorded, next_then_back, 1) == ["A", "A", "B", "C", "C"]


def test_rules_read_the_original_trace_in_tick_order() -> None:
    # tick      0  1  2  3  4
    # recorded  A  B  B  C  C     next at 1 (A->B), back at 3 (B->C), window 1
    # after 1:  B  B  B  C  C
    # after 3:  B  C  C  C  C     run of B in the ORIGINAL starts at 1
    recorded = ["A", "B", "B", "C", "C"]
    feedback: list[tuple[FeedbackKind, np.ndarray]] = [("next", taps(5, 1)), ("back", taps(5, 3))]
    assert implicit_correction(recorded, feedback, 1) == ["B", "C", "C", "C", "C"]


def test_feedback_of_the_wrong_length_is_rejected() -> None:
    with pytest.raises(LengthMismatchError, match=r"shape \(3,\), the state trace 4 ticks"):
        implicit_correction(["A"] * 4, [("back", taps(3))], 1)
    with pytest.raises(ValueError, match="unknown kind 'skip'"):
        implicit_correction(["A"], [("skip", taps(1))], 1)  # type: ignore[list-item]


@st.composite
def traces_with_feedback(draw: st.DrawFn) -> tuple[list[str], list[tuple[str, np.ndarray]], int]:
    n_ticks = draw(st.integers(0, 30))
    states = draw(st.lists(st.sampled_from("ABC"), min_size=n_ticks, max_size=n_ticks))
    kinds = draw(st.lists(st.sampled_from(["back", "next"]), max_size=3))
    feedback = [
        (k, np.array(draw(st.lists(st.booleans(), min_size=n_ticks, max_size=n_ticks)), dtype=bool))
        for k in kinds
    ]
    return states, feedback, draw(st.integers(0, 8))


def entitled_ticks(
    states: list[str], feedback: list[tuple[str, np.ndarray]], window: int
) -> set[int]:
    """Ticks some rule may rewrite: the window before each tapped change (slow, per tick)."""
    allowed: set[int] = set()
    for i in range(1, len(states)):
        fired = [kind for kind, row in feedback if row[i]]
        if states[i] == states[i - 1] or not fired:
            continue
        if fired[0] == "next":
            allowed.update(range(max(0, i - window), i))
        else:
            j = i - 1
            while j > 0 and states[j - 1] == states[i - 1]:
                j -= 1
            allowed.update(range(j, i))
    return allowed


@settings(max_examples=300, deadline=None)
@given(case=traces_with_feedback())
def test_correction_only_touches_the_ticks_it_is_entitled_to(
    case: tuple[list[str], list[tuple[str, np.ndarray]], int],
) -> None:
    states, feedback, window = case
    corrected = implicit_correction(states, feedback, window)  # type: ignore[arg-type]
    assert len(corrected) == len(states)
    allowed = entitled_ticks(states, feedback, window)
    for t, (before, after) in enumerate(zip(states, corrected, strict=True)):
        if t not in allowed:
            assert after == before, f"tick {t} changed outside every window"
        else:
            assert after in states  # only recorded states are written


@settings(max_examples=100, deadline=None)
@given(states=st.lists(st.sampled_from("ABC"), max_size=30), window=st.integers(0, 8))
def test_a_trace_without_feedback_is_unchanged(states: list[str], window: int) -> None:
    none_fired = np.zeros(len(states), dtype=bool)
    assert implicit_correction(states, [], window) == states
    assert (
        implicit_correction(states, [("next", none_fired), ("back", none_fired)], window) == states
    )


def test_load_corrections_reads_the_intervals() -> None:
    assert load_corrections(DATA / "corrections.json") == [
        Correction(0.0, 200.0, "S2"),
        Correction(100.0, 150.0, "S1"),
    ]


def test_apply_corrections_in_order_on_the_tick_grid() -> None:
    # tick (ms)  0   100  200  300
    # recorded   S1  S1   S1   S3
    # [0,200)S2  S2  S2   S1   S3
    # [100,150)  S2  S1   S1   S3
    corrections = load_corrections(DATA / "corrections.json")
    assert apply_corrections(["S1", "S1", "S1", "S3"], corrections, 100) == ["S2", "S1", "S1", "S3"]
    assert apply_corrections([], corrections, 100) == []


def test_apply_corrections_rejects_unknown_states_when_told_the_states() -> None:
    with pytest.raises(SortsketchError) as info:
        apply_corrections(["S1"], [Correction(0, 100, "S9")], 100, known_states={"S2", "S1"})
    assert str(info.value) == (
        "correction 0 (0-100 ms): unknown state 'S9' (the program's states: S1, S2)"
    )
    assert apply_corrections(["S1"], [Correction(0, 100, "S9")], 100) == ["S9"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[\n  {"from_ms": 0,',
            "{path}:2: error: invalid JSON: Expecting property name enclosed in double quotes",
        ),
        ('{"from_ms": 0}', "{path}:1: error: corrections must be a JSON array"),
        (
            '[\n  {"from_ms": 0, "to_ms": 1, "state": "A"},\n  {"from_ms": 0, "state": "A"}\n]',
            "{path}:3: error: correction 1: missing key 'to_ms'",
        ),
        (
            '[{"from_ms": 5, "to_ms": 1, "state": "A"}]',
            "{path}:1: error: correction 0: from_ms (5) is after to_ms (1)",
        ),
        (
            '[{"from_ms": 0, "to_ms": 1, "state": 3}]',
            "{path}:1: error: correction 0: 'state' must be a non-empty string",
        ),
        (
            '[{"from_ms": "0", "to_ms": 1, "state": "A"}]',
            "{path}:1: error: correction 0: 'from_ms' must be a number",
        ),
        (
            '[{"from_ms": 0, "to_ms": 1, "state": "A", "note": 1}]',
            "{path}:1: error: correction 0: unknown key 'note'",
        ),
        ("[\n\n  7]", "{path}:3: error: correction 0: expected an object, got a number"),
    ],
)
def test_malformed_corrections_are_located(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.json"
    path.write_text(text)
    with pytest.raises(TraceFormatError) as info:
        load_corrections(path)
    assert str(info.value) == message.format(path=path)


def test_save_then_load_round_trips_atomically(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    corrections = [Correction(0.0, 250.5, "S2"), Correction(300.0, 300.0, "S1")]
    save_corrections(path, corrections)
    assert load_corrections(path) == corrections
    assert json.loads(path.read_text())[0] == {"from_ms": 0.0, "to_ms": 250.5, "state": "S2"}
    save_corrections(path, corrections[:1])
    assert load_corrections(path) == corrections[:1]
    assert os.listdir(tmp_path) == ["c.json"]  # no temporary left behind


def test_a_failed_save_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    save_corrections(path, [Correction(0, 1, "S1")])
    with pytest.raises(TypeError):
        save_corrections(path, [Correction(0, 1, object())])  # type: ignore[arg-type]
    assert load_corrections(path) == [Correction(0, 1, "S1")]
    assert os.listdir(tmp_path) == ["c.json"]


def test_saving_over_a_folder_is_refused_without_a_temporary(tmp_path: Path) -> None:
    target = tmp_path / "taken"
    target.mkdir()
    (target / "inside").write_text("x")
    with pytest.raises(SortsketchError) as info:
        save_corrections(target, [Correction(0, 1, "S1")])
    assert str(info.value) == f"{target}: not a regular file (a directory); refusing to replace it"
    assert sorted(os.listdir(tmp_path)) == ["taken"]
    assert os.listdir(target) == ["inside"]


def test_a_large_corrections_file_loads_in_linear_time(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    items = [{"from_ms": k * 100.5, "to_ms": k * 100.5 + 50, "state": f"S{k % 7}"} for k in range(20_000)]
    path.write_text(json.dumps(items, indent=2))
    assert path.stat().st_size > 1_500_000
    start = time.perf_counter()
    corrections = load_corrections(path)
    elapsed = time.perf_counter() - start
    assert len(corrections) == 20_000
    assert corrections[-1] == Correction(19_999 * 100.5, 19_999 * 100.5 + 50, "S0")
    assert elapsed < 10  # 0.2 s here; the quadratic reader took 13 s (a generous bound)


def test_too_many_corrections_are_refused_at_the_first_one_too_many(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("sortsketch.repair.corrections.MAX_CORRECTIONS", 2)
    path = tmp_path / "c.json"
    item = '{"from_ms": 0, "to_ms": 1, "state": "A"}'
    path.write_text(f"[{item},\n{item},\n{item}]")
    with pytest.raises(TraceFormatError) as info:
        load_corrections(path)
    assert str(info.value) == f"{path}:3: error: corrections may hold at most 2 items"
