"""The reader of JSONL recordings: every line checked, located errors, a cut last line.

The format is described in :mod:`sortsketch.traces.recording`.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from typing import Any

from sortsketch.errors import TraceFormatError
from sortsketch.limits import (
    MAX_DURATION_MS,
    MAX_LINE_BYTES,
    JsonError,
    JsonLimitError,
    parse_json,
    read_input_bytes,
)
from sortsketch.traces.records import (
    END_STREAM,
    FORMAT_NAME,
    FORMAT_VERSION,
    Record,
    Recording,
    TruncatedRecordingWarning,
)


def _check_header(path: str, header: Any) -> dict[str, Any]:
    """Validate the header object of line 1, raising TraceFormatError at line 1."""
    if not isinstance(header, dict):
        raise TraceFormatError(path, 1, "the header must be a JSON object")
    if header.get("sortsketch") != FORMAT_NAME:
        raise TraceFormatError(
            path, 1, 'not a sortsketch recording (the header lacks "sortsketch": "recording")'
        )
    version = header.get("version")
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise TraceFormatError(
            path, 1, f"unsupported recording version {json.dumps(version)} (expected 1)"
        )
    tick = header.get("tick_ms")
    if tick is not None and (
        isinstance(tick, bool) or not isinstance(tick, int | float) or not tick > 0
    ):
        raise TraceFormatError(path, 1, f'"tick_ms" must be a positive number, got {tick!r}')
    if "holes" in header and not isinstance(header["holes"], dict):
        raise TraceFormatError(path, 1, '"holes" must be a JSON object')
    for key in ("program", "started"):
        if key in header and not isinstance(header[key], str):
            raise TraceFormatError(path, 1, f'"{key}" must be a string')
    return header


def _check_record(path: str, line: int, obj: Any, previous_t: float) -> Record:
    """Validate one record line against the format and the time order."""
    if not isinstance(obj, dict):
        raise TraceFormatError(path, line, "a record must be a JSON object")
    for key in ("t", "stream", "value"):
        if key not in obj:
            raise TraceFormatError(path, line, f'record lacks the key "{key}"')
    t = obj["t"]
    if isinstance(t, bool) or not isinstance(t, int | float) or not t >= 0:
        raise TraceFormatError(path, line, f'"t" must be a non-negative number, got {t!r}')
    if t > MAX_DURATION_MS:
        raise TraceFormatError(
            path,
            line,
            f'"t" is {_ms(t)} ms, more than 24 h ({MAX_DURATION_MS} ms) after the start: '
            f"times are ms since the recording started, not clock times",
        )
    if not isinstance(obj["stream"], str) or not obj["stream"]:
        raise TraceFormatError(path, line, '"stream" must be a non-empty string')
    if obj["stream"] == END_STREAM:
        return Record(float(t), END_STREAM, obj["value"])  # checked by _check_end
    if t < previous_t:
        raise TraceFormatError(
            path, line, f"time goes backwards: t={t:g} ms after t={previous_t:g} ms"
        )
    return Record(float(t), obj["stream"], obj["value"])


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read and validate a JSONL recording.

    A last line that is not complete JSON (the writer died while writing it)
    is dropped with a :class:`TruncatedRecordingWarning`; any other malformed
    line, and any line beyond the limits of :mod:`sortsketch.limits` (line
    length, nesting, number sizes, times beyond 24 h), raises
    :class:`TraceFormatError` naming the file and line. Linear in the file's size.

    Raises:
        SortsketchError: no such file, not a regular file, larger than the limit.
        TraceFormatError: bad header, malformed record, time going backwards.
    """
    name = os.fspath(path)
    data = read_input_bytes(name, "recording")
    chunks = data.split(b"\n")
    if chunks[-1] == b"":
        chunks.pop()  # the file ends with a newline: no partial line after it
    if not chunks:
        raise TraceFormatError(name, 1, "empty file (no recording header)")
    header: Any = None
    records: list[Record] = []
    lines: list[int] = []
    end: Record | None = None
    end_line: int | None = None
    previous_t = -math.inf
    last = len(chunks)
    for line, chunk in enumerate(chunks, start=1):
        if end_line is not None:
            raise _after_end(name, line, chunk, end_line)
        obj = _line_object(name, line, chunk, last)
        if obj is _DROPPED:
            break
        if line == 1:
            header = _check_header(name, obj)
            continue
        record = _check_record(name, line, obj, previous_t)
        if record.stream == END_STREAM:
            end = _check_end(name, line, record, header, previous_t, lines)
            end_line = line
            continue
        previous_t = record.t
        records.append(record)
        lines.append(line)
    return Recording(
        path=name, header=header, records=records, lines=lines, end=end, end_line=end_line
    )


_DROPPED = object()
"""What :func:`_line_object` gives for a truncated last line: dropped, with a warning."""


