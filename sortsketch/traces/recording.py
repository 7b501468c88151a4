"""JSONL recordings of interactions: the writer a live run appends to, and the reader.

A recording is one header line, then one line per observed value::

    {"sortsketch":"recording","version":1,"program":"neck","tick_ms":100,"holes":{},"started":"..."}
    {"t":0,"stream":"state","value":"S1"}
    {"t":12.5,"stream":"nextTapped","value":true}

``t`` is in milliseconds since the program started and never decreases from one
line to the next. The writer flushes every line with a single ``write`` system
call, so a process killed mid-run leaves at most its last line truncated; the
reader drops such a last line with a :class:`TruncatedRecordingWarning` rather
than refusing the whole session.

Small JSON helpers shared by the target and corrections files also live here:
:func:`read_json_array` (a JSON list whose items know their line) and
:func:`write_json_atomic` (temp file, fsync, rename).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

import numpy as np

from sortsketch.atomic import write_text_atomic
from sortsketch.errors import SortsketchError, TraceFormatError

FORMAT_NAME = "recording"
FORMAT_VERSION = 1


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
    """

    path: str
    header: dict[str, Any]
    records: list[Record]
    lines: list[int]
    _by_stream: dict[str, list[int]] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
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


def _reject_constant(name: str) -> Any:
    """``json`` hook: NaN and Infinity are not JSON, and our writer never emits them."""
    raise ValueError(f"{name} is not valid JSON")


def _loads(text: str) -> Any:
    return json.loads(text, parse_constant=_reject_constant)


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
    if not isinstance(obj["stream"], str) or not obj["stream"]:
        raise TraceFormatError(path, line, '"stream" must be a non-empty string')
    if t < previous_t:
        raise TraceFormatError(
            path, line, f"time goes backwards: t={t:g} ms after t={previous_t:g} ms"
        )
    return Record(float(t), obj["stream"], obj["value"])


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read and validate a JSONL recording.

    A last line that cannot be parsed (the writer died while writing it) is
    dropped with a :class:`TruncatedRecordingWarning`; any other malformed line
    raises :class:`TraceFormatError` naming the file and line.

    Raises:
        SortsketchError: the file does not exist.
        TraceFormatError: bad header, malformed record, time going backwards.
    """
    name = os.fspath(path)
    try:
        data = Path(name).read_bytes()
    except FileNotFoundError:
        raise SortsketchError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise SortsketchError(f"{name}: is a directory, not a recording") from None
    chunks = data.split(b"\n")
    if chunks[-1] == b"":
        chunks.pop()  # the file ends with a newline: no partial line after it
    if not chunks:
        raise TraceFormatError(name, 1, "empty file (no recording header)")
    header: Any = None
    records: list[Record] = []
    lines: list[int] = []
    previous_t = -math.inf
    last = len(chunks)
    for line, chunk in enumerate(chunks, start=1):
        try:
            obj = _loads(chunk.decode("utf-8"))
        except ValueError as error:  # JSONDecodeError and UnicodeDecodeError both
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
        previous_t = record.t
        records.append(record)
        lines.append(line)
    return Recording(path=name, header=header, records=records, lines=lines)


def _reason(error: ValueError) -> str:
    if isinstance(error, json.JSONDecodeError):
        return f"{error.msg} at column {error.colno}"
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

    def __init__(self, path: str | os.PathLike[str], header: Mapping[str, Any]):
        self.path = os.fspath(path)
        self.header = dict(header)
        self._file: BinaryIO | None = None
        self._last_t = -math.inf

    def open(self) -> None:
        """Create the file (exclusively) and write the header line.

        Raises:
            SortsketchError: the file already exists, or its folder does not.
            ValueError: the header contradicts the format name or version.
        """
        if self._file is not None:
            raise RuntimeError(f"{self.path}: recording already open")
        for key, expected in (("sortsketch", FORMAT_NAME), ("version", FORMAT_VERSION)):
            if self.header.get(key, expected) != expected:
                raise ValueError(f"header {key!r} must be {expected!r}")
        header = {"sortsketch": FORMAT_NAME, "version": FORMAT_VERSION, **self.header}
        line = _dumps(header) + b"\n"
        try:
            handle = open(self.path, "xb", buffering=0)  # noqa: SIM115 - closed in close()
        except FileExistsError:
            raise SortsketchError(
                f"{self.path}: file exists; refusing to overwrite a recording"
            ) from None
        except FileNotFoundError:
            raise SortsketchError(f"{self.path}: no such directory") from None
        self._file = handle
        self._write_all(line)

    def write(self, t_ms: float, stream: str, value: Any) -> None:
        """Append one record and hand it to the OS at once.

        Raises:
            ValueError: ``t_ms`` is negative or smaller than the previous one,
                or ``value`` holds an infinite number.
        """
        if self._file is None:
            raise RuntimeError(f"{self.path}: recording is not open")
        t = float(t_ms)
        if not t >= 0 or t < self._last_t:
            raise ValueError(f"t_ms={t_ms} must be >= 0 and >= the previous t ({self._last_t})")
        self._write_all(_dumps({"t": _number(t_ms), "stream": stream, "value": value}) + b"\n")
        self._last_t = t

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
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _number(t: float) -> int | float:
    """Integral times are written without a fractional part (``"t":100``)."""
    x = float(t)
    return int(x) if x.is_integer() else x


def read_json_array(path: str | os.PathLike[str], what: str) -> list[tuple[int, Any]]:
    """Parse a file holding one JSON array; return ``(line, item)`` per item.

    The line of each item is where it starts, so that errors about an item can
    point at it. ``what`` names the kind of file in messages ("corrections").

    Raises:
        SortsketchError: no such file.
        TraceFormatError: invalid JSON, or not an array.
    """
    name = os.fspath(path)
    try:
        text = Path(name).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SortsketchError(f"{name}: no such file") from None
    except UnicodeDecodeError:
        raise TraceFormatError(name, None, "not UTF-8 text") from None
    try:
        whole = _loads(text)
    except json.JSONDecodeError as error:
        raise TraceFormatError(name, error.lineno, f"invalid JSON: {error.msg}") from None
    except ValueError as error:
        raise TraceFormatError(name, None, f"invalid JSON: {error}") from None
    if not isinstance(whole, list):
        raise TraceFormatError(name, 1, f"{what} must be a JSON array")
    return list(_items_with_lines(text, len(whole)))


def _items_with_lines(text: str, count: int) -> Iterator[tuple[int, Any]]:
    """Walk an already validated top-level JSON array, yielding (line, item)."""
    decoder = json.JSONDecoder(parse_constant=_reject_constant)
    pos = text.index("[") + 1
    for _ in range(count):
        while text[pos] in " \t\r\n,":
            pos += 1
        item, end = decoder.raw_decode(text, pos)
        yield text.count("\n", 0, pos) + 1, item
        pos = end


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented JSON so that readers see the old or the new file, never half.

    See :mod:`sortsketch.atomic`.
    """
    write_text_atomic(path, json.dumps(_plain(obj), indent=2, allow_nan=False) + "\n")
