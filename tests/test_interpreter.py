"""The scalar interpreter: per-construct behaviour and property tests.

The per-construct traces live in the compliance corpus (``tests/corpus``);
here are the interpreter's API (reset, step, run_trace, explain), its input
and hole validation, and hypothesis properties: temporal operators against
their definitions, IEEE-754 arithmetic against numpy's float64, and stepping
against ``run_trace``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from sortsketch.engine.interpreter import (
    Interpreter,
    fdiv,
    fmod,
    run_trace,
    tick_inputs,
    window_ticks,
)
from sortsketch.errors import SketchRuntimeError, UsageError
from sortsketch.language import Program, compile_source, load
from sortsketch.language import program as program_module
from sortsketch.language.ast import Value

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
special = st.sampled_from([0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, math.nan, 2.5, -7.0])
any_float = st.one_of(floats, special)


def same_floats(got: Sequence[float] | np.ndarray, want: Sequence[float] | np.ndarray) -> bool:
    """Bit-level equality up to NaN payloads: NaN matches NaN, the sign of zero counts."""
    a, b = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    if a.shape != b.shape:
        return False
    both_nan = np.isnan(a) & np.isnan(b)
    equal = (a == b) & (np.signbit(a) == np.signbit(b))
    return bool(np.all(both_nan | equal))


def outputs(name: str, result_outputs: Sequence[tuple[int, str, Value]]) -> list[Value]:
    """The values emitted on output ``name``, in order."""
    return [v for _, n, v in result_outputs if n == name]


# programs compiled once for the properties ------------------------------------

TEMPORAL = """
states "s";
input x: number;
input p: bool;
hole k1 ~ uniform(0, 1000, step=100);
hole k2 ~ uniform(0, 1000, step=100);
output avg: number;
output del: number;
output deb: bool;
output deb2: bool;
output debn: number;
transition {
  avg(average(x, k1));
  del(delay(x, k1));
  deb(debounce(p, k1));
  deb2(debounce(p, k2));
  debn(debounce(x, k1));
}
"""

ARITH = """
states "s";
input a: number;
input b: number;
output o: number;
output q: bool;
transition {
  o(a / b); o(a % b); o(a + b); o(a - b); o(a * b); o(-a); o(abs(a)); o(min(a, b)); o(max(a, b));
  q(a < b); q(a <= b); q(a > b); q(a >= b); q(a == b); q(a != b);
}
"""


@cache
def temporal_program() -> Program:
    return compile_source(TEMPORAL, "temporal.sks")


@cache
def arith_program() -> Program:
    return compile_source(ARITH, "arith.sks")


def run_temporal(xs: list[float], ps: list[bool], k1: int, k2: int = 0) -> dict[str, list]:
    program = temporal_program()
    result = run_trace(
        program,
        {"x": np.array(xs, dtype=np.float64), "p": np.array(ps, dtype=bool)},
        len(xs),
        {"k1": 100.0 * k1, "k2": 100.0 * k2},
    )
    return {name: outputs(name, result.outputs) for name in program.outputs}


signals = st.integers(min_value=1, max_value=25).flatmap(
    lambda n: st.tuples(
        st.lists(any_float, min_size=n, max_size=n), st.lists(st.booleans(), min_size=n, max_size=n)
    )
)


@given(signals)
@settings(max_examples=60, deadline=None)
def test_average_with_window_0_is_the_identity(signal: tuple[list[float], list[bool]]) -> None:
    xs, ps = signal
    assert same_floats(run_temporal(xs, ps, 0)["avg"], xs)


@given(signals, st.integers(0, 10))
@example(([0.0, 0.0, 0.0, 1.5, 3.5, 1.0, 1.0, -7.0, 6.1145617968650714e-170], [False] * 9), 7)
@settings(max_examples=60, deadline=None)
def test_average_is_the_mean_of_the_last_k_plus_1_ticks(
    signal: tuple[list[float], list[bool]], k: int
) -> None:
    xs, ps = signal
    xs = [x if math.isfinite(x) else 1.0 for x in xs]
    xs = [max(-1e300, min(1e300, x)) for x in xs]
    got = run_temporal(xs, ps, k)["avg"]
    want = [_sum_in_order(xs[max(0, t - k) : t + 1]) / (t + 1 - max(0, t - k))
            for t in range(len(xs))]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-300)


def _sum_in_order(window: list[float]) -> float:
    """The window's sum oldest first, as the language defines ``average``: np.mean sums
    pairwise and Python 3.12's sum() compensates, so under cancellation either can differ
    from the definition by more than any tolerance (Hypothesis found [0, 0, 1.5, 3.5, 1, 1,
    -7, 6.1e-170]: 6.1e-170 in order, 0.0 pairwise)."""
    total = -0.0
    for x in window:
        total += x
    return total


@given(signals, st.integers(0, 10))
@settings(max_examples=60, deadline=None)
def test_delay_by_k_shifts_and_holds_the_first_value(
    signal: tuple[list[float], list[bool]], k: int
) -> None:
    xs, ps = signal
    got = run_temporal(xs, ps, k)["del"]
    assert same_floats(got, [xs[t - k] if t >= k else xs[0] for t in range(len(xs))])


@given(signals, st.integers(0, 10), st.integers(0, 10))
@settings(max_examples=80, deadline=None)
def test_debounce_is_monotone_in_its_window(
    signal: tuple[list[float], list[bool]], ka: int, kb: int
) -> None:
    xs, ps = signal
    short, long = min(ka, kb), max(ka, kb)
    out = run_temporal(xs, ps, short, long)
    true_short = {t for t, v in enumerate(out["deb"]) if v}
    true_long = {t for t, v in enumerate(out["deb2"]) if v}
    assert true_long <= true_short
    # and the definition: true iff p on every tick t-k .. t (false while t < k)
    want = [t >= short and all(ps[t - short : t + 1]) for t in range(len(ps))]
    assert out["deb"] == want


@given(signals, st.integers(0, 10))
@settings(max_examples=60, deadline=None)
def test_debounce_of_a_number_is_the_window_minimum(
    signal: tuple[list[float], list[bool]], k: int
) -> None:
    xs, ps = signal
    got = run_temporal(xs, ps, k)["debn"]
    want = [
        math.nan
        if t < k or any(math.isnan(v) for v in xs[t - k : t + 1])
        else min(xs[t - k : t + 1])
        for t in range(len(xs))
    ]
    assert np.array_equal(np.array(got), np.array(want), equal_nan=True)


@given(st.lists(st.tuples(any_float, any_float), min_size=1, max_size=20))
@settings(max_examples=100, deadline=None)
def test_arithmetic_and_comparisons_match_numpy_float64(pairs: list[tuple[float, float]]) -> None:
    program = arith_program()
    a = np.array([p[0] for p in pairs], dtype=np.float64)
    b = np.array([p[1] for p in pairs], dtype=np.float64)
    result = run_trace(program, {"a": a, "b": b}, len(pairs))
    numbers = np.array(outputs("o", result.outputs), dtype=np.float64).reshape(-1, 9)
    bools = np.asarray(outputs("q", result.outputs), dtype=np.bool_).reshape(-1, 6)
    with np.errstate(all="ignore"):
        want_numbers = [
            np.divide(a, b),
            np.fmod(a, b),
            np.add(a, b),
            np.subtract(a, b),
            np.multiply(a, b),
            np.negative(a),
            np.abs(a),
        ]
        want_bools = [a < b, a <= b, a > b, a >= b, a == b, a != b]
    for column, want in enumerate(want_numbers):
        assert same_floats(numbers[:, column], want), column
    # min and max propagate NaN like np.minimum/np.maximum (ties of 0 and -0 aside)
    for column, ref in ((7, np.minimum), (8, np.maximum)):
        got = numbers[:, column]
        want = ref(a, b)
        assert np.array_equal(np.isnan(got), np.isnan(want))
        assert np.array_equal(got[~np.isnan(got)], want[~np.isnan(want)])
    for column, want in enumerate(want_bools):
        assert np.array_equal(bools[:, column], want), column


@given(any_float, any_float)
def test_fdiv_and_fmod_are_numpy_divide_and_fmod(a: float, b: float) -> None:
    with np.errstate(all="ignore"):
        assert same_floats([fdiv(a, b)], [np.divide(a, b)])
        assert same_floats([fmod(a, b)], [np.fmod(a, b)])


def test_comparisons_with_nan_are_false_except_not_equal() -> None:
    program = arith_program()
    nan = np.array([math.nan, math.nan, 1.0])
    other = np.array([1.0, math.nan, math.nan])
    result = run_trace(program, {"a": nan, "b": other}, 3)
    bools = outputs("q", result.outputs)
    assert bools == [False, False, False, False, False, True] * 3


# stepping ----------------------------------------------------------------------


@cache
def neck() -> Program:
    return load("neck")


@st.composite
def neck_runs(draw: st.DrawFn) -> tuple[dict[str, np.ndarray], dict[str, Value], int]:
    program = neck()
    n = draw(st.integers(1, 40))
    angles = draw(
        st.lists(st.one_of(st.floats(-80, 80), st.just(math.nan)), min_size=n, max_size=n)
    )
    taps = {
        name: np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
        for name in ("goBackTapped", "nextTapped")
    }
    holes = {h.name: draw(st.sampled_from(h.grid)) for h in program.holes}
    return {"headTiltAngle": np.array(angles, dtype=np.float64), **taps}, holes, n


@given(neck_runs())
@settings(max_examples=40, deadline=None)
def test_stepping_one_tick_at_a_time_equals_run_trace(
    run: tuple[dict[str, np.ndarray], dict[str, Value], int],
) -> None:
    inputs, holes, n = run
    program = neck()
    whole = run_trace(program, inputs, n, holes)
    interp = Interpreter(program, holes)
    assert interp.reset() == whole.init_outputs
    states: list[str] = []
    outs: list[tuple[int, str, Value]] = []
    for t, row in enumerate(tick_inputs(program, inputs, n)):
        r = interp.step(row)
        assert r.t == t == interp.tick
        assert r.state == interp.state
        states.append(r.state)
        outs.extend((t, name, v) for name, v in r.outputs)
    assert states == whole.states
    assert outs == whole.outputs


def test_reset_starts_a_fresh_run_with_empty_histories() -> None:
    program = compile_source(
        'states "a", "b";\ninput p: bool;\nvar n = 0;\noutput o: number;\n'
        'transition { n = n + 1; o(n); if (debounce(p, 100)) { return "b"; } }\n'
    )
    interp = Interpreter(program)
    interp.reset()
    assert interp.tick == -1 and interp.state == "a"
    assert interp.step({"p": True}).state == "a"  # t < k
    assert interp.step({"p": True}).state == "b"
    interp.reset()
    first = interp.step({"p": True})
    assert (first.t, first.state, first.outputs, first.vars) == (0, "a", (("o", 1.0),), {"n": 1.0})


def test_tick_results_carry_vars_lets_and_explained_branches() -> None:
    program = compile_source(
        'states "a";\ninput x: number;\nvar v = 1;\nlet big = x > v;\n'
        "transition { if (big) { v = x; } else { v = v; } }\n"
    )
    interp = Interpreter(program, explain=True)
    interp.reset()
    r = interp.step({"x": 5.0})
    assert r.vars == {"v": 5.0}
    assert r.lets == {"big": True}
    assert [taken for _, taken in r.branches] == [0]
    r = interp.step({"x": 2.0})
    assert r.lets == {"big": False} and [taken for _, taken in r.branches] == [1]
    quiet = Interpreter(program)
    quiet.reset()
    assert quiet.step({"x": 5.0}).branches == ()


def test_holes_are_bound_checked_and_default_to_their_initial_values() -> None:
    program = neck()
    assert Interpreter(program).holes == {
        "minTiltAngle": 40.0,
        "tiltWindow": 2000.0,
        "useAvgOp": False,
    }
    with pytest.raises(
        UsageError, match=r"^unknown hole 'nope' \(holes: minTiltAngle, tiltWindow, useAvgOp\)$"
    ):
        Interpreter(program, {"nope": 1.0})
    with pytest.raises(UsageError, match=r"outside its range \[5, 45\]"):
        Interpreter(program, {"minTiltAngle": 50.0})
    with pytest.raises(UsageError, match="takes true or false"):
        Interpreter(program, {"useAvgOp": 1.0})


def test_run_trace_rejects_missing_or_misshapen_inputs() -> None:
    program = neck()
    ok = {
        "headTiltAngle": np.zeros(3),
        "goBackTapped": np.zeros(3, bool),
        "nextTapped": np.zeros(3, bool),
    }
    with pytest.raises(UsageError, match="^no values for input 'goBackTapped'$"):
        run_trace(program, {"headTiltAngle": np.zeros(3)}, 3)
    with pytest.raises(UsageError, match=r"^input 'nextTapped' has shape \(2,\), expected \(3,\)$"):
        run_trace(program, {**ok, "nextTapped": np.zeros(2, bool)}, 3)
    assert len(run_trace(program, ok, 3).states) == 3


def test_a_runtime_error_names_the_file_position_and_tick() -> None:
    program = compile_source(
        'states "a";\nconst L = [1, 2];\nvar i = 0;\noutput o: number;\n'
        "transition { o(L[i]); i = i + 1; }\n",
        "idx.sks",
    )
    interp = Interpreter(program)
    interp.reset()
    interp.step({})
    interp.step({})
    with pytest.raises(SketchRuntimeError) as info:
        interp.step({})
    assert (
        str(info.value)
        == "idx.sks:5:17: error: at tick 2: list index 2 is not a whole number in 0..1"
    )


@pytest.mark.parametrize(
    ("duration", "tick", "k"),
    [
        (0, 100, 0),
        (49, 100, 0),
        (50, 100, 1),
        (149, 100, 1),
        (150, 100, 2),
        (100, 50, 2),
        (-300, 100, 0),
    ],
)
def test_window_ticks_rounds_half_up(duration: float, tick: float, k: int) -> None:
    assert window_ticks(duration, tick) == k


def test_a_non_finite_duration_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="is nan ms, not a finite number"):
        window_ticks(math.nan, 100)
    with pytest.raises(UsageError, match="is inf ms, not a finite number"):
        window_ticks(math.inf, 100)
    with pytest.raises(UsageError, match="too long"):
        window_ticks(1e300, 100)


def test_one_window_rounding_for_operators_and_corrections_a_negative_refused_when_asked() -> None:
    from sortsketch.repair import corrections

    assert window_ticks(-100, 100) == 0  # a temporal operator's negative duration: no window
    with pytest.raises(UsageError, match="the correction window must be >= 0 ms, got -100"):
        window_ticks(-100, 100, "the correction window", clamp=False)
    with pytest.raises(UsageError, match="the tick must be a positive number of ms"):
        window_ticks(100, 0)
    assert corrections.window_ticks(250, 100) == window_ticks(250, 100) == 3
    assert corrections.FeedbackKind is program_module.FeedbackKind
