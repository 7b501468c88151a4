"""Hole distributions: grids and priors from ``make_grid``, initial values, admissible values.

Each invalid distribution's whole error message, as the checker reports it, is
in ``tests/corpus/distributions.json``; here the grid builder directly, with
hypothesis properties of the step and bins grids, and the holes' value checks
that ``--set`` relies on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from sortsketch.errors import UsageError
from sortsketch.language import compile_source
from sortsketch.language.distributions import DistError, default_init, make_grid

bounds = st.floats(-1e6, 1e6, allow_nan=False)


@given(bounds, st.floats(0, 1e4), st.floats(1e-3, 1e4))
def test_a_step_grid_runs_from_lo_to_at_most_hi_in_steps(
    lo: float, span: float, step: float
) -> None:
    hi = lo + span
    assume(span / step < 5000)
    grid = make_grid("uniform", [lo, hi], {"step": step}, [None, None])
    values = np.array(grid.values)
    assert values[0] == lo
    assert np.all(values <= hi) and np.all(values >= lo)
    np.testing.assert_allclose(np.diff(values), step, rtol=1e-6, atol=1e-6 * abs(lo))
    # HI is reached when it is on the grid up to 1e-9 relative tolerance, else within a step
    assert hi - values[-1] < step * (1 + 1e-9)
    np.testing.assert_allclose(grid.prior, 1 / len(values))
    assert math.isclose(float(grid.prior.sum()), 1.0)
    assert (grid.low, grid.high) == (lo, hi)


@given(bounds, st.floats(0, 1e4), st.integers(1, 500))
def test_a_bins_grid_has_n_values_from_lo_to_hi(lo: float, span: float, bins: int) -> None:
    hi = lo + span
    grid = make_grid("uniform", [lo, hi], {"bins": float(bins)}, [None, None])
    assert len(grid.values) == bins
    assert grid.values[0] == lo
    if bins > 1:
        assert grid.values[-1] == hi


@pytest.mark.parametrize(
    ("lo", "hi", "step", "n"),
    [
        (0, 1, 0.1, 11),
        (0, 0.3, 0.1, 4),
        (0, 0.7, 0.1, 8),
        (5, 45, 2.5, 17),
        (0, 1, 0.3, 4),
        (2, 2, 1, 1),
    ],
)
def test_step_grids_include_hi_within_tolerance(lo: float, hi: float, step: float, n: int) -> None:
    grid = make_grid("uniform", [float(lo), float(hi)], {"step": float(step)}, [None, None])
    assert len(grid.values) == n
    assert max(float(v) for v in grid.values) <= hi


@given(st.floats(-25, 25), st.floats(0.5, 50))
def test_normal_weights_follow_the_gaussian_and_start_at_the_mode(mu: float, sigma: float) -> None:
    grid = make_grid("normal", [mu, sigma, -20.0, 20.0], {"step": 1.0}, [None] * 4)
    values = np.array(grid.values)
    weights = np.exp(-(((values - mu) / sigma) ** 2) / 2)
    np.testing.assert_allclose(grid.prior, weights / weights.sum(), rtol=1e-12)
    assert default_init(grid) == values[int(np.argmax(weights))]


def test_normal_with_no_weight_on_its_grid_is_an_error() -> None:
    with pytest.raises(DistError, match="^the distribution gives no value a positive weight$"):
        make_grid("normal", [1e6, 1.0, 0.0, 1.0], {"step": 1.0}, [None] * 4)


@given(st.floats(0, 1))
def test_bernoulli_is_false_then_true(p: float) -> None:
    grid = make_grid("bernoulli", [p], {}, [None])
    assert grid.values == (False, True)
    np.testing.assert_allclose(grid.prior, [1 - p, p])
    assert default_init(grid) is (p > 0.5)


def test_categorical_keeps_order_types_and_normalizes_weights() -> None:
    grid = make_grid("categorical", ["b", "a", "c"], {}, [None, None, None])
    assert grid.values == ("b", "a", "c") and (grid.low, grid.high) == (None, None)
    np.testing.assert_allclose(grid.prior, [1 / 3] * 3)
    weighted = make_grid("categorical", [10.0, 20.0], {}, [2.0, 6.0])
    np.testing.assert_allclose(weighted.prior, [0.25, 0.75])
    assert default_init(weighted) == 20.0
    flags = make_grid("categorical", [True, False], {}, [None, None])
    assert flags.values == (True, False) and default_init(flags) is True


def test_dist_errors_name_the_argument_they_are_about() -> None:
    with pytest.raises(DistError) as info:
        make_grid("bernoulli", [2.0], {}, [None])
    assert info.value.index == 0
    with pytest.raises(DistError) as info:
        make_grid("categorical", ["a", "b", "a"], {}, [None] * 3)
    assert info.value.index == 2
    with pytest.raises(DistError) as info:
        make_grid("uniform", [0.0, 1.0], {}, [None, None])
    assert info.value.index is None


def test_a_grid_larger_than_the_limit_is_refused() -> None:
    with pytest.raises(DistError, match="more than 1000000"):
        make_grid("uniform", [0.0, 1.0], {"bins": 2e6}, [None, None])


# hole values (what --set and repair bind) ----------------------------------------

HOLES = """
states "a";
hole n ~ uniform(0, 0.3, step=0.1) = 0.15;
hole b ~ bernoulli(0.9);
hole c ~ categorical("slow", "fast");
hole k ~ categorical(1, 2);
transition {}
"""


def test_every_grid_value_is_an_admissible_value() -> None:
    program = compile_source(HOLES)
    for hole in program.holes:
        for value in hole.grid:
            assert hole.check_value(value) == value


def test_initial_values_and_defaults() -> None:
    program = compile_source(HOLES)
    assert program.initial_holes() == {"n": 0.15, "b": True, "c": "slow", "k": 1.0}
    assert program.hole("n").grid == (0.0, 0.1, 0.2, 0.3)


def test_parse_value_reads_command_line_text() -> None:
    program = compile_source(HOLES)
    assert program.hole("n").parse_value("0.25") == 0.25
    assert program.hole("b").parse_value("false") is False
    assert program.hole("c").parse_value('"fast"') == "fast"
    assert program.hole("c").parse_value("fast") == "fast"
    assert program.hole("k").parse_value("2") == 2.0


@pytest.mark.parametrize(
    ("hole", "text", "message"),
    [
        ("n", "0.31", "value 0.31 for hole 'n' is outside its range [0, 0.3]"),
        ("n", "-1", "value -1 for hole 'n' is outside its range [0, 0.3]"),
        ("n", "nan", "value nan for hole 'n' is outside its range [0, 0.3]"),
        ("n", "x", "hole 'n' takes a number, not 'x'"),
        ("b", "1", "hole 'b' takes true or false, not '1'"),
        ("c", "medium", 'hole \'c\' takes one of "slow", "fast", not "medium"'),
        ("k", "3", "hole 'k' takes one of 1, 2, not 3"),
    ],
)
def test_parse_value_rejects_inadmissible_text(hole: str, text: str, message: str) -> None:
    program = compile_source(HOLES)
    with pytest.raises(UsageError) as info:
        program.hole(hole).parse_value(text)
    assert str(info.value) == message


def test_bind_overrides_in_declaration_order_and_rejects_unknown_holes() -> None:
    program = compile_source(HOLES)
    assert list(program.bind({"k": 2.0, "n": 0.0})) == ["n", "b", "c", "k"]
    with pytest.raises(UsageError, match=r"^unknown hole 'm' \(holes: n, b, c, k\)$"):
        program.bind({"m": 1.0})


@given(
    st.floats(-1.7e308, -1e307),
    st.floats(1e307, 1.7e308),
    st.floats(1e-300, 1e300, allow_subnormal=False),
)
def test_a_range_too_wide_for_its_step_is_an_error_not_an_overflow(
    lo: float, hi: float, step: float
) -> None:
    # hi - lo overflows to inf, or the count is astronomical: never an OverflowError
    with pytest.raises(DistError, match="too wide|more than"):
        make_grid("uniform", [lo, hi], {"step": step}, [None, None])


def test_categorical_duplicates_are_found_by_value_with_zero_equal_to_minus_zero() -> None:
    with pytest.raises(DistError) as info:
        make_grid("categorical", [0.0, 1.0, -0.0], {}, [None] * 3)
    assert str(info.value) == "categorical: value -0 is listed twice" and info.value.index == 2
    values = [float(i) for i in range(100_000)]  # one set lookup each, not a scan
    grid = make_grid("categorical", values, {}, [None] * len(values))
    assert len(grid.values) == 100_000
