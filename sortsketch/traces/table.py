"""CSV tick tables: one row per tick, one column per signal.

Row ``t`` (counting from 0, after the header row) is tick ``t``. An optional
``t`` column holds the tick's time in ms and must equal ``t * tick_ms``; a
``state`` column holds the recorded state. Cells of event and bool columns are
``0``, ``1``, ``true`` or ``false`` (empty means false); cells of number
columns are decimal numbers (empty means NaN). Every malformed cell raises a
:class:`TraceFormatError` with the file, the line and the column.

This module reads the text; :mod:`sortsketch.traces.sampling` decides which
columns a sketch needs and of which kind.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sortsketch.atomic import write_text_atomic
from sortsketch.errors import TraceFormatError
from sortsketch.limits import MAX_COLUMNS, MAX_LINE_BYTES, MAX_TICKS, read_input_bytes

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.I)
_TRUE = frozenset({"1", "true"})
_FALSE = frozenset({"0", "false", ""})


@dataclass(frozen=True, eq=False)
class Table:
    """The text of a CSV tick table.

    Attributes:
        path: the file, for messages.
        columns: header names, in file order.
        rows: shape ``(n_ticks, len(columns))`` of cell strings.
        lines: 1-based file line of each row (``len(lines) == n_ticks``).
    """

    path: str
    columns: list[str]
    rows: list[list[str]]
    lines: list[int]

    @property
    def n_ticks(self) -> int:
        """Number of data rows, i.e. of ticks."""
        return len(self.rows)

    def has(self, column: str) -> bool:
        """Whether the header names ``column``."""
        return column in self.columns

    def cells(self, column: str) -> list[str]:
        """The stripped cells of ``column``, one per tick.

        Raises:
            TraceFormatError: at line 1 if the column does not exist.
        """
        if column not in self.columns:
            raise TraceFormatError(self.path, 1, f"missing column '{column}'")
        k = self.columns.index(column)
        return [row[k].strip() for row in self.rows]


def read_table(path: str | os.PathLike[str]) -> Table:
    """Read a CSV tick table, checking only its shape (header, field counts) and limits.

    Linear in the file's size; the limits of :mod:`sortsketch.limits` apply
    (file size, line length, at most :data:`MAX_COLUMNS` columns and
    :data:`MAX_TICKS` rows).

    Raises:
        SortsketchError: no such file, not a regular file, too large.
        TraceFormatError: empty file, duplicate or empty column names, a row
            with the wrong number of fields, text that is not UTF-8 CSV, a
            limit exceeded.
    """
    name = os.fspath(path)
    data = read_input_bytes(name, "tick table")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise TraceFormatError(name, None, "not UTF-8 text") from None
    reader = csv.reader(_bounded_lines(name, text), strict=True)
    rows: list[list[str]] = []
    lines: list[int] = []
    header: list[str] | None = None
    try:
        for row in reader:
            if header is None:
                header = _check_header(name, row)
                continue
            if not row:
                raise TraceFormatError(name, reader.line_num, "empty line in a tick table")
            if len(row) != len(header):
                raise TraceFormatError(
                    name,
                    reader.line_num,
                    f"expected {len(header)} fields, found {len(row)}",
                )
            if len(rows) == MAX_TICKS:
                raise TraceFormatError(
                    name, reader.line_num, f"more than {MAX_TICKS} rows (ticks), the limit"
                )
            rows.append(row)
            lines.append(reader.line_num)
    except csv.Error as error:
        raise TraceFormatError(name, reader.line_num, f"malformed CSV: {error}") from None
    if header is None:
        raise TraceFormatError(name, 1, "empty file (no header row)")
    return Table(path=name, columns=header, rows=rows, lines=lines)


def _bounded_lines(name: str, text: str) -> Iterator[str]:
    """The lines of ``text`` for ``csv.reader``, refusing one longer than the limit."""
    for number, line in enumerate(io.StringIO(text, newline=""), start=1):
        if len(line) > MAX_LINE_BYTES:
            raise TraceFormatError(
                name, number, f"line of {len(line)} characters; a line may have at most "
                f"{MAX_LINE_BYTES}"
            )
        yield line


def _check_header(name: str, row: list[str]) -> list[str]:
    """The stripped column names of the header row, checked (linear in their number)."""
    if len(row) > MAX_COLUMNS:
        raise TraceFormatError(name, 1, f"{len(row)} columns; a tick table may have at most {MAX_COLUMNS}")
    header = [cell.strip() for cell in row]
    seen: set[str] = set()
    for column in header:
        if not column:
            raise TraceFormatError(name, 1, "empty column name in the header")
        if column in seen:
            raise TraceFormatError(name, 1, f"duplicate column '{column}'")
        seen.add(column)
    return header


def check_time_column(table: Table, tick_ms: float) -> None:
    """If the table has a ``t`` column, check that row ``t`` says ``t * tick_ms``.

    Raises:
        TraceFormatError: a ``t`` cell is not a number or is off the tick grid.
    """
    if not table.has("t"):
        return
    for tick, (cell, line) in enumerate(zip(table.cells("t"), table.lines, strict=True)):
        if not _NUMBER.fullmatch(cell):
            raise TraceFormatError(table.path, line, f"column t: {cell!r} is not a number")
        expected = tick * tick_ms
        if not math.isclose(float(cell), expected, rel_tol=1e-9, abs_tol=1e-6):
            raise TraceFormatError(
                table.path,
                line,
                f"column t: {cell} ms, expected {expected:g} ms "
                f"(row {tick} at {tick_ms:g} ms/tick)",
            )


def number_column(table: Table, column: str) -> np.ndarray:
    """Column ``column`` as numbers, shape ``(n_ticks,)`` float64; empty cells are NaN."""
    out = np.empty(table.n_ticks, dtype=np.float64)
    for tick, (cell, line) in enumerate(zip(table.cells(column), table.lines, strict=True)):
        if cell == "":
            out[tick] = math.nan
        elif _NUMBER.fullmatch(cell):
            out[tick] = float(cell)
        else:
            raise TraceFormatError(table.path, line, f"column {column}: {cell!r} is not a number")
    return out


def flag_column(table: Table, column: str) -> np.ndarray:
    """Column ``column`` as booleans, shape ``(n_ticks,)``; ``0/1/true/false``, empty is false."""
    out = np.zeros(table.n_ticks, dtype=bool)
    for tick, (cell, line) in enumerate(zip(table.cells(column), table.lines, strict=True)):
        word = cell.lower()
        if word in _TRUE:
            out[tick] = True
        elif word not in _FALSE:
            raise TraceFormatError(
                table.path,
                line,
                f"column {column}: {cell!r} is not 0, 1, true or false",
            )
    return out


def state_column(table: Table, column: str = "state") -> list[str]:
    """Column ``column`` as state names, one per tick; an empty cell is an error."""
    states = table.cells(column)
    for cell, line in zip(states, table.lines, strict=True):
        if cell == "":
            raise TraceFormatError(table.path, line, f"column {column}: empty state")
    return states


def _cell(value: object) -> str:
    """How one value is written: bools as 0/1, NaN as an empty cell, numbers by repr."""
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, float | np.floating):
        x = float(value)
        return "" if math.isnan(x) else repr(x)
    return str(value)


def write_table(
    path: str | os.PathLike[str],
    tick_ms: float,
    columns: Mapping[str, Sequence[object] | np.ndarray],
) -> None:
    """Write a tick table with a leading ``t`` column, readable by :func:`read_table`.

    The file is replaced atomically (:mod:`sortsketch.atomic`).

    ``columns`` maps names to per-tick values, all of the same length
    (``(n_ticks,)``); a column named ``t`` is not allowed (it is generated).
    """
    if "t" in columns:
        raise ValueError("the 't' column is generated; do not pass one")
    lengths = {name: len(values) for name, values in columns.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"columns of different lengths: {lengths}")
    n_ticks = next(iter(lengths.values()), 0)
    names = list(columns)
    handle = io.StringIO(newline="")
    writer = csv.writer(handle, lineterminator="\n")
    writer.writerow(["t", *names])
    for tick in range(n_ticks):
        t = tick * tick_ms
        writer.writerow(
            [_cell(int(t) if float(t).is_integer() else t)]
            + [_cell(columns[name][tick]) for name in names]
        )
    write_text_atomic(path, handle.getvalue())
