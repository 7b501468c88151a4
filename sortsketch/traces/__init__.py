"""Interaction traces: CSV tick tables, JSONL recordings, per-tick sampling and targets."""

from sortsketch.traces.recording import (
    Record,
    Recording,
    RecordingWriter,
    TruncatedRecordingWarning,
    read_recording,
)
from sortsketch.traces.sampling import InputKind, NoInputsWarning, Trace, load_trace
from sortsketch.traces.targets import load_target

__all__ = [
    "InputKind",
    "NoInputsWarning",
    "Record",
    "Recording",
    "RecordingWriter",
    "Trace",
    "TruncatedRecordingWarning",
    "load_target",
    "load_trace",
    "read_recording",
]
