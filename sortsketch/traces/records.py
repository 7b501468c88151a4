"""The data of a recording: its records, streams and format constants.

What :func:`~sortsketch.traces.reader.read_recording` returns and what
:class:`~sortsketch.traces.writer.RecordingWriter` writes
(the format: :mod:`sortsketch.traces.recording`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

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
