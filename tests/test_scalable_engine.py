"""The engine's support for repair past enumeration: ``VectorizedEngine.regrid`` and a
``SignalMemo`` shared by the engines of one search give exactly the traces of a fresh
engine on each block (checked on generated sketches and the bundled ones)."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_vectorized import input_traces, realistic_inputs, sketches

from sortsketch.engine import kernel
from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.signals import SignalMemo
from sortsketch.engine.vectorized import VectorizedEngine
from sortsketch.errors import SketchRuntimeError, UsageError
from sortsketch.language import Program, compile_source, load


def blocks_of(program: Program, rng: np.random.Generator, count: int) -> list[HoleGrid]:
    """Grids like a search's: one or two holes free, the others fixed at random values."""
    full = HoleGrid.of(program)
    out = []
    for _ in range(count):
        free = set(rng.choice(len(full.names), size=min(2, len(full.names)), replace=False)
                   [: int(rng.integers(1, 3))].tolist())
        values = tuple(
            vals if i in free else (vals[int(rng.integers(len(vals)))],)
            for i, vals in enumerate(full.values)
        )
        out.append(HoleGrid(full.names, values))
    return out


def assert_same_runs(program: Program, inputs: dict[str, np.ndarray], n_ticks: int,
                     grids: list[HoleGrid], fsm: Literal["numpy", "numba"]) -> None:
    """Engines regridded from one family, sharing a memo, run like fresh ones on ``grids``.

    ``fsm`` is named, not ``auto``: auto compiles a kernel per program once numba is
    imported, so the path checked and the time taken would depend on earlier tests.
    """
    family = VectorizedEngine(program, fsm=fsm)
    memo = SignalMemo()
    checked = 0
    for grid in grids:
        fresh = VectorizedEngine(program, grid=grid, fsm=fsm).run(inputs, n_ticks)
        shared = family.regrid(grid).run(inputs, n_ticks, memo)
        assert shared.grid == grid
        for point in range(grid.size):
            assert shared.states_of(point) == fresh.states_of(point)
        checked += 1
    assert checked == len(grids)


@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_regridded_engines_with_a_shared_memo_equal_fresh_engines_on_generated_sketches(
    data: st.DataObject,
) -> None:
    program = compile_source(data.draw(sketches()), "gen.sks")
    inputs, n_ticks = data.draw(input_traces(program))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    grids = blocks_of(program, rng, 6)
    try:
        for grid in grids:
            VectorizedEngine(program, grid=grid, fsm="numpy").run(inputs, n_ticks)
    except SketchRuntimeError:
        return  # a bad list index: the engines raise alike (test_vectorized checks it)
    assert_same_runs(program, inputs, n_ticks, grids, "numpy")


@pytest.mark.parametrize("fsm", ["numpy", "numba"])
@pytest.mark.parametrize("name", ["qa", "neck", "storytelling", "neck-reference"])
def test_regridded_engines_with_a_shared_memo_equal_fresh_engines_on_the_bundled_sketches(
    name: str, fsm: Literal["numpy", "numba"]
) -> None:
    program = load(name)
    rng = np.random.default_rng(4)
    known = {"faceYawAngle", "voiceLevel", "headTiltAngle", "sayFinished", "goBackTapped",
             "nextTapped"}
    if set(program.inputs) <= known:
        inputs = realistic_inputs(program, rng, 300)
    else:  # neck-reference: face and nose angles, ready/next/back/done taps
        inputs = {n: rng.normal(0, 20, 300) if k == "number" else rng.random(300) < 0.03
                  for n, k in program.inputs.items()}
    assert_same_runs(program, inputs, 300, blocks_of(program, rng, 8), fsm)


def test_a_memo_is_refused_by_an_engine_with_other_codes() -> None:
    program = load("neck")
    inputs = {"headTiltAngle": np.zeros(5), "goBackTapped": np.zeros(5, bool),
              "nextTapped": np.zeros(5, bool)}
    memo = SignalMemo()
    VectorizedEngine(program).run(inputs, 5, memo)
    with pytest.raises(ValueError, match="share one Codes"):
        VectorizedEngine(program).run(inputs, 5, memo)


def test_regrid_needs_the_same_holes_with_values_from_the_grid() -> None:
    engine = VectorizedEngine(load("neck"))
    grid = engine.grid
    with pytest.raises(UsageError, match="same holes"):
        engine.regrid(HoleGrid(grid.names[:2], grid.values[:2]))
    with pytest.raises(UsageError, match="same holes"):
        engine.regrid(HoleGrid(grid.names, ((7.0,), grid.values[1], grid.values[2])))


def test_a_memo_drops_its_oldest_entries_past_its_size() -> None:
    program = load("qa")
    rng = np.random.default_rng(1)
    inputs = realistic_inputs(program, rng, 200)
    memo = SignalMemo(max_bytes=20_000)
    family = VectorizedEngine(program)
    for grid in blocks_of(program, rng, 10):
        family.regrid(grid).run(inputs, 200, memo)
        assert memo.bytes <= 20_000


def test_the_kernel_is_used_for_small_grids_once_numba_is_loaded() -> None:
    if not kernel.available():
        pytest.skip("numba is not installed")
    import numba  # noqa: F401

    assert kernel.loaded()
    engine = VectorizedEngine(load("neck"))
    assert engine._use_kernel([], 10)
    assert not VectorizedEngine(load("neck"), fsm="numpy")._use_kernel([], 10)
