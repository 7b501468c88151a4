"""engine/kernel.py: the generated numba FSM, on hand-computed traces, and its size limits.

The kernel loops over distinct keys ``u`` and ticks ``t`` with scalar locals;
guard ``i`` is read as ``G_i[I_i[u], t]`` (a table of distinct rows and each
key's row), const lists are passed in, states land in ``out`` (U, T) and a bad
list index marks ``err[u] = t + 2`` (1 in ``init``), ending that key's run.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sortsketch.engine import kernel
from sortsketch.engine.fsm import state_dtype
from sortsketch.engine.grid import HoleGrid
from sortsketch.engine.signals import Codes, all_exprs
from sortsketch.language import Program, ast, compile_source

pytestmark = pytest.mark.skipif(not kernel.available(), reason="numba is not installed")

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
OUT_OF_RANGE = """
states "a", "b";
input go: event;
const limits = [1, 2];
var n = 0;
transition { if (go) { n = n + 1; } if (limits[n] > 5) { return "b"; } }
"""


def go_leaves(program: Program) -> list[tuple[ast.NodeKey, bool]]:
    """Every occurrence of the input ``go`` as a guard that varies in time."""
    return [(ast.node_key(e), True) for e in all_exprs(program)
            if isinstance(e, ast.Name) and e.id == "go"]


def run_kernel(source: str, table: np.ndarray, rows: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(out, err)`` of the kernel with ``go``'s distinct rows ``table``, key u reading
    row ``rows[u]``."""
    program = compile_source(source)
    codes = Codes(program, HoleGrid.of(program))
    leaves = go_leaves(program)
    run, lists = kernel.compile_kernel(program, codes.codes, leaves)
    ids = np.array(rows, dtype=np.int64)
    args: list[Any] = []
    for _ in leaves:
        args += [table, ids]
    args += [codes.array(program.consts[name]) for name in lists]
    out = np.zeros((len(rows), table.shape[1]), dtype=state_dtype(program))
    err = np.zeros(len(rows), dtype=np.int64)
    run(*args, out, err)
    return out, err


def test_keys_follow_their_rows_of_the_guard_table() -> None:
    # row | go per tick  | states (idle 0, busy 1, done 2), n the var
    # 0   | 1 0 1 1 1 0  | 1 1 0 1 2 2   busy(n=1) busy idle busy(n=2) done done
    # 1   | 0 0 0 0 0 0  | 0 0 0 0 0 0   no return keeps the state
    # 2   | 1 1 1 1 1 1  | 1 0 1 2 2 2
    table = np.array([[1, 0, 1, 1, 1, 0], [0] * 6, [1] * 6], dtype=bool)
    out, err = run_kernel(COUNTER, table, [0, 1, 2, 2, 0])
    assert out.tolist() == [
        [1, 1, 0, 1, 2, 2],
        [0, 0, 0, 0, 0, 0],
        [1, 0, 1, 2, 2, 2],
        [1, 0, 1, 2, 2, 2],
        [1, 1, 0, 1, 2, 2],
    ]
    assert err.tolist() == [0] * 5


def test_a_bad_list_index_marks_its_key_with_the_tick_and_stops_it() -> None:
    """Key 1 counts to n = 2 at tick 1 and reads limits[2]; key 0 never counts."""
    table = np.array([[0, 0, 0, 0], [1, 1, 0, 0]], dtype=bool)
    out, err = run_kernel(OUT_OF_RANGE, table, [0, 1])
    assert err.tolist() == [0, 1 + 2]
    assert out[0].tolist() == [0, 0, 0, 0]
    assert out[1, :2].tolist() == [0, 0]  # ticks after the error are left as they were


def test_nesting_counts_indentation_levels_and_bracket_depth() -> None:
    assert kernel.nesting("a = 1\n    b(c[d{e}])\n        f()\n") == (2, 3)
    assert kernel.nesting("x\n") == (0, 0)


def deep(levels: int) -> str:
    return ("states \"a\", \"b\";\ninput go: event;\ntransition {\n"
            + "if (go) {\n" * levels + 'return "b";\n' + "}\n" * levels + "}\n")


def long(statements: int) -> str:
    return ("states \"a\", \"b\";\ninput go: event;\ntransition {\n"
            + 'if (go) { return "b"; }\n' * statements + "}\n")


@pytest.mark.parametrize(("source", "message"), [
    (deep(100), r"would nest 1\d\d indentation levels and \d+ brackets \(Python accepts 99 and 199\)"),
    (long(300), r"would have \d+ lines \(at most 400\)"),
])
def test_a_kernel_too_large_is_refused_before_anything_is_written(
    source: str, message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SORTSKETCH_CACHE", str(tmp_path / "cache"))
    program = compile_source(source)
    codes = Codes(program, HoleGrid.of(program))
    with pytest.raises(kernel.KernelTooLargeError, match=message):
        kernel.compile_kernel(program, codes.codes, go_leaves(program))
    assert not (tmp_path / "cache").exists()


def test_the_kernel_source_is_cached_under_sortsketch_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SORTSKETCH_CACHE", str(tmp_path))
    assert kernel.cache_dir() == tmp_path / "kernels"
    monkeypatch.delenv("SORTSKETCH_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kernel.cache_dir() == tmp_path / "xdg" / "sortsketch" / "kernels"


def test_compiling_twice_gives_the_same_function() -> None:
    program = compile_source(COUNTER)
    codes = Codes(program, HoleGrid.of(program))
    first: Callable[..., None] = kernel.compile_kernel(program, codes.codes, go_leaves(program))[0]
    assert kernel.compile_kernel(program, codes.codes, go_leaves(program))[0] is first
