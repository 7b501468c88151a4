"""JSONL recordings of interactions: the format, its reader and its writer.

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

The parts, each its own module and all re-exported here:
:mod:`~sortsketch.traces.records` (the data: :class:`Record`,
:class:`Recording`, the format's constants), :mod:`~sortsketch.traces.reader`
(:func:`read_recording`), :mod:`~sortsketch.traces.writer`
(:class:`RecordingWriter`), and :mod:`~sortsketch.traces.json_files`, the
small JSON helpers shared by the target, corrections and holes files:
:func:`read_json_file` (one JSON value, within the limits of
:mod:`sortsketch.limits`), :func:`read_json_array` (a JSON list whose items
know their line) and :func:`write_json_atomic` (temp file, fsync, rename).
"""

from sortsketch.traces.json_files import (
    plain,
    read_json_array,
    read_json_file,
    read_json_text,
    write_json_atomic,
)
from sortsketch.traces.reader import read_recording, ticks_before
from sortsketch.traces.records import (
    END_STREAM,
    FORMAT_NAME,
    FORMAT_VERSION,
    Record,
    Recording,
    StreamData,
    TruncatedRecordingWarning,
)
from sortsketch.traces.writer import RecordingWriter

__all__ = [
    "END_STREAM",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Record",
    "Recording",
    "RecordingWriter",
    "StreamData",
    "TruncatedRecordingWarning",
    "plain",
    "read_json_array",
    "read_json_file",
    "read_json_text",
    "read_recording",
    "ticks_before",
    "write_json_atomic",
]
