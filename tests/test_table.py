"""Tests of CSV tick tables (sortsketch.traces.table)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.traces.table import (
    check_time_column,
    flag_column,
    number_column,
    read_table,
    state_column,
    write_table,
)

DATA = Path(__file__).parent / "data" / "traces"


def csv_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "t.csv"
    path.write_text(text)
    return path


def test_read_table_keeps_rows_and_their_lines() -> None:
    table = read_table(DATA / "neck.csv")
    assert table.columns == ["t", "faceAngle", "nextTapped", "userPresent", "state", "comment"]
    assert table.n_ticks == 4
    assert table.lines == [2, 3, 4, 5]
    assert table.cells("comment") == ["start", "", "tapped next", ""]


def test_columns_parse_by_kind() -> None:
    #  t   faceAngle nextTapped userPresent state
    #  0   -3.5      0          true        S1
    #  100 (empty)   0          1           S1
    #  200 -31.25    1          false       S2
    #  300 12        false      (empty)     S2
    table = read_table(DATA / "neck.csv")
    check_time_column(table, 100)
    face = number_column(table, "faceAngle")
    assert face.dtype == np.float64
    assert face[0] == -3.5 and math.isnan(face[1]) and face[2] == -31.25 and face[3] == 12
    assert flag_column(table, "nextTapped").tolist() == [False, False, True, False]
    assert flag_column(table, "userPresent").tolist() == [True, True, False, False]
    assert state_column(table) == ["S1", "S1", "S2", "S2"]


def test_time_column_off_the_tick_grid_names_the_line(tmp_path: Path) -> None:
    path = csv_file(tmp_path, "t,a\n0,1\n100,2\n250,3\n")
    table = read_table(path)
    with pytest.raises(TraceFormatError) as info:
        check_time_column(table, 100.0)
    assert str(info.value) == (
        f"{path}:4: error: column t: 250 ms, expected 200 ms (row 2 at 100 ms/tick)"
    )


@pytest.mark.parametrize(
    ("text", "column", "kind", "line", "message"),
    [
        ("a\n1\nyes\n", "a", "flag", 3, "column a: 'yes' is not 0, 1, true or false"),
        ("a\n2\n", "a", "flag", 2, "column a: '2' is not 0, 1, true or false"),
        ("a\n1.5\n1_000\n", "a", "number", 3, "column a: '1_000' is not a number"),
        ("a\nabc\n", "a", "number", 2, "column a: 'abc' is not a number"),
        ("state\nS1\n\n", "state", "state", 3, "empty line in a tick table"),
        ("state\nS1\n \n", "state", "state", 3, "column state: empty state"),
        ("t,a\nx,1\n", "t", "time", 2, "column t: 'x' is not a number"),
        ("a\n1\n", "b", "number", 1, "missing column 'b'"),
    ],
)
def test_malformed_cells_name_line_column_and_value(
    tmp_path: Path, text: str, column: str, kind: str, line: int, message: str
) -> None:
    path = csv_file(tmp_path, text)
    parse = {
        "flag": lambda t: flag_column(t, column),
        "number": lambda t: number_column(t, column),
        "state": lambda t: state_column(t, column),
        "time": lambda t: check_time_column(t, 100),
    }[kind]
    with pytest.raises(TraceFormatError) as info:
        parse(read_table(path))
    assert str(info.value) == f"{path}:{line}: error: {message}"


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("", 1, "empty file (no header row)"),
        ("a,b\n1,2\n3\n", 3, "expected 2 fields, found 1"),
        ("a,a\n", 1, "duplicate column 'a'"),
        ("a,,b\n", 1, "empty column name in the header"),
        ('a\n"unclosed\n', 2, "malformed CSV: unexpected end of data"),
    ],
)
def test_malformed_tables_are_rejected(tmp_path: Path, text: str, line: int, message: str) -> None:
    path = csv_file(tmp_path, text)
    with pytest.raises(TraceFormatError) as info:
        read_table(path)
    assert str(info.value) == f"{path}:{line}: error: {message}"


def test_header_only_table_has_no_ticks(tmp_path: Path) -> None:
    assert read_table(csv_file(tmp_path, "t,a\n")).n_ticks == 0


def test_missing_table_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError) as info:
        read_table(tmp_path / "none.csv")
    assert str(info.value) == f"{tmp_path / 'none.csv'}: no such file"


def test_write_table_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "out.csv"
    write_table(
        path,
        50,
        {
            "x": np.array([1.25, math.nan, -3.0]),
            "tap": np.array([True, False, True]),
            "state": ["S1", "S1", "S2"],
        },
    )
    assert path.read_text() == "t,x,tap,state\n0,1.25,1,S1\n50,,0,S1\n100,-3.0,1,S2\n"
    table = read_table(path)
    check_time_column(table, 50)
    np.testing.assert_array_equal(number_column(table, "x"), [1.25, math.nan, -3.0])
    assert flag_column(table, "tap").tolist() == [True, False, True]
    assert state_column(table) == ["S1", "S1", "S2"]


def test_write_table_rejects_ragged_columns(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="different lengths"):
        write_table(tmp_path / "o.csv", 100, {"a": [1, 2], "b": [1]})


def test_a_table_at_the_column_limit_loads_and_one_more_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "wide.csv"
    names = [f"c{k}" for k in range(1000)]
    path.write_text(",".join(names) + "\n" + ",".join("1" for _ in names) + "\n")
    table = read_table(path)
    assert table.columns == names and table.n_ticks == 1
    path.write_text(",".join([*names, "c1000"]) + "\n")
    with pytest.raises(TraceFormatError) as info:
        read_table(path)
    assert str(info.value) == f"{path}:1: error: 1001 columns; a tick table may have at most 1000"


def test_write_table_replaces_atomically(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("old\n")
    write_table(path, 100, {"x": [1.0]})
    assert path.read_text() == "t,x\n0,1.0\n"
    assert os.listdir(tmp_path) == ["t.csv"]
    (tmp_path / "d.csv").mkdir()
    with pytest.raises(SortsketchError, match="refusing to replace it"):
        write_table(tmp_path / "d.csv", 100, {"x": [1.0]})
