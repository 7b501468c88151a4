"""Tests of sortsketch.language.limits and of reading sketch files (hostile input, issue #11).

The positioned messages of most limits are in the corpus (``tests/corpus/hostile.json``);
this file has the cases that need a file system, a generated source too large
for the corpus, or a look at what the pipeline does (memory, work) rather than
what it says.
"""

from __future__ import annotations

import os
import threading
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sortsketch.engine import interpreter
from sortsketch.engine.interpreter import run_trace
from sortsketch.errors import SketchRuntimeError, SortsketchError
from sortsketch.language import ast, compile_source, load, read_sketch_file
from sortsketch.language.limits import (
    MAX_DEPTH,
    MAX_ERRORS,
    MAX_EXPANDED_NODES,
    MAX_GRID_POINTS,
    MAX_LINE_CHARS,
    MAX_LIST_ITEMS,
    MAX_SOURCE_BYTES,
    MAX_STATEMENTS,
)

PRELUDE = 'states "a", "b";\ninput x: number;\noutput o: number;\n'


def _in_thread(fn: Callable[[], object], timeout: float = 60.0) -> object:
    """Run ``fn`` in a thread; fail (rather than hang the suite) if it blocks."""
    result: list[object] = []

    def target() -> None:
        try:
            result.append(fn())
        except BaseException as e:  # handed back to the test
            result.append(e)

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), "blocked"
    return result[0]


def test_a_file_larger_than_the_limit_is_one_error(tmp_path: Path) -> None:
    path = tmp_path / "big.sks"
    path.write_bytes(b"// " + b"x" * 100 + b"\n" + b" " * MAX_SOURCE_BYTES)
    with pytest.raises(SortsketchError) as info:
        load(str(path))
    assert str(info.value) == f"{path}: error: the sketch is larger than {MAX_SOURCE_BYTES} bytes"


