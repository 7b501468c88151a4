"""Source rewriting: a sketch with new initial values for its holes.

``sortsketch apply`` uses this so that a repaired program can be run and shared
as an ordinary sketch file. Only the ``= LITERAL`` part of each hole
declaration changes; comments, layout and everything else stay as written.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from sortsketch.language import ast
from sortsketch.language.program import Program


def literal_text(value: ast.Value) -> str:
    """A value written as a SoRTSketch literal."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else repr(value)
    return json.dumps(value)


def _offset(source: str, line: int, column: int) -> int:
    lines = source.splitlines(keepends=True)
    return sum(len(x) for x in lines[: line - 1]) + column - 1


def with_hole_values(program: Program, values: Mapping[str, ast.Value]) -> str:
    """The program's source with each hole in ``values`` initialised to that value."""
    source = program.source
    edits: list[tuple[int, int, str]] = []
    for hole in program.holes:
        if hole.name not in values:
            continue
        start = _offset(source, hole.span.line, hole.span.column)
        dist_at = source.index(hole.dist_text, start) + len(hole.dist_text)
        end = _statement_end(source, dist_at)
        edits.append((dist_at, end, f" = {literal_text(values[hole.name])}"))
    for lo, hi, text in sorted(edits, reverse=True):
        source = source[:lo] + text + source[hi:]
    return source


def _statement_end(source: str, at: int) -> int:
    """The offset of the ``;`` ending a hole declaration, skipping strings and comments."""
    in_string = False
    i = at
    while i < len(source):
        ch = source[i]
        if in_string:
            if ch == "\\":
                i += 1
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif source.startswith("//", i):
            newline = source.find("\n", i)
            i = len(source) if newline < 0 else newline
            continue
        elif source.startswith("/*", i):
            end = source.find("*/", i + 2)
            i = len(source) if end < 0 else end + 2
            continue
        elif ch == ";":
            return i
        i += 1
    raise AssertionError("a checked hole declaration ends with ';'")
