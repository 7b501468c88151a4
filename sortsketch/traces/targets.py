"""Target state traces: what the program *should* have done, tick by tick.

Three formats, chosen by extension:

- ``.csv``: a tick table with a ``state`` column (a ``t`` column, if present,
  is checked against the tick);
- ``.json``: a JSON array of state names, one per tick;
- ``.jsonl``: a recording, whose ``state`` stream is sampled per tick like a
  number input (the last state recorded before the tick ends).

For a recording, ``n_ticks`` (the length of the trace the target is compared
with) replaces the recording's own ``T``: tick ``t < n_ticks`` takes the last
state recorded before ``(t + 1) * tick_ms``, which holds the final state past
the end of the recording and simply stops early when the recording is longer.
For ``.csv`` and ``.json`` targets every tick is explicit, so a length other
than ``n_ticks`` is an error instead.
"""

from __future__ import annotations

import os
from pathlib import Path

from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.limits import MAX_TICKS
from sortsketch.traces.recording import read_json_array, read_recording
from sortsketch.traces.sampling import (
    STATE_STREAM,
    check_tick_count,
    recording_ticks,
    sample_states,
)
from sortsketch.traces.table import check_time_column, read_table, state_column


def load_target(
    path: str | os.PathLike[str], tick_ms: float, n_ticks: int | None = None
) -> list[str]:
    """Load a target state trace (one state name per tick).

    Args:
        path: a ``.csv``, ``.json`` or ``.jsonl`` file (see the module docs).
        tick_ms: the sketch's tick in ms.
        n_ticks: the wanted length, or None to take the file's own.

    Raises:
        SortsketchError: no such file, unknown extension.
        TraceFormatError: malformed content, no states, wrong length.
    """
    name = os.fspath(path)
    suffix = Path(name).suffix.lower()
    if suffix == ".csv":
        table = read_table(name)
        check_time_column(table, tick_ms)
        states = state_column(table)
    elif suffix == ".json":
        states = []
        for line, item in read_json_array(name, "a target", max_items=MAX_TICKS):
            if not isinstance(item, str) or not item:
                raise TraceFormatError(
                    name, line, f"target item {len(states)}: {item!r} is not a state name"
                )
            states.append(item)
    elif suffix == ".jsonl":
        recording = read_recording(name)
        if n_ticks is None:
            count = recording_ticks(recording, tick_ms)
        else:
            check_tick_count(n_ticks, tick_ms, name)
            count = n_ticks
        sampled = sample_states(recording, count, tick_ms)
        if sampled is None:
            raise TraceFormatError(name, None, f"the recording has no '{STATE_STREAM}' stream")
        return sampled
    else:
        raise SortsketchError(
            f"{name}: unknown target format '{suffix or '(no extension)'}' "
            f"(expected .csv, .json or .jsonl)"
        )
    if n_ticks is not None and len(states) != n_ticks:
        raise TraceFormatError(
            name, None, f"the target has {len(states)} ticks, the trace has {n_ticks}"
        )
    return states
