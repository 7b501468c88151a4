"""Limits on what a data file may hold, and the two readers that enforce them.

Every reader of a user's file (recordings, tick tables, targets, corrections,
holes, posteriors, imports of the JS implementation's files) goes through this
module, so that hostile content meets one clear error instead of a hang, a
huge allocation, a ``RecursionError`` or a traceback from deep inside ``json``:

- :func:`read_input_bytes` opens a path *without blocking* and checks the open
  descriptor: a directory, FIFO or device is refused before a byte is read (a
  FIFO with no writer would otherwise block forever, ``/dev/zero`` never end),
  and a file larger than the limit is refused before it is loaded;
- :func:`parse_json` bounds the nesting depth *before* ``json`` sees the text
  (so no recursion limit is reachable from input), refuses integers with more
  than :data:`MAX_INT_DIGITS` digits (Python's int-string limit would raise
  deep inside ``json``, and a 401-digit integer overflows every float) and
  numbers that overflow to infinity (``1e400``), as well as ``NaN`` and
  ``Infinity``, which are not JSON.

The numbers below are generous for real sessions (an hour-long recording of
the neck exercise is ~5 MB; its longest line, a PoseNet result, ~3 kB) and
small enough that anything within them loads in seconds.
"""

from __future__ import annotations

import json
import os
import re
import stat
from typing import Any

import numpy as np

from sortsketch.errors import SortsketchError

MAX_FILE_BYTES = 256 * 2**20
"""Largest data file read (recording, table, JSON file, posterior, JS import)."""

MAX_LINE_BYTES = 2**20
"""Longest line of a JSONL recording or a CSV tick table."""

MAX_JSON_DEPTH = 64
"""Deepest nesting of arrays and objects in any JSON we read."""

MAX_INT_DIGITS = 100
"""Longest integer literal in JSON (every such integer converts to a float)."""

MAX_DURATION_MS = 24 * 3600 * 1000
"""Latest time of a record, in ms after the recording's start: 24 hours."""

MAX_TICKS = 10_000_000
"""Most ticks of a trace (24 h at 10 ms per tick is 8.64 million)."""

MAX_COLUMNS = 1000
"""Most columns of a CSV tick table."""

MAX_CORRECTIONS = 100_000
"""Most corrections in one corrections file."""

MAX_GRID_POINTS = 20_000_000
"""The largest joint hole grid enumerated, and so the most probabilities in a saved
dense posterior (160 MB of float64). Why this size:
:data:`sortsketch.language.limits.MAX_GRID_POINT_TICKS`."""

MAX_META_BYTES = 64 * 2**20
"""Largest metadata record inside a saved posterior."""


class JsonError(ValueError):
    """Text that is not JSON within the limits.

    Attributes:
        msg: what is wrong, without a location ("Expecting value", ...).
        line: 1-based line of the problem when known, else None.
        column: 1-based column when known, else None.
    """

    def __init__(
        self, msg: str, line: int | None = None, column: int | None = None, literal: str = ""
    ):
        """``msg`` at ``line``/``column`` if known; ``literal`` is the offending number or
        constant, by which a caller can find the line when the parser does not say it."""
        self.msg = msg
        self.line = line
        self.column = column
        self.literal = literal
        super().__init__(msg)


class JsonLimitError(JsonError):
    """JSON beyond a limit (depth, number size) or with ``NaN``/``Infinity``: never a
    truncated file, always a file to refuse."""


