"""Small JSON files: read within the limits, arrays whose items know their line, atomic writes.

Shared by the target, corrections and holes files and the recording writer:
:func:`read_json_file` (one JSON value, within the limits of
:mod:`sortsketch.limits`), :func:`read_json_array` (a JSON list whose items
know their line), :func:`write_json_atomic` (temp file, fsync, rename) and
:func:`plain` (the JSON-ready copy of a value that every writer writes).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from sortsketch.atomic import write_text_atomic
from sortsketch.errors import TraceFormatError
from sortsketch.limits import (
    DECODER,
    JsonError,
    JsonLimitError,
    check_depth,
    parse_json,
    read_input_bytes,
)


def plain(value: Any) -> Any:
    """A JSON-ready copy of ``value``: NaN becomes null, numpy scalars/arrays become Python."""
    if isinstance(value, float | np.floating):
        x = float(value)
        if math.isnan(x):
            return None
        if math.isinf(x):
            raise ValueError(f"cannot record an infinite value ({x})")
        return x
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def dumps_line(obj: Any) -> bytes:
    """``obj`` as one compact JSON line (no newline), through :func:`plain`."""
    return json.dumps(plain(obj), separators=(",", ":"), allow_nan=False).encode("utf-8")


def read_json_text(path: str | os.PathLike[str], what: str) -> str:
    """The UTF-8 text of a JSON input file, within the file-size limit.

    Raises:
        SortsketchError: no such file, not a regular file, too large.
        TraceFormatError: not UTF-8.
    """
    name = os.fspath(path)
    data = read_input_bytes(name, what)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise TraceFormatError(name, None, "not UTF-8 text") from None


def read_json_file(path: str | os.PathLike[str], what: str) -> Any:
    """Parse a file holding one JSON value, within the limits of :mod:`sortsketch.limits`.

    For every small JSON input a user names (a holes file, say): a path that
    is not a regular file, a file over the size limit, nesting deeper than
    the limit, an integer of hundreds of digits or ``1e400`` is one clear
    error, never a hang or a traceback. ``what`` names the kind of file in
    messages ("holes file").

    Raises:
        SortsketchError: no such file, not a regular file, too large.
        TraceFormatError: not UTF-8, not JSON, beyond a limit (with the line
            when known).
    """
    name = os.fspath(path)
    try:
        return parse_json(read_json_text(name, what))
    except JsonError as error:
        raise TraceFormatError(name, error.line, f"invalid JSON: {error.msg}") from None


_SPACE = re.compile(r"[ \t\r\n]*")


def read_json_array(
    path: str | os.PathLike[str], what: str, max_items: int | None = None
) -> list[tuple[int, Any]]:
    """Parse a file holding one JSON array; return ``(line, item)`` per item.

    The line of each item is where it starts, so that errors about an item can
    point at it. ``what`` names the kind of file in messages ("corrections").
    One pass over the text (lines are counted between consecutive items), so
    time is linear in the file's size; ``max_items`` bounds the array's length.

    Raises:
        SortsketchError: no such file, not a regular file, too large.
        TraceFormatError: invalid JSON, beyond a limit, not an array, too
            many items.
    """
    name = os.fspath(path)
    text = read_json_text(name, "JSON file")
    try:
        check_depth(text)
        return _array_items(name, text, what, max_items)
    except JsonLimitError as error:
        raise TraceFormatError(name, error.line, f"invalid JSON: {error.msg}") from None
    except json.JSONDecodeError as error:
        raise TraceFormatError(name, error.lineno, f"invalid JSON: {error.msg}") from None


def _array_items(
    name: str, text: str, what: str, max_items: int | None
) -> list[tuple[int, Any]]:
    """Walk the top-level array of ``text`` item by item (raises json's own errors)."""
    pos = _skip_space(text, 0)
    if not text.startswith("[", pos):
        DECODER.decode(text)  # the error json reports for this text, if it is not JSON
        raise TraceFormatError(name, 1, f"{what} must be a JSON array")
    items: list[tuple[int, Any]] = []
    line = 1 + text.count("\n", 0, pos)
    counted = pos  # newlines are counted up to here
    pos = _skip_space(text, pos + 1)
    if text.startswith("]", pos):
        pos += 1
    else:
        while True:
            line += text.count("\n", counted, pos)
            counted = pos
            try:
                item, pos = DECODER.raw_decode(text, pos)
            except JsonLimitError as error:
                raise TraceFormatError(name, line, f"invalid JSON: {error.msg}") from None
            items.append((line, item))
            if max_items is not None and len(items) > max_items:
                raise TraceFormatError(
                    name, line, f"{what} may hold at most {max_items} items"
                )
            pos = _skip_space(text, pos)
            if text.startswith(",", pos):
                pos = _skip_space(text, pos + 1)
                continue
            if text.startswith("]", pos):
                pos += 1
                break
            raise json.JSONDecodeError("Expecting ',' delimiter", text, pos)
    pos = _skip_space(text, pos)
    if pos != len(text):
        raise json.JSONDecodeError("Extra data", text, pos)
    return items


def _skip_space(text: str, pos: int) -> int:
    """The first position at or after ``pos`` that is not JSON whitespace."""
    match = _SPACE.match(text, pos)
    assert match is not None  # ``*`` matches the empty string anywhere
    return match.end()


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented JSON so that readers see the old or the new file, never half.

    See :mod:`sortsketch.atomic`.
    """
    write_text_atomic(path, json.dumps(plain(obj), indent=2, allow_nan=False) + "\n")
