"""engine/fsm.py: the masked FSM stepping many lanes at once, against hand-computed traces.

Each lane is one grid point's distinct behaviour; the FSM reads its guards
(state-independent sub-expressions) from ``leaves``, one row per lane, and
keeps ``curState``, vars and dynamic lets per lane. The vectorized engine's
tests check the FSM through the engine; these check it directly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sortsketch.engine.fsm import MaskedFsm, state_dtype
from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.interpreter import run_trace
from sortsketch.engine.signals import BadIndexError, Codes, StaticSignals, all_exprs
from sortsketch.errors import SketchRuntimeError
from sortsketch.language import Program, ast, compile_source

COUNTER = """
states "idle", "busy", "done";
input go: event;
const limits = [2, 5];
var n = 0;
transition {
  if (curState == "idle" && go) { n = n + 1; return "busy"; }
  if (curState == "busy" && go) { if (n >= limits[0]) { return "done"; } return "idle"; }
}
"""


def masked_fsm(program: Program, leaf: str, rows: np.ndarray) -> MaskedFsm:
    """The FSM with every occurrence of the input ``leaf`` as a guard, one row per lane."""
    grid = HoleGrid.of(program)
    codes = Codes(program, grid)
    n_ticks = rows.shape[1]
    inputs = {name: np.zeros(n_ticks) for name in program.inputs}
    static = StaticSignals(program, grid, codes, inputs, n_ticks)
    keys = [ast.node_key(e) for e in all_exprs(program)
            if isinstance(e, ast.Name) and e.id == leaf]
    assert keys, f"{leaf} is read nowhere"
    return MaskedFsm(program, codes, static, {k: rows for k in keys}, {}, len(rows))


def names(program: Program, codes: np.ndarray) -> list[list[str]]:
    return [[program.states[int(c)] for c in row] for row in codes]


# lane | go per tick  | state after each tick (n: the var)
# 0    | 1 0 1 1 1 0  | busy(n=1) busy idle busy(n=2) done done
# 1    | 0 0 0 0 0 0  | idle throughout: no return keeps the state
# 2    | 1 1 1 1 1 1  | busy(n=1) idle busy(n=2) done done done
GO = np.array([[1, 0, 1, 1, 1, 0], [0] * 6, [1] * 6], dtype=bool)
EXPECTED = [
    ["busy", "busy", "idle", "busy", "done", "done"],
    ["idle"] * 6,
    ["busy", "idle", "busy", "done", "done", "done"],
]


def test_each_lane_follows_its_own_guards_and_vars() -> None:
    program = compile_source(COUNTER)
    fsm = masked_fsm(program, "go", GO)
    out = fsm.run(6)
    assert out.shape == (3, 6) and out.dtype == np.int8
    assert names(program, out) == EXPECTED
    assert fsm.vars["n"].tolist() == [2.0, 0.0, 2.0]  # only the lanes that assigned changed


def test_the_lanes_agree_with_the_interpreter_on_each_lanes_input() -> None:
    program = compile_source(COUNTER)
    out = masked_fsm(program, "go", GO).run(6)
    for row, states in zip(GO, names(program, out), strict=True):
        assert run_trace(program, {"go": row}, 6, {}).states == states


def test_return_ends_the_tick_for_its_lanes_only() -> None:
    """Lane 0 returns at once; lane 1 runs on past the if and counts."""
    program = compile_source("""
        states "a", "b";
        input stop: event;
        var ran = 0;
        transition { if (stop) { return "b"; } ran = ran + 1; }
    """)
    fsm = masked_fsm(program, "stop", np.array([[1, 1, 1], [0, 0, 0]], dtype=bool))
    assert names(program, fsm.run(3)) == [["b", "b", "b"], ["a", "a", "a"]]
    assert fsm.vars["ran"].tolist() == [0.0, 3.0]


def test_init_runs_for_every_lane_before_tick_0() -> None:
    program = compile_source("""
        states "a", "b";
        input go: event;
        var armed = false;
        init { armed = true; }
        transition { if (armed && go) { return "b"; } }
    """)
    fsm = masked_fsm(program, "go", np.array([[0, 1], [0, 0]], dtype=bool))
    assert names(program, fsm.run(2)) == [["a", "b"], ["a", "a"]]


def test_no_ticks_give_an_empty_trace_per_lane() -> None:
    program = compile_source(COUNTER)
    out = masked_fsm(program, "go", GO[:, :0]).run(0)
    assert out.shape == (3, 0)


def test_a_bad_list_index_names_the_first_lane_that_reads_it() -> None:
    """n reaches 2 at tick 1 on lane 1 only; limits has indices 0..1. The FSM says
    which lane; the engine then has the interpreter word the error (one wording)."""
    program = compile_source("""
        states "a", "b";
        input go: event;
        const limits = [1, 2];
        var n = 0;
        transition { if (go) { n = n + 1; } if (limits[n] > 5) { return "b"; } }
    """)
    rows = np.array([[0, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 1]], dtype=bool)
    with pytest.raises(BadIndexError) as caught:
        masked_fsm(program, "go", rows).run(4)
    assert caught.value.row == 1
    with pytest.raises(SketchRuntimeError, match="at tick 1: list index 2 is not a whole number"):
        run_trace(program, {"go": rows[1]}, 4, {})
    # the lane that never indexes out of range alone runs to the end
    assert names(program, masked_fsm(program, "go", rows[:1]).run(4)) == [["a"] * 4]


def source_with_states(n: int) -> str:
    states = ", ".join(f'"s{i}"' for i in range(n))
    return f'states {states};\ninput go: event;\ntransition {{ if (go) {{ return "s{n - 1}"; }} }}'


@pytest.mark.parametrize(("n_states", "dtype"), [(2, np.int8), (127, np.int8), (128, np.int16)])
def test_state_codes_use_the_smallest_integer_that_holds_them(
    n_states: int, dtype: Any
) -> None:
    program = compile_source(source_with_states(n_states))
    assert state_dtype(program) is dtype
    out = masked_fsm(program, "go", np.array([[0, 1]], dtype=bool)).run(2)
    assert out.dtype == dtype
    assert out.tolist() == [[0, n_states - 1]]
