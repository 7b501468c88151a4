"""Turn a CSV tick table or a JSONL recording into per-tick input arrays for a sketch.

Ticks ``t = 0 .. T-1`` sit at ``t * tick_ms``; tick ``t`` covers the interval
``[t * tick_ms, (t + 1) * tick_ms)``. From a recording:

- a number or bool input takes the last value whose timestamp is
  ``< (t + 1) * tick_ms`` (NaN / false before its first value);
- an event input is true iff at least one of its records falls in the interval;
- the recorded state is sampled like a number input;
- ``T`` is the number of ticks its end record says ran (the ticks that start
  before the end record's ``t``; inputs hold their last values into quiet last
  ticks, events are false there); without an end record (a killed run, an
  older or imported file) the index of the tick holding the last record, plus
  one (:func:`recording_ticks`).

Sampling is vectorized with ``np.searchsorted`` over each stream's timestamps
(records are in non-decreasing time order), so an hour-long recording costs a
few array operations per input.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np

from sortsketch.errors import SortsketchError, TraceFormatError, UsageError
from sortsketch.kinds import InputKind
from sortsketch.limits import MAX_TICKS
from sortsketch.traces.recording import Recording, StreamData, read_recording, ticks_before
from sortsketch.traces.table import (
    check_time_column,
    flag_column,
    number_column,
    read_table,
    state_column,
)

INPUT_KINDS: tuple[str, ...] = get_args(InputKind)
STATE_STREAM = "state"


class NoInputsWarning(UserWarning):
    """A non-empty recording holds none of the sketch's inputs (wrong file or wrong sketch?)."""


@dataclass(frozen=True, eq=False)
class Trace:
    """Per-tick inputs of one interaction, ready for a sketch.

    Attributes:
        path: the file it came from, for messages.
        tick_ms: the tick length used for sampling.
        n_ticks: ``T``.
        inputs: name -> shape ``(n_ticks,)`` array; float64 for number inputs,
            bool for bool and event inputs.
        states: the recorded state per tick if the file has one, else None.
        header: the JSONL header, None for a CSV table.
    """

    path: str
    tick_ms: float
    n_ticks: int
    inputs: dict[str, np.ndarray]
    states: list[str] | None
    header: dict[str, Any] | None


def tick_count(
    last_t_ms: float | None, tick_ms: float, path: str | None = None,
    end_ms: float | None = None,
) -> int:
    """``T`` for a recording whose last record is at ``last_t_ms`` (0 without records),
    or, given ``end_ms`` (its end record's ``t``), that ends there.

    Without ``end_ms`` this is ``floor(last / tick) + 1``, computed so that it
    agrees exactly with the interval test ``k * tick <= last < (k + 1) * tick``
    used for sampling even where the float division rounds across an integer.
    With it, the ticks ``k`` with ``k * tick < end``
    (:func:`~sortsketch.traces.recording.ticks_before`), whatever the last
    record. Below :data:`MAX_TICKS` the division is off by at most one, so one
    correction each way suffices: constant time whatever the numbers.

    Raises:
        SortsketchError: more than :data:`MAX_TICKS` ticks (a
            :class:`TraceFormatError` naming ``path`` when given), or a time
            that is not a finite non-negative number.
    """
    if end_ms is not None:
        quotient = end_ms / tick_ms
        if not (math.isfinite(quotient) and quotient >= 0):
            raise ValueError(f"end_ms={end_ms}, tick_ms={tick_ms}: not a time on the tick grid")
        check_tick_count(math.ceil(quotient) - 1, tick_ms, path)
        return ticks_before(end_ms, tick_ms)
    if last_t_ms is None:
        return 0
    quotient = last_t_ms / tick_ms
    if not (math.isfinite(quotient) and quotient >= 0):
        raise ValueError(f"last_t_ms={last_t_ms}, tick_ms={tick_ms}: not a time on the tick grid")
    check_tick_count(quotient, tick_ms, path)
    k = math.floor(quotient)
    if (k + 1) * tick_ms <= last_t_ms:
        k += 1
    if k > 0 and k * tick_ms > last_t_ms:
        k -= 1
    return k + 1


def recording_ticks(recording: Recording, tick_ms: float) -> int:
    """``T`` of ``recording`` sampled at ``tick_ms``: up to its end record if it has one,
    else up to the tick of its last record (see :func:`tick_count`)."""
    end = None if recording.end is None else recording.end.t
    return tick_count(recording.last_t, tick_ms, recording.path, end_ms=end)


