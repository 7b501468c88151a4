"""The writer of JSONL recordings a live run appends to: one unbuffered write per line.

The format is described in :mod:`sortsketch.traces.recording`.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Mapping
from types import TracebackType
from typing import Any, BinaryIO

from sortsketch.errors import SortsketchError
from sortsketch.limits import (
    MAX_DURATION_MS,
    MAX_JSON_DEPTH,
    MAX_LINE_BYTES,
    JsonLimitError,
    check_depth,
)
from sortsketch.traces.json_files import dumps_line
from sortsketch.traces.records import END_STREAM, FORMAT_NAME, FORMAT_VERSION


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
        line = dumps_line(obj)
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