def _after_end(name: str, line: int, chunk: bytes, end_line: int) -> TraceFormatError:
    """The error for ``chunk``, a line after the end record of line ``end_line``."""
    what = "a second end record" if _is_end_line(chunk) else "a line"
    return TraceFormatError(
        name, line, f"{what} after the end record of line {end_line} "
        f"(a recording ends with its end record)"
    )


def _line_object(name: str, line: int, chunk: bytes, last: int) -> Any:
    """Line ``line`` of ``name`` decoded (within the JSON limits), or :data:`_DROPPED`
    if it is the ``last`` line and not complete JSON (warned about, for the
    caller of :func:`read_recording`).

    Raises:
        TraceFormatError: too long, beyond the JSON limits, or not JSON (a
            bad header, a line before the last).
    """
    if len(chunk) > MAX_LINE_BYTES:
        raise TraceFormatError(
            name, line, f"line of {len(chunk)} bytes; a line may have at most {MAX_LINE_BYTES}"
        )
    try:
        return _decode_line(chunk)
    except JsonLimitError as error:
        raise TraceFormatError(name, line, error.msg) from None
    except ValueError as error:  # JsonError and UnicodeDecodeError both
        if line == 1:
            raise TraceFormatError(name, 1, "the header is not valid JSON") from None
        if line == last:
            warnings.warn(
                f"{name}:{line}: last line is truncated (writer interrupted?); dropped it",
                TruncatedRecordingWarning,
                stacklevel=3,
            )
            return _DROPPED
        raise TraceFormatError(name, line, f"not valid JSON ({_reason(error)})") from None


def _is_end_line(chunk: bytes) -> bool:
    """Whether a line (valid JSON or not) is meant as an end record, for the message."""
    try:
        obj = _decode_line(chunk)
    except (ValueError, JsonLimitError):
        return False
    return isinstance(obj, dict) and obj.get("stream") == END_STREAM


def ticks_before(end_ms: float, tick_ms: float) -> int:
    """How many ticks ``k >= 0`` start before ``end_ms``: those with ``k * tick_ms < end_ms``.

    ``ceil(end / tick)``, corrected once each way so that it agrees exactly
    with the products ``k * tick_ms`` the sampler compares times with, even
    where the float division rounds across an integer.

    Raises:
        ValueError: ``end_ms / tick_ms`` is not a finite non-negative number.
    """
    quotient = end_ms / tick_ms
    if not (math.isfinite(quotient) and quotient >= 0):
        raise ValueError(f"end_ms={end_ms}, tick_ms={tick_ms}: not a time on the tick grid")
    k = math.ceil(quotient)
    if k > 0 and (k - 1) * tick_ms >= end_ms:
        k -= 1
    if k * tick_ms < end_ms:
        k += 1
    return k


def _check_end(
    path: str, line: int, end: Record, header: dict[str, Any], previous_t: float,
    lines: list[int],
) -> Record:
    """Validate the end record: a tick count, after every record, on the header's tick."""
    n = end.value
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise TraceFormatError(
            path, line, f'the end record\'s "value" must be its number of ticks '
            f"(an integer >= 0), got {_short(n)}"
        )
    if end.t < previous_t or (end.t == previous_t and end.t > 0):
        raise TraceFormatError(
            path, line, f"the end record (t={end.t:g} ms) is not after the last record "
            f"(t={previous_t:g} ms, line {lines[-1]})"
        )
    tick = header.get("tick_ms")
    if tick is None:
        return Record(end.t, END_STREAM, n)
    tick = float(tick)
    if not math.isfinite(end.t / tick):
        raise TraceFormatError(
            path, line, f"the end record's t={end.t:g} ms is too many ticks of {tick:g} ms "
            f"to count"
        )
    if ticks_before(end.t, tick) != n:
        raise TraceFormatError(
            path, line, f"the end record says {_short(n)} ticks, but t={end.t:g} ms is the end "
            f"of {ticks_before(end.t, tick)} ticks of {tick:g} ms"
        )
    return Record(end.t, END_STREAM, n)


def _decode_line(chunk: bytes) -> Any:
    """One JSONL line as JSON within the limits (``UnicodeDecodeError`` if not UTF-8)."""
    return parse_json(chunk.decode("utf-8"))


def _short(value: Any) -> str:
    """A JSON value for a message, at most 40 characters."""
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _ms(t: float) -> str:
    """A time for a message: integers as written, other numbers in ``%g``."""
    return str(t) if isinstance(t, int) and abs(t) < 10**16 else f"{float(t):g}"


def _reason(error: ValueError) -> str:
    if isinstance(error, JsonError) and error.column is not None:
        return f"{error.msg} at column {error.column}"
    if isinstance(error, UnicodeDecodeError):
        return "invalid UTF-8"
    return str(error)