def check_tick_count(n_ticks: float, tick_ms: float, path: str | None = None) -> None:
    """Raise if a trace of ``n_ticks`` ticks would exceed :data:`MAX_TICKS`."""
    if n_ticks < MAX_TICKS:
        return
    message = (
        f"{n_ticks:.6g} ticks of {tick_ms:g} ms; a trace may have at most {MAX_TICKS} ticks"
    )
    if path is not None:
        raise TraceFormatError(path, None, message)
    raise SortsketchError(message)


def require_ticks(trace: Trace, purpose: str = "repair") -> Trace:
    """``trace`` itself if it has ticks; otherwise a clear error for ``purpose``.

    :func:`load_trace` returns 0-tick traces (a CSV with only its header, a
    recording with only its header): they are valid files, but nothing can be
    repaired or compared on them. Callers that need ticks call this first.

    Raises:
        TraceFormatError: ``PATH: error: no ticks to PURPOSE (...)``.
    """
    if trace.n_ticks > 0:
        return trace
    what = "a header and no rows" if trace.header is None else "a header and no records"
    raise TraceFormatError(trace.path, None, f"no ticks to {purpose} (the file has {what})")


def tick_edges(n_ticks: int, tick_ms: float) -> np.ndarray:
    """Interval boundaries ``t * tick_ms`` for ``t = 0 .. n_ticks``, shape ``(n_ticks + 1,)``."""
    return np.arange(n_ticks + 1, dtype=np.int64) * float(tick_ms)


def last_index(times: np.ndarray, n_ticks: int, tick_ms: float) -> np.ndarray:
    """Index of the last record with time ``< (t + 1) * tick_ms`` per tick, -1 if none.

    Args:
        times: shape ``(n_records,)``, non-decreasing.

    Returns:
        shape ``(n_ticks,)`` int64.
    """
    ends = tick_edges(n_ticks, tick_ms)[1:]
    return np.searchsorted(times, ends, side="left").astype(np.int64) - 1


def events_per_tick(times: np.ndarray, n_ticks: int, tick_ms: float) -> np.ndarray:
    """Whether some record falls in ``[t * tick, (t + 1) * tick)``, shape ``(n_ticks,)`` bool."""
    first = np.searchsorted(times, tick_edges(n_ticks, tick_ms), side="left")
    return np.diff(first) > 0


def _check_values(path: str, name: str, kind: str, data: StreamData) -> None:
    """Reject a record whose value does not fit the input kind, naming its line."""
    if kind == "event":
        return
    for value, line in zip(data.values, data.lines, strict=True):
        if kind == "number":
            ok = value is None or (isinstance(value, int | float) and not isinstance(value, bool))
            expected = "a number or null"
        else:
            ok = isinstance(value, bool)
            expected = "true or false"
        if not ok:
            raise TraceFormatError(
                path, int(line), f"stream {name}: value {_show(value)} is not {expected}"
            )


def _show(value: Any) -> str:
    text = repr(value) if not isinstance(value, str) else f'"{value}"'
    return text if len(text) <= 40 else text[:37] + "..."


def sample_stream(data: StreamData, kind: str, n_ticks: int, tick_ms: float) -> np.ndarray:
    """One (already type-checked) stream sampled on ``n_ticks`` ticks, shape ``(n_ticks,)``."""
    if kind == "event":
        return events_per_tick(data.times, n_ticks, tick_ms)
    index = last_index(data.times, n_ticks, tick_ms)
    before_first = index < 0
    if kind == "number":
        values = np.array(
            [math.nan if v is None else float(v) for v in data.values], dtype=np.float64
        )
        fill = math.nan
    else:
        values = np.array(data.values, dtype=bool)
        fill = False
    if values.size == 0:
        return np.full(n_ticks, fill, dtype=values.dtype)
    return np.where(before_first, fill, values[np.maximum(index, 0)])


def sample_states(
    recording: Recording, n_ticks: int, tick_ms: float, stream: str = STATE_STREAM
) -> list[str] | None:
    """The recorded state per tick, or None if the recording has no ``stream`` records.

    Raises:
        TraceFormatError: a state is not a non-empty string, or the first state
            comes after tick 0 (ticks would have no state).
    """
    data = recording.stream(stream)
    if not data.values:
        return None
    for value, line in zip(data.values, data.lines, strict=True):
        if not isinstance(value, str) or not value:
            raise TraceFormatError(
                recording.path, int(line), f"stream {stream}: {_show(value)} is not a state name"
            )
    index = last_index(data.times, n_ticks, tick_ms)
    if n_ticks and index[0] < 0:
        raise TraceFormatError(
            recording.path,
            int(data.lines[0]),
            f"stream {stream}: first state at t={data.times[0]:g} ms, after tick 0 "
            f"(the state must be recorded at the start)",
        )
    return [data.values[k] for k in index]