def test_a_file_at_the_limit_is_read(tmp_path: Path) -> None:
    path = tmp_path / "edge.sks"
    body = PRELUDE + "transition { }\n"
    pad = MAX_SOURCE_BYTES - len(body)
    path.write_text(body + (" " * 99 + "\n") * (pad // 100) + " " * (pad % 100), encoding="utf-8")
    assert path.stat().st_size == MAX_SOURCE_BYTES
    assert load(str(path)).states == ("a", "b")


def test_dev_zero_is_refused_without_reading_it() -> None:
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero here")
    error = _in_thread(lambda: load("/dev/zero"))
    assert isinstance(error, SortsketchError)
    assert str(error) == "/dev/zero: cannot read sketch: not a regular file"


def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.sks"
    os.mkfifo(fifo)  # nobody writes: opening it for reading would block
    error = _in_thread(lambda: read_sketch_file(fifo))
    assert isinstance(error, SortsketchError)
    assert str(error) == f"{fifo}: cannot read sketch: not a regular file"


def test_a_directory_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "dir.sks"
    folder.mkdir()
    with pytest.raises(SortsketchError) as info:
        load(str(folder))
    assert str(info.value) == f"{folder}: cannot read sketch: a directory"


def test_bytes_that_are_not_utf8_are_located_at_their_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "latin1.sks"
    path.write_bytes(b'states "a";\n// caf\xc3\xa9 ok\nlet s = "d\xe9j\xe0";\ntransition { }\n')
    with pytest.raises(SortsketchError) as info:
        load(str(path))
    assert str(info.value) == (
        f"{path}:3:11: error: the sketch is not UTF-8 text (byte 0xe9)\n"
        'let s = "d\ufffdj\ufffd";\n'
        "          ^"
    )


def test_a_long_source_string_is_refused_before_parsing() -> None:
    source = PRELUDE + "transition { }\n" + "\n" * MAX_SOURCE_BYTES
    with pytest.raises(SortsketchError) as info:
        compile_source(source, "s.sks")
    assert str(info.value) == f"s.sks: error: the sketch is larger than {MAX_SOURCE_BYTES} bytes"


def test_a_ten_megabyte_line_gets_a_one_line_error_without_the_line() -> None:
    source = PRELUDE + "let y = " + "x + " * 2_500_000 + "x;\n"
    with pytest.raises(SortsketchError) as info:
        compile_source(source, "s.sks")
    assert "\n" not in str(info.value)
    assert str(info.value) == f"s.sks: error: the sketch is larger than {MAX_SOURCE_BYTES} bytes"


def test_a_line_is_measured_in_characters_not_bytes() -> None:
    # an accented string of MAX_LINE_CHARS characters takes twice as many bytes
    line = 'const s = "' + "é" * (MAX_LINE_CHARS - 13) + '";'
    assert len(line) == MAX_LINE_CHARS
    program = compile_source(line + "\n" + PRELUDE + "transition { }\n", "s.sks")
    assert len(program.consts["s"]) == MAX_LINE_CHARS - 13


def test_a_list_of_more_items_than_the_limit_is_located_at_its_bracket() -> None:
    rows = ",".join(["1"] * 1000)
    items = ",\n".join([rows] * (MAX_LIST_ITEMS // 1000)) + ",\n1"
    source = f"const l = [\n{items}];\n" + PRELUDE + "transition { }\n"
    with pytest.raises(SortsketchError) as info:
        compile_source(source, "s.sks")
    assert str(info.value) == (
        f"s.sks:1:11: error: list too long (more than {MAX_LIST_ITEMS} items)\nconst l = [\n          ^"
    )


def test_too_many_statements_is_one_error_at_the_block() -> None:
    body = "o(1); " * 1000
    lines = "\n".join([body] * (MAX_STATEMENTS // 1000)) + "\no(2);"
    source = PRELUDE + "transition {\n" + lines + "\n}\n"
    with pytest.raises(SortsketchError) as info:
        compile_source(source, "s.sks")
    assert str(info.value) == (
        f"s.sks:4:1: error: too many statements (more than {MAX_STATEMENTS})\ntransition {{\n^"
    )


def test_checking_a_huge_grid_allocates_only_the_holes_own_grids() -> None:
    # about 2e12 grid points: the checker must hold 2e6 values, not the product
    source = (
        PRELUDE
        + "hole a ~ uniform(1, 1000000, step=1);\n"
        + "hole b ~ uniform(0, 999997, step=1);\n"
        + "hole c ~ bernoulli(0.5);\n"
        + "transition { if (c && x > a + b) { return \"b\"; } }\n"
    )
    tracemalloc.start()
    try:
        program = compile_source(source, "grid.sks")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert program.grid_size == 10**6 * 999_998 * 2 > MAX_GRID_POINTS
    assert peak < 400 * 2**20  # two tuples of 10^6 floats and their priors, with room


def test_lets_that_name_lets_twice_over_compile_once_each(monkeypatch: pytest.MonkeyPatch) -> None:
    steps = 16  # 2^16 copies of a0 if each use were compiled on its own
    lets = "let a0 = x;\n" + "".join(f"let a{i} = a{i - 1} + a{i - 1};\n" for i in range(1, steps))
    source = PRELUDE + lets + f'transition {{ if (a{steps - 1} > 0) {{ return "b"; }} }}\n'
    program = compile_source(source, "double.sks")
    calls = 0
    compile_expr = interpreter._Compiler.expr

    def counted(self: interpreter._Compiler, e: ast.Expr) -> interpreter.Fn:
        nonlocal calls
        calls += 1
        return compile_expr(self, e)

    monkeypatch.setattr(interpreter._Compiler, "expr", counted)
    result = run_trace(program, {"x": np.array([-1.0, 1.0])}, 2)
    assert result.states == ["a", "b"]
    assert calls < 10 * steps


def test_lets_that_double_past_the_expanded_size_are_refused() -> None:
    steps = 22
    lets = "let a0 = x;\n" + "".join(f"let a{i} = a{i - 1} + a{i - 1};\n" for i in range(1, steps))
    with pytest.raises(SortsketchError) as info:
        compile_source(PRELUDE + lets + "transition { }\n", "double.sks")
    assert f"more than {MAX_EXPANDED_NODES} expression nodes" in str(info.value)


def test_a_duration_too_many_hole_values_to_check_fails_at_run_time_with_its_position() -> None:
    # 201 x 201 combinations are more than the checker evaluates: the interpreter
    # reports the bad binding, located at the duration
    source = (
        PRELUDE
        + "hole a ~ uniform(0, 200, step=1) = 1;\n"
        + "hole b ~ uniform(0, 200, step=1) = 1;\n"
        + "let late = delay(x, 1000 / (a * b));\n"
        + 'transition { if (late > 2) { return "b"; } }\n'
    )
    program = compile_source(source, "d.sks")
    inputs = {"x": np.ones(3)}
    assert run_trace(program, inputs, 3).states == ["a", "a", "a"]
    with pytest.raises(SketchRuntimeError) as info:
        run_trace(program, inputs, 3, {"a": 0.0})
    assert str(info.value) == (
        "d.sks:6:26: error: the duration of 'delay' is inf ms, not a finite number"
    )


def test_the_deepest_accepted_expression_compiles_and_runs_in_a_thread() -> None:
    # the depth limit leaves room for the checker and both engines' recursion
    # in a fresh thread, whose frames count against the same recursion limit
    source = PRELUDE + "let y = " + "-" * (MAX_DEPTH - 3) + "x;\n"
    source += 'transition { if (y > 0) { return "b"; } }\n'

    def run() -> list[str]:
        return run_trace(compile_source(source, "deep.sks"), {"x": np.array([1.0, -1.0])}, 2).states

    assert _in_thread(run) == ["a", "b"]


def test_a_sketch_with_many_errors_reports_the_first_fifty_and_a_note() -> None:
    source = 'states "a";\noutput o: number;\ntransition {\n' + "o(y);\n" * (MAX_ERRORS + 10) + "}\n"
    with pytest.raises(SortsketchError) as info:
        compile_source(source, "e.sks")
    lines = str(info.value).splitlines()
    assert len(lines) == 3 * (MAX_ERRORS + 1)
    assert lines[0] == "e.sks:4:3: error: unknown name 'y'"
    assert lines[-3:] == [
        f"e.sks:{4 + MAX_ERRORS}:3: error: 10 more errors from here on are not shown",
        "o(y);",
        "  ^",
    ]