def read_input_bytes(path: str | os.PathLike[str], what: str, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of the regular file ``path``, refusing anything else.

    ``what`` names the kind of file in messages ("recording", "corrections
    file"). The file is opened with ``O_NONBLOCK`` and checked with ``fstat``
    on the open descriptor, so there is no window between check and read.

    Raises:
        SortsketchError: ``PATH: no such file``, ``PATH: is a directory, not a
            WHAT``, ``PATH: not a regular file (a FIFO), not a WHAT``, ``PATH:
            file is N bytes; a WHAT may have at most LIMIT``, or ``PATH: cannot
            read: REASON``.
    """
    name = os.fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(name, flags | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise SortsketchError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise SortsketchError(f"{name}: is a directory, not a {what}") from None
    except NotADirectoryError:
        raise SortsketchError(f"{name}: no such file (a parent is not a folder)") from None
    except OSError as error:
        raise SortsketchError(f"{name}: cannot read: {error.strerror}") from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise SortsketchError(f"{name}: is a directory, not a {what}")
        if not stat.S_ISREG(info.st_mode):
            raise SortsketchError(f"{name}: not a regular file ({file_kind(info.st_mode)}), not a {what}")
        if info.st_size > limit:
            raise SortsketchError(
                f"{name}: file is {info.st_size} bytes; a {what} may have at most {limit}"
            )
        chunks = []
        size = 0
        while True:  # read to the end, but never past the limit (the file may grow)
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > limit:
                raise SortsketchError(f"{name}: file grew past {limit} bytes while read")
        return b"".join(chunks)
    except OSError as error:
        raise SortsketchError(f"{name}: cannot read: {error.strerror}") from None
    finally:
        os.close(fd)


def file_kind(mode: int) -> str:
    """What a non-regular file is, in words: "a directory", "a FIFO", "a device", ..."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a special file"


# With escaped backslashes and quotes removed, a JSON string is a quote, non-quotes and
# a quote. The closing quote is optional: an unterminated string (which json rejects
# where it starts) runs to the end, so that a match never fails and the scan is linear.
_STRING = re.compile(r'"[^"]*"?')
_TOKEN = re.compile(r'"[^"]*"?|[\[\]{}]')
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")
_OPENERS = frozenset("[{")


def check_depth(text: str, limit: int = MAX_JSON_DEPTH) -> None:
    """Raise :class:`JsonError` if arrays/objects in ``text`` nest deeper than ``limit``.

    Linear time, no recursion. Strings are removed first (JSON strings are
    recognised exactly as ``json`` tokenises them up to its first error, so the
    depth found is never less than the depth ``json`` would reach).
    """
    if text.count("[") + text.count("{") <= limit:
        return  # cannot nest deeper than its number of openers
    brackets = _NOT_BRACKET.sub("", _STRING.sub("", _unescaped(text)))
    if len(brackets) <= limit:
        return
    if _max_depth(brackets.encode("ascii")) <= limit:
        return
    line = _line_of_depth(text, limit)
    raise JsonLimitError(f"nested deeper than {limit} levels of arrays and objects", line)


def _max_depth(brackets: bytes, chunk: int = 1 << 20) -> int:
    """The deepest nesting of a string of brackets, vectorized a chunk at a time
    (so memory stays small however long the string)."""
    deepest = 0
    base = 0
    for start in range(0, len(brackets), chunk):
        codes = np.frombuffer(brackets, dtype=np.uint8, count=min(chunk, len(brackets) - start),
                              offset=start)
        opens = (codes == ord("[")) | (codes == ord("{"))
        depth = base + np.cumsum(np.where(opens, 1, -1).astype(np.int64))
        deepest = max(deepest, int(depth.max()))
        base = int(depth[-1])
    return deepest


def _unescaped(text: str) -> str:
    """``text`` without the escapes ``\\\\`` and ``\\"`` (paired left to right, as in JSON)."""
    return text.replace("\\\\", "").replace('\\"', "")


def _line_of_depth(text: str, limit: int) -> int | None:
    """The line where nesting first exceeds ``limit`` (a second linear pass, on error only)."""
    depth = 0
    text = _unescaped(text)  # keeps every newline, so lines still count right
    for match in _TOKEN.finditer(text):
        token = match.group()
        if token in _OPENERS:
            depth += 1
            if depth > limit:
                return text.count("\n", 0, match.start()) + 1
        elif token in ("]", "}"):
            depth -= 1
    return None


def _parse_int(literal: str) -> int:
    digits = len(literal) - literal.startswith("-")
    if digits > MAX_INT_DIGITS:
        raise JsonLimitError(
            f"a {digits}-digit integer (numbers have at most {MAX_INT_DIGITS} digits)",
            literal=literal,
        )
    return int(literal)


def _parse_float(literal: str) -> float:
    value = float(literal)
    if value in (float("inf"), float("-inf")):
        shown = literal if len(literal) <= 20 else literal[:17] + "..."
        raise JsonLimitError(f"the number {shown} is out of range", literal=literal)
    return value


def _reject_constant(name: str) -> Any:
    raise JsonLimitError(f"{name} is not valid JSON", literal=name)


DECODER = json.JSONDecoder(
    parse_int=_parse_int, parse_float=_parse_float, parse_constant=_reject_constant
)
"""A ``json`` decoder with the number checks (use after :func:`check_depth`)."""


def parse_json(text: str) -> Any:
    """Parse one JSON document within the limits.

    Raises:
        JsonLimitError: too deep, a number out of range, ``NaN``/``Infinity``
            (with the line of the offending literal).
        JsonError: not JSON (then ``msg``, ``line`` and ``column`` are ``json``'s).
    """
    check_depth(text)
    try:
        return DECODER.decode(text)
    except json.JSONDecodeError as error:
        raise JsonError(error.msg, error.lineno, error.colno) from None
    except JsonLimitError as error:
        if error.line is None and error.literal:
            error.line = line_of_literal(text, error.literal)
        raise


def line_of_literal(text: str, literal: str) -> int | None:
    """The line of the first ``literal`` (a number, ``NaN``) outside strings, on error only.

    Strings are blanked to spaces of the same length first (escapes too), so
    a literal quoted inside a string is not mistaken for the offending one.
    """
    masked = text.replace("\\\\", "  ").replace('\\"', "  ")
    masked = _STRING.sub(lambda m: " " * len(m.group()), masked)
    at = masked.find(literal)
    return None if at < 0 else masked.count("\n", 0, at) + 1
