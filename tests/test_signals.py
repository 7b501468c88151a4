"""engine/signals.py: state-independent signals in the broadcast layout, by hand.

A signal has shape ``(s_1, ..., s_H, T)``: ``s_h`` is hole h's grid size if it
depends on hole h, else 1; ``T`` is 1 for a value constant in time. The
operators keep the scalar interpreter's semantics exactly (C ``fmod``, NaN
through ``min``/``max``, the first argument on ties).
"""

from __future__ import annotations

import numpy as np
import pytest

from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.signals import (
    Codes,
    HoleReads,
    SignalMemo,
    StaticSignals,
    binary,
    minmax,
    reads_list,
    temporal_op,
    union_mask,
    valid_index,
)
from sortsketch.errors import UsageError
from sortsketch.language import Program, compile_source

NAN = np.nan

SKETCH = """
states "a", "b";
input x: number;
const xs = [10, 20];
hole h ~ uniform(1, 3, step=1);
hole k ~ categorical("lo": 1, "hi": 1);
let above = x > h;
let mode = k == "hi";
let picked = xs[h - 1];
let smooth = average(x, 200);
transition { if (above && mode) { return "b"; } return "a"; }
"""
X = np.array([0.0, 2.0, 5.0, 1.0])


def same(a: np.ndarray, b: list[float]) -> bool:
    """Equal element for element, NaN equal to NaN."""
    return bool(np.array_equal(np.asarray(a, dtype=float), np.array(b), equal_nan=True))


def signals(program: Program, x: np.ndarray = X, memo: SignalMemo | None = None) -> StaticSignals:
    grid = HoleGrid.of(program)
    return StaticSignals(program, grid, Codes(program, grid), {"x": x}, len(x), memo)


# --- temporal operators: window k ticks over the last axis ----------------------------
#  t           0    1    2    3    4
#  x           1    2    3    4    5
#  delay 2     1    1    1    2    3      (before k ticks: the first value)
#  average 2   1   1.5   2    3    4      (mean of the last min(t, k) + 1 values)


def test_delay_reads_k_ticks_back_and_the_first_value_before_that() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert temporal_op("delay", x, 2).tolist() == [1, 1, 1, 2, 3]
    assert temporal_op("delay", x, 0).tolist() == x.tolist()


def test_average_is_the_mean_of_the_window_so_far() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert temporal_op("average", x, 2).tolist() == [1, 1.5, 2, 3, 4]
    assert temporal_op("average", x, 0).tolist() == x.tolist()


def test_a_bool_debounce_holds_only_after_k_plus_one_true_ticks() -> None:
    x = np.array([1, 1, 0, 1, 1, 1, 1], dtype=bool)
    #  t 0 1 2 3 4 5 6: true at t once x[t-2..t] are all true (and t >= 2)
    assert temporal_op("debounce", x, 2).tolist() == [0, 0, 0, 0, 0, 1, 1]


def test_a_number_debounce_is_the_windows_minimum_and_nan_reaches_the_whole_window() -> None:
    x = np.array([5.0, 3.0, 4.0, 6.0, 7.0, NAN, 8.0, 9.0, 10.0])
    assert same(temporal_op("debounce", x, 2), [NAN, NAN, 3, 3, 4, NAN, NAN, NAN, 8])


def test_temporal_operators_work_on_every_row_of_a_broadcast_signal() -> None:
    x = np.array([[1.0, 2.0, 3.0], [4.0, 4.0, 7.0]])  # two hole values, three ticks
    assert temporal_op("average", x, 1).tolist() == [[1, 1.5, 2.5], [4, 4, 5.5]]


# --- scalar operators ------------------------------------------------------------------


def test_modulo_is_c_fmod_and_division_by_zero_is_ieee() -> None:
    assert same(binary("%", np.array([-7.0, 7.0, 5.0]), np.array([3.0, -3.0, 0.0])), [-1, 1, NAN])
    assert same(binary("/", np.array([1.0, -1.0, 0.0]), np.zeros(3)), [np.inf, -np.inf, NAN])


def test_comparisons_with_nan_are_false_except_not_equal() -> None:
    a, b = np.array([NAN, 1.0]), np.array([1.0, NAN])
    for op in ("<", "<=", ">", ">=", "=="):
        assert binary(op, a, b).tolist() == [False, False]
    assert binary("!=", a, b).tolist() == [True, True]


def test_binary_operators_broadcast_hole_axes_against_time() -> None:
    per_hole = np.array([1.0, 3.0]).reshape(2, 1)  # (s_h, 1)
    over_time = np.array([0.0, 2.0, 4.0]).reshape(1, 3)  # (1, T)
    assert binary(">", over_time, per_hole).tolist() == [[0, 1, 1], [0, 0, 1]]


def test_min_and_max_propagate_nan_and_keep_the_first_argument_on_ties() -> None:
    low = minmax("min", np.array([-0.0, NAN, 1.0, 2.0]), np.array([0.0, 1.0, NAN, 1.0]))
    assert same(low, [0, NAN, NAN, 1])
    assert np.signbit(low[0])  # -0.0, the first argument, not 0.0
    assert not np.signbit(minmax("max", np.array([0.0]), np.array([-0.0]))[0])


