"""JSONL recordings of interactions: the writer a live run appends to, and the reader.

A recording is one header line, then one line per observed value, then (if
the run ended cleanly) its end record::

    {"sortsketch":"recording","version":1,"program":"neck","tick_ms":100,"holes":{},"started":"..."}
    {"t":0,"stream":"state","value":"S1"}
    {"t":12.5,"stream":"nextTapped","value":true}
    {"t":1000,"stream":"#end","value":10}

``t`` is in milliseconds since the program started and never decreases from one
line to the next. The writer flushes every line with a single ``write`` system
call, so a process killed mid-run leaves at most its last line truncated; the
reader drops such a last line with a :class:`TruncatedRecordingWarning` rather
than refusing the whole session.

A run that ends cleanly (its record driver disposed: the end of a run, a
Ctrl-C handled) closes the file with one **end record** on the stream
:data:`END_STREAM` (``"#end"``: ``#`` cannot occur in a sketch's identifiers,
and :meth:`RecordingWriter.write` refuses the name, so no input, output or
raw source stream can clash with it). Its ``value`` is the number of ticks
that ran, ``N``, and its ``t`` the start of the tick after the last one,
``N * tick_ms``: the recording spans exactly ``N`` ticks even when its last
ones received and changed nothing, and its last tick is known to be whole.
It is the last line; every other record lies before its ``t`` (``init``'s
outputs at ``t = 0`` excepted when no tick ran). A file without one (a killed
run, an older recording, an imported JS one) ends at its last record.
Records after the end record, a second end record, or an end before the last
record are :class:`TraceFormatError` at that line. The end record is not one
of :attr:`Recording.records`; it is :attr:`Recording.end`.

Small JSON helpers shared by the target, corrections and holes files also live
here: :func:`read_json_file` (one JSON value, within the limits of
:mod:`sortsketch.limits`), :func:`read_json_array` (a JSON list whose items
know their line) and :func:`write_json_atomic` (temp file, fsync, rename).
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

import numpy as np

from sortsketch.atomic import write_text_atomic
from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.limits import (
    DECODER,
    MAX_DURATION_MS,
    MAX_JSON_DEPTH,
    MAX_LINE_BYTES,
    JsonError,
    JsonLimitError,
    check_depth,
    parse_json,
    read_input_bytes,
)

FORMAT_NAME = "recording"
FORMAT_VERSION = 1
END_STREAM = "#end"
"""The stream of the end record (not an identifier, so no sketch's name)."""


class TruncatedRecordingWarning(UserWarning):
    """The last line of a recording was cut off (the writer crashed) and was dropped."""


class Record(NamedTuple):
    """One observed value: ``t`` ms after the start, on ``stream``, with a JSON ``value``."""

    t: float
    stream: str
    value: Any


@dataclass(frozen=True, eq=False)
class StreamData:
    """The records of one stream, in file order.

    Attributes:
        times: shape ``(n_records,)``, float64 ms since the start, non-decreasing.
        values: the decoded JSON values, ``len(values) == n_records``.
        lines: shape ``(n_records,)``, 1-based line of each record in the file.
    """

    times: np.ndarray
    values: list[Any]
    lines: np.ndarray


@dataclass(frozen=True, eq=False)
class Recording:
    """A parsed recording: its header and its records in file order.

    ``lines[k]`` is the 1-based line number of ``records[k]``, kept so that
    later checks (a number stream holding a string, say) can say where.
    ``end`` is the end record of a cleanly closed file (``t``: the end of its
    last tick in ms, ``value``: its number of ticks), None for a file that
    stops at its last record; ``end_line`` is its line.
    """

    path: str
    header: dict[str, Any]
    records: list[Record]
    lines: list[int]
    end: Record | None = None
    end_line: int | None = None
    _by_stream: dict[str, list[int]] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        """Index the records by stream (for :meth:`stream`)."""
        for k, record in enumerate(self.records):
            self._by_stream.setdefault(record.stream, []).append(k)

    @property
    def stream_names(self) -> list[str]:
        """Names of the streams present, in order of first appearance."""
        return list(self._by_stream)

    @property
    def last_t(self) -> float | None:
        """Timestamp of the last record (the largest one), or None without records."""
        return self.records[-1].t if self.records else None

    def stream(self, name: str) -> StreamData:
        """The records of stream ``name`` (empty arrays if it never occurs)."""
        index = self._by_stream.get(name, [])
        return StreamData(
            times=np.array([self.records[k].t for k in index], dtype=np.float64),
            values=[self.records[k].value for k in index],
            lines=np.array([self.lines[k] for k in index], dtype=np.int64),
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
            what = "a second end record" if _is_end_line(chunk) else "a line"
            raise TraceFormatError(
                name, line, f"{what} after the end record of line {end_line} "
                f"(a recording ends with its end record)"
            )
        if len(chunk) > MAX_LINE_BYTES:
            raise TraceFormatError(
                name, line, f"line of {len(chunk)} bytes; a line may have at most {MAX_LINE_BYTES}"
            )
        try:
            obj = _decode_line(chunk)
        except JsonLimitError as error:
            raise TraceFormatError(name, line, error.msg) from None
        except ValueError as error:  # JsonError and UnicodeDecodeError both
            if line == 1:
                raise TraceFormatError(name, 1, "the header is not valid JSON") from None
            if line == last:
                warnings.warn(
                    f"{name}:{line}: last line is truncated (writer interrupted?); dropped it",
                    TruncatedRecordingWarning,
                    stacklevel=2,
                )
                break
            raise TraceFormatError(name, line, f"not valid JSON ({_reason(error)})") from None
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


def _plain(value: Any) -> Any:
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
        return _plain(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _dumps(obj: Any) -> bytes:
    return json.dumps(_plain(obj), separators=(",", ":"), allow_nan=False).encode("utf-8")


class RecordingWriter:
    """Appends a recording, one flushed line per value.

    The constructor only stores its arguments; :meth:`open` creates the file
    (never overwriting one) and writes the header; :meth:`close` syncs and
    closes it. As a context manager it opens on entry and closes on exit.

    Each line goes to the OS in one unbuffered ``write``, so killing the
    process (even with ``kill -9``) loses at most the line being written.
    """

    def __init__(
        self, path: str | os.PathLike[str], header: Mapping[str, Any], reserved: bool = False
    ):
        """A writer of ``path`` with ``header`` (see :meth:`open` for ``reserved``); no I/O yet."""
        self.path = os.fspath(path)
        self.header = dict(header)
        self.reserved = reserved
        self._file: BinaryIO | None = None
        self._last_t = -math.inf
        self._ended = False

    def open(self) -> None:
        """Create the file (exclusively) and write the header line.

        With ``reserved``, the file was created empty beforehand by this process
        to claim its name (``drivers.record.free_path``): it is opened for
        writing if it still is an empty regular file, and refused otherwise.

        Raises:
            SortsketchError: the file already exists (or, reserved, is no longer
                empty), its folder does not exist or is not writable.
            ValueError: the header contradicts the format name or version.
        """
        if self._file is not None:
            raise RuntimeError(f"{self.path}: recording already open")
        for key, expected in (("sortsketch", FORMAT_NAME), ("version", FORMAT_VERSION)):
            if self.header.get(key, expected) != expected:
                raise ValueError(f"header {key!r} must be {expected!r}")
        header = {"sortsketch": FORMAT_NAME, "version": FORMAT_VERSION, **self.header}
        line = self._line(header)
        self._file = self._create()
        self._write_all(line)

    def _create(self) -> BinaryIO:
        """The new (or reserved, still empty) file, opened for unbuffered writing."""
        flags = os.O_WRONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
        if not self.reserved:
            flags |= os.O_CREAT | os.O_EXCL
        try:
            fd = os.open(self.path, flags, 0o644)
        except FileExistsError:
            raise SortsketchError(
                f"{self.path}: file exists; refusing to overwrite a recording"
            ) from None
        except FileNotFoundError:
            raise SortsketchError(f"{self.path}: no such directory") from None
        except NotADirectoryError:
            raise SortsketchError(f"{self.path}: no such directory (a parent is a file)") from None
        except OSError as error:
            raise SortsketchError(f"{self.path}: cannot create: {error.strerror}") from None
        info = os.fstat(fd)
        if self.reserved and not (stat.S_ISREG(info.st_mode) and info.st_size == 0):
            os.close(fd)
            raise SortsketchError(f"{self.path}: file exists; refusing to overwrite a recording")
        return os.fdopen(fd, "wb", buffering=0)

    @staticmethod
    def _line(obj: Any) -> bytes:
        """One line of the file, refused if the reader would refuse it (too long or deep)."""
        line = _dumps(obj)
        if len(line) >= MAX_LINE_BYTES:
            raise ValueError(
                f"a record of {len(line)} bytes is longer than a recording line may be "
                f"({MAX_LINE_BYTES} bytes)"
            )
        try:
            check_depth(line.decode("utf-8"))
        except JsonLimitError:
            raise ValueError(
                f"a record nested deeper than {MAX_JSON_DEPTH} levels cannot be recorded"
            ) from None
        return line + b"\n"

    def write(self, t_ms: float, stream: str, value: Any) -> None:
        """Append one record and hand it to the OS at once.

        Raises:
            ValueError: ``t_ms`` is negative, smaller than the previous one or
                beyond 24 h; ``value`` holds an infinite number; the line
                would be longer or deeper than a reader accepts; ``stream`` is
                :data:`END_STREAM` (see :meth:`write_end`).
            RuntimeError: the recording is not open, or has its end record.
        """
        if stream == END_STREAM:
            raise ValueError(f"{END_STREAM!r} is the end record's stream; use write_end")
        self._check_t(t_ms)
        self._write_all(self._line({"t": _number(t_ms), "stream": stream, "value": value}))
        self._last_t = float(t_ms)

    def write_end(self, t_ms: float, n_ticks: int) -> None:
        """Append the end record: ``n_ticks`` ticks ran, the last ending at ``t_ms``.

        The last line of the file: any later :meth:`write` or ``write_end``
        raises. ``t_ms`` must lie after every record written (or be 0 with
        only ``init``'s records at 0).

        Raises:
            ValueError: ``n_ticks`` is negative, ``t_ms`` before a record written.
            RuntimeError: the recording is not open, or has its end record.
        """
        if isinstance(n_ticks, bool) or not isinstance(n_ticks, int) or n_ticks < 0:
            raise ValueError(f"n_ticks={n_ticks!r} must be an integer >= 0")
        self._check_t(t_ms)
        if float(t_ms) == self._last_t and t_ms > 0:
            raise ValueError(f"t_ms={t_ms} must be after the last record ({self._last_t})")
        self._write_all(
            self._line({"t": _number(t_ms), "stream": END_STREAM, "value": n_ticks})
        )
        self._ended = True

    def _check_t(self, t_ms: float) -> None:
        """Refuse a write to a closed or ended file, or at a time the reader would refuse."""
        if self._file is None:
            raise RuntimeError(f"{self.path}: recording is not open")
        if self._ended:
            raise RuntimeError(f"{self.path}: the recording has its end record already")
        t = float(t_ms)
        if not t >= 0 or t < self._last_t:
            raise ValueError(f"t_ms={t_ms} must be >= 0 and >= the previous t ({self._last_t})")
        if t > MAX_DURATION_MS:
            raise ValueError(f"t_ms={t_ms} is beyond the 24 h a recording may last")

    def _write_all(self, data: bytes) -> None:
        assert self._file is not None
        view = memoryview(data)
        while view:
            written = self._file.write(view)
            view = view[written or 0 :]

    def close(self) -> None:
        """Sync the file to disk and close it (idempotent)."""
        if self._file is None:
            return
        try:
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._file = None

    def __enter__(self) -> RecordingWriter:
        """Open the file (:meth:`open`) and return the writer."""
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close the file (:meth:`close`), also when the block raised."""
        self.close()


def _number(t: float) -> int | float:
    """Integral times are written without a fractional part (``"t":100``)."""
    x = float(t)
    return int(x) if x.is_integer() else x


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
    write_text_atomic(path, json.dumps(_plain(obj), indent=2, allow_nan=False) + "\n")
