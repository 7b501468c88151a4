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


def with_hole_values(program: Program, values: Mapping[str, ast.Value]) -> str:
    """The program's source with each hole in ``values`` initialised to that value.

    The text between a hole's distribution and its ``;`` (its ``= LITERAL``,
    or nothing) is replaced, located by the declaration's and the
    distribution's spans.
    """
    source = program.source
    edits: list[tuple[int, int, str]] = []
    for hole in program.holes:
        if hole.name not in values:
            continue
        assert hole.dist_span is not None, "a checked hole knows its distribution's span"
        # the declaration's span ends with its ';', the distribution's with its ')'
        end = hole.span.end_pos - 1
        edits.append((hole.dist_span.end_pos, end, f" = {literal_text(values[hole.name])}"))
    for lo, hi, text in sorted(edits, reverse=True):
        source = source[:lo] + text + source[hi:]
    return source