def test_a_valid_index_is_a_whole_number_in_range() -> None:
    idx = np.array([0.0, 1.0, 1.5, -1.0, 2.0, NAN, np.inf])
    assert valid_index(idx, 2).tolist() == [True, True, False, False, False, False, False]


def test_union_mask_treats_none_as_nowhere() -> None:
    a, b = np.array([True, False]), np.array([False, False])
    assert union_mask(None, None) is None
    assert union_mask(a, None) is a and union_mask(None, b) is b
    both = union_mask(a, np.array([False, True]))
    assert both is not None and both.tolist() == [True, True]


# --- the program's signals -------------------------------------------------------------


def test_codes_put_states_first_then_every_other_string() -> None:
    program = compile_source(SKETCH)
    codes = Codes(program, HoleGrid.of(program))
    assert codes.codes == {"a": 0, "b": 1, "lo": 2, "hi": 3}
    assert codes.array("hi").tolist() == 3
    assert codes.array((10.0, 20.0)).tolist() == [10.0, 20.0]
    assert codes.array(True).dtype == bool


def test_each_signal_has_a_hole_axis_only_for_the_holes_it_reads() -> None:
    program = compile_source(SKETCH)
    s = signals(program)
    above = s.eval(program.lets["above"].expr)  # x > h: h is 1, 2 or 3
    assert above.shape == (3, 1, 4)
    assert above[:, 0, :].tolist() == [[0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 1, 0]]
    mode = s.eval(program.lets["mode"].expr)  # k == "hi": no time axis needed
    assert mode.shape == (1, 2, 1) and mode.reshape(-1).tolist() == [False, True]
    smooth = s.eval(program.lets["smooth"].expr)  # 200 ms at 100 ms a tick: 2 ticks
    assert smooth.shape == (1, 1, 4)
    assert smooth.reshape(-1).tolist() == pytest.approx([0, 1, 7 / 3, 8 / 3])


def test_hole_reads_are_the_grids_holes_named_directly_or_through_lets() -> None:
    program = compile_source(SKETCH)
    reads = HoleReads(program, ("h", "k"))
    guard = program.transition[0].cond  # above && mode
    assert reads(guard) == {"h", "k"}
    assert reads(program.lets["picked"].expr) == {"h"}
    assert reads(program.lets["smooth"].expr) == frozenset()
    assert HoleReads(program, ("k",))(program.lets["picked"].expr) == frozenset()


def test_a_bad_list_index_reads_element_0_and_is_marked_as_poison() -> None:
    program = compile_source(SKETCH)
    s = signals(program)
    picked = program.lets["picked"].expr  # xs[h - 1]: h = 3 reads xs[2], out of range
    assert s.eval(picked).reshape(-1).tolist() == [10, 20, 10]
    poison = s.poison(picked)
    assert poison is not None and poison.reshape(-1).tolist() == [False, False, True]
    assert s.poison(program.lets["above"].expr) is None


def test_reads_list_looks_through_lets() -> None:
    program = compile_source(SKETCH.replace("let smooth", "let viaLet = picked > 0;\nlet smooth"))
    assert reads_list(program, program.lets["picked"].expr)
    assert reads_list(program, program.lets["viaLet"].expr)
    assert not reads_list(program, program.lets["above"].expr)


def test_an_input_of_the_wrong_length_is_one_clear_error() -> None:
    program = compile_source(SKETCH)
    grid = HoleGrid.of(program)
    with pytest.raises(UsageError, match=r"^input 'x' has shape \(3,\), expected \(4,\)$"):
        StaticSignals(program, grid, Codes(program, grid), {"x": np.zeros(3)}, 4)


def test_a_memo_gives_a_temporal_result_back_and_refuses_other_codes() -> None:
    program = compile_source(SKETCH)
    memo = SignalMemo()
    first = signals(program, memo=memo)
    smooth = program.lets["smooth"].expr
    computed = first.eval(smooth)
    again = StaticSignals(program, first.grid, first.codes, {"x": X * 0}, 4, memo)
    # the memo is for one input trace: the second engine reads the first's result
    assert again.eval(smooth) is computed
    with pytest.raises(ValueError, match="share one Codes"):
        signals(program, memo=memo).eval(smooth)


def test_a_memo_drops_its_oldest_entries_past_its_size() -> None:
    program = compile_source(SKETCH)
    codes = Codes(program, HoleGrid.of(program))
    memo = SignalMemo(max_bytes=16)
    memo.put(codes, "a", np.zeros(1))  # 8 bytes
    memo.put(codes, "b", np.zeros(1))
    assert memo.get(codes, "a") is not None  # "a" is now the newest
    memo.put(codes, "c", np.zeros(1))
    assert memo.get(codes, "b") is None and memo.get(codes, "a") is not None
    memo.put(codes, "big", np.zeros(3))  # larger than the memo: not kept
    assert memo.get(codes, "big") is None and memo.bytes == 16