def trace_from_recording(
    recording: Recording,
    inputs: Mapping[str, InputKind],
    tick_ms: float,
    n_ticks: int | None = None,
) -> Trace:
    """Sample an already read recording for a sketch with ``inputs``.

    ``n_ticks`` overrides ``T`` (sampling holds the last values beyond the end).
    """
    if n_ticks is None:
        count = recording_ticks(recording, tick_ms)
    else:
        check_tick_count(n_ticks, tick_ms, recording.path)
        count = n_ticks
    arrays: dict[str, np.ndarray] = {}
    present = 0
    for name, kind in inputs.items():
        data = recording.stream(name)
        present += bool(data.values)
        _check_values(recording.path, name, kind, data)
        arrays[name] = sample_stream(data, kind, count, tick_ms)
    if inputs and recording.records and not present:
        warnings.warn(
            f"{recording.path}: none of the sketch's inputs ({', '.join(inputs)}) occur in "
            f"this recording (it has: {', '.join(recording.stream_names)})",
            NoInputsWarning,
            stacklevel=3,
        )
    return Trace(
        path=recording.path,
        tick_ms=float(tick_ms),
        n_ticks=count,
        inputs=arrays,
        states=sample_states(recording, count, tick_ms),
        header=recording.header,
    )


def _trace_from_table(
    path: str, inputs: Mapping[str, InputKind], tick_ms: float, without: Collection[str]
) -> Trace:
    table = read_table(path)
    check_time_column(table, tick_ms)
    arrays: dict[str, np.ndarray] = {}
    for name, kind in inputs.items():
        if name in without and not table.has(name):
            continue  # dropped anyway; the column need not exist
        if not table.has(name):
            raise TraceFormatError(path, 1, f"missing column '{name}' ({kind} input of the sketch)")
        arrays[name] = number_column(table, name) if kind == "number" else flag_column(table, name)
    states = state_column(table) if table.has(STATE_STREAM) else None
    return Trace(
        path=path,
        tick_ms=float(tick_ms),
        n_ticks=table.n_ticks,
        inputs=arrays,
        states=states,
        header=None,
    )


def _blank(kind: str, n_ticks: int) -> np.ndarray:
    """An input that never fired: all NaN for numbers, all false otherwise."""
    if kind == "number":
        return np.full(n_ticks, math.nan, dtype=np.float64)
    return np.zeros(n_ticks, dtype=bool)


def load_trace(
    path: str | os.PathLike[str],
    inputs: Mapping[str, InputKind],
    tick_ms: float,
    without: Collection[str] = (),
) -> Trace:
    """Load a ``.csv`` tick table or a ``.jsonl`` recording as per-tick inputs.

    Args:
        path: the file; its extension chooses the format.
        inputs: the sketch's inputs and their kinds, in declaration order.
        tick_ms: the sketch's tick; a recording is sampled at it whatever its
            header says (its times are in ms).
        without: inputs to treat as absent (number: all NaN, bool/event: all
            false), e.g. to ask what the program does without a sensor. A CSV
            needs no column for them.

    Raises:
        UsageError: a name in ``without`` is not an input, or ``tick_ms <= 0``.
        SortsketchError: no such file, or an unknown extension.
        TraceFormatError: malformed content, or a CSV lacking an input column.
    """
    name = os.fspath(path)
    if not (tick_ms > 0 and math.isfinite(tick_ms)):
        raise UsageError(f"the tick must be a positive number of ms, got {tick_ms}")
    for input_name, kind in inputs.items():
        if kind not in INPUT_KINDS:
            raise ValueError(f"input {input_name}: unknown kind {kind!r}")
    unknown = [w for w in without if w not in inputs]
    if unknown:
        known = ", ".join(inputs) or "none"
        raise UsageError(
            f"cannot drop input '{unknown[0]}': the sketch has no such input (inputs: {known})"
        )
    suffix = Path(name).suffix.lower()
    if suffix not in (".csv", ".jsonl"):
        raise SortsketchError(
            f"{name}: unknown trace format '{suffix or '(no extension)'}' (expected .csv or .jsonl)"
        )
    if suffix == ".csv":
        trace = _trace_from_table(name, inputs, tick_ms, without)
    else:
        kept = {k: v for k, v in inputs.items() if k not in without}
        trace = trace_from_recording(read_recording(name), kept, tick_ms)
    arrays = {
        k: trace.inputs[k] if k not in without else _blank(kind, trace.n_ticks)
        for k, kind in inputs.items()
    }
    return Trace(
        path=trace.path,
        tick_ms=trace.tick_ms,
        n_ticks=trace.n_ticks,
        inputs=arrays,
        states=trace.states,
        header=trace.header,
    )
