"""Record driver: every value ``main`` hands it, appended live to a JSONL recording.

The sink is ``main``'s ``record`` stream of
:class:`~sortsketch.traces.recording.Record` (input values received, outputs,
state changes, each with its time in ms since the start); the file is the
standard recording format of :mod:`sortsketch.traces.recording`, its header
naming the program, its ``sketch_hash`` (content hash), ``tick_ms`` and the
``holes`` it ran with. :class:`~sortsketch.traces.recording.RecordingWriter`
hands each line to the OS in one write, so a process killed at any moment
leaves a file that loads (at most its last line is dropped).

``main`` follows every tick's records with an ``END_STREAM`` record (how many
ticks ran, where the last one ended); the driver does not write those but
keeps the latest, and :meth:`RecordSource.dispose` (the run's clean end, a
Ctrl-C handled) writes it as the file's end record, so the recording spans
every tick that ran, quiet last ticks included, and says it is whole.
"""

from __future__ import annotations

import atexit
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from reactivex import Observable
from reactivex.abc import DisposableBase

from sortsketch.errors import SortsketchError
from sortsketch.language import Program
from sortsketch.traces.recording import END_STREAM, Record, RecordingWriter

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver


def check_recording_dir(directory: str | os.PathLike[str]) -> Path:
    """The folder as a Path, created if missing; :class:`SortsketchError` if not writable.

    A path that exists and is not a folder (a file, a FIFO) is one clear line,
    whether it is the folder itself or one of its parents.
    """
    path = Path(directory)
    if path.exists() and not path.is_dir():
        raise SortsketchError(f"{path}: not a folder (cannot record into it)")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise SortsketchError(f"{path}: not a folder (cannot record into it)") from None
    except NotADirectoryError:
        raise SortsketchError(
            f"{path}: cannot create the recording folder (a parent is not a folder)"
        ) from None
    except OSError as e:
        raise SortsketchError(f"{path}: cannot create the recording folder ({e.strerror})") from None
    if not path.is_dir():
        raise SortsketchError(f"{path}: not a folder (cannot record into it)")
    if not os.access(path, os.W_OK | os.X_OK):
        raise SortsketchError(f"{path}: recording folder is not writable")
    return path


_RESERVED: set[Path] = set()
"""Paths :func:`free_path` created (empty) in this process and no writer has opened yet."""

MAX_NAME_TRIES = 10_000


def free_path(directory: Path, stem: str) -> Path:
    """Reserve ``DIR/STEM.jsonl``, or ``DIR/STEM-2.jsonl`` etc. if taken; return it.

    The name is claimed by creating the file, empty, with ``O_CREAT | O_EXCL``
    (atomic even across processes): two runs with the same seed started at
    once get two different files, never one file each believes is its own.
    :func:`make_record_driver` then writes into the reserved file. A reserved
    file still empty when the process exits (the run failed before recording)
    is removed, so no empty non-recording is left in the folder.

    Raises:
        SortsketchError: the folder cannot be written, or every name up to
            ``STEM-10000`` is taken.
    """
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).lstrip(".") or "recording"
    for k in range(1, MAX_NAME_TRIES + 1):
        candidate = directory / (f"{stem}.jsonl" if k == 1 else f"{stem}-{k}.jsonl")
        try:
            fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        except FileExistsError:
            continue
        except OSError as e:
            raise SortsketchError(f"{candidate}: cannot create a recording: {e.strerror}") from None
        os.close(fd)
        if not _RESERVED:
            atexit.register(_release_unused)
        _RESERVED.add(candidate.absolute())
        return candidate
    raise SortsketchError(f"{directory}: {MAX_NAME_TRIES} recordings named {stem}-N exist already")


def _release_unused() -> None:
    """Remove reserved files never written (still empty) when the process exits."""
    for path in list(_RESERVED):
        try:
            if path.stat().st_size == 0:
                path.unlink()
        except OSError:
            pass
    _RESERVED.clear()


def recording_header(
    program: Program, holes: Mapping[str, Any], **extra: Any
) -> dict[str, Any]:
    """The header fields a run writes (``extra``: e.g. ``started``, ``seed``, ``user``)."""
    return {
        "program": program.name,
        "sketch_hash": program.content_hash,
        "tick_ms": program.tick_ms,
        "holes": dict(holes),
        **extra,
    }


class RecordSource:
    """The record driver's source: where it writes, how many records so far, and the
    ticks run so far (``n_ticks``, ending at ``end_ms``; None before ``init``)."""

    def __init__(self, writer: RecordingWriter):
        """Write through ``writer`` (not yet open: :meth:`setup` opens it)."""
        self.writer = writer
        self.path = writer.path
        self.count = 0
        self.n_ticks: int | None = None
        self.end_ms = 0.0
        self._broken = False
        self._in_tick = False  # records of a tick written, its END_STREAM record not yet seen
        self._subscription: DisposableBase | None = None

    def setup(self, sink: Observable[Record]) -> None:
        """Create the file, write its header and write every record of ``sink`` as it comes."""
        self.writer.open()
        self._subscription = sink.subscribe(self._write)

    def _write(self, record: Record) -> None:
        if record.stream == END_STREAM:
            if not self._broken:
                self.n_ticks, self.end_ms, self._in_tick = int(record.value), record.t, False
            return
        self._in_tick = True
        try:
            self.writer.write(record.t, record.stream, record.value)
        except BaseException:
            # part of this tick may be written: the file must not claim to be whole
            self._broken, self.n_ticks = True, None
            raise
        self.count += 1

    def dispose(self) -> None:
        """Stop writing; write the end record if ``init`` ran, no tick is half written
        (disposed, a Ctrl-C say, between a tick's records and its END_STREAM record) and
        no record failed to be written: such a file is cut short like a killed run's and
        says so by having no end record. Then sync and close the file (idempotent)."""
        subscription, self._subscription = self._subscription, None
        if subscription is None:  # never set up, or disposed already
            self.writer.close()
            return
        subscription.dispose()
        try:
            if self.n_ticks is not None and not (self._in_tick or self._broken):
                self.writer.write_end(self.end_ms, self.n_ticks)
        finally:
            self.writer.close()


def make_record_driver(
    path: str | os.PathLike[str], header: Mapping[str, Any]
) -> Driver[Record, RecordSource]:
    """A driver writing the recording ``path`` (never overwriting one).

    ``path`` may be one :func:`free_path` reserved in this process (an empty
    file it created); any other existing file is refused.

    Raises:
        SortsketchError: the folder is missing or not writable, or the file exists
            (checked now, before any other driver starts).
    """
    target = Path(path)
    check_recording_dir(target.parent)
    reserved = target.absolute() in _RESERVED
    if not reserved and os.path.lexists(target):
        raise SortsketchError(f"{target}: file exists; refusing to overwrite a recording")
    fields = dict(header)

    def record_driver(sink: Observable[Record]) -> RecordSource:
        source = RecordSource(RecordingWriter(target, fields, reserved=reserved))
        source.setup(sink)
        _RESERVED.discard(target.absolute())  # written now: no longer to be cleaned up
        return source

    return record_driver
