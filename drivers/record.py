"""Record driver: every value ``main`` hands it, appended live to a JSONL recording.

The sink is ``main``'s ``record`` stream of
:class:`~sortsketch.traces.recording.Record` (input values received, outputs,
state changes, each with its time in ms since the start); the file is the
standard recording format of :mod:`sortsketch.traces.recording`, its header
naming the program, its ``sketch_hash`` (content hash), ``tick_ms`` and the
``holes`` it ran with. :class:`~sortsketch.traces.recording.RecordingWriter`
hands each line to the OS in one write, so a process killed at any moment
leaves a file that loads (at most its last line is dropped).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from reactivex import Observable
from reactivex.abc import DisposableBase

from sortsketch.errors import SortsketchError
from sortsketch.language import Program
from sortsketch.traces.recording import Record, RecordingWriter


def check_recording_dir(directory: str | os.PathLike[str]) -> Path:
    """The folder as a Path, created if missing; :class:`SortsketchError` if not writable."""
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SortsketchError(f"{path}: cannot create the recording folder ({e.strerror})") from None
    if not path.is_dir():
        raise SortsketchError(f"{path}: not a folder")
    if not os.access(path, os.W_OK | os.X_OK):
        raise SortsketchError(f"{path}: recording folder is not writable")
    return path


def free_path(directory: Path, stem: str) -> Path:
    """``DIR/STEM.jsonl``, or ``DIR/STEM-2.jsonl`` etc. if taken."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem)
    candidate = directory / f"{stem}.jsonl"
    k = 2
    while candidate.exists():
        candidate = directory / f"{stem}-{k}.jsonl"
        k += 1
    return candidate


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
    """The record driver's source: where it writes, and how many records so far."""

    def __init__(self, writer: RecordingWriter):
        self.writer = writer
        self.path = writer.path
        self.count = 0
        self._subscription: DisposableBase | None = None

    def setup(self, sink: Observable[Record]) -> None:
        self.writer.open()
        self._subscription = sink.subscribe(self._write)

    def _write(self, record: Record) -> None:
        self.writer.write(record.t, record.stream, record.value)
        self.count += 1

    def dispose(self) -> None:
        """Stop writing; sync and close the file (idempotent)."""
        if self._subscription is not None:
            self._subscription.dispose()
            self._subscription = None
        self.writer.close()


def make_record_driver(
    path: str | os.PathLike[str], header: Mapping[str, Any]
) -> Callable[[Observable[Record]], RecordSource]:
    """A driver writing the recording ``path`` (never overwriting one).

    Raises:
        SortsketchError: the folder is missing or not writable, or the file exists
            (checked now, before any other driver starts).
    """
    target = Path(path)
    check_recording_dir(target.parent)
    if target.exists():
        raise SortsketchError(f"{target}: file exists; refusing to overwrite a recording")
    fields = dict(header)

    def record_driver(sink: Observable[Record]) -> RecordSource:
        source = RecordSource(RecordingWriter(target, fields))
        source.setup(sink)
        return source

    return record_driver
