"""Comparing state traces and correcting them: overlap, implicit and programmer corrections.

- :func:`overlap` is the paper's Eq. 3, the fraction of ticks on which two
  state traces agree; repair maximises it against a corrected trace.
- :func:`implicit_correction` is the paper's Alg. 1: the user's feedback taps
  ("Go back", "Next") say where the recorded program was wrong, and the
  recorded trace is rewritten into the trace the user wanted.
- :mod:`sortsketch.repair.credit` replaces Alg. 1's fixed window with a
  distribution over the person's delay (``--feedback-model credit``).
- Programmer corrections are explicit intervals ``[from_ms, to_ms) -> state``
  kept in a JSON file (:func:`load_corrections`, :func:`save_corrections`,
  :func:`apply_corrections`).
"""

from __future__ import annotations

import os
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sortsketch.engine.interpreter import window_ticks as engine_window_ticks
from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.kinds import FeedbackKind
from sortsketch.limits import MAX_CORRECTIONS
from sortsketch.traces.recording import read_json_array, write_json_atomic

DEFAULT_WINDOW_MS = 2000.0
"""The implicit correction's window (paper Alg. 1): how far back a "Next" tap corrects.

The paper gives no value for W; 2 s is ours (README, choices the paper leaves open)."""


class LengthMismatchError(SortsketchError, ValueError):
    """Two per-tick sequences that must be aligned have different lengths."""


def overlap(a: Sequence[str], b: Sequence[str]) -> float:
    """Fraction of ticks on which ``a`` and ``b`` hold the same state (1.0 when both are empty).

    Raises:
        LengthMismatchError: the traces have different lengths.
    """
    if len(a) != len(b):
        raise LengthMismatchError(
            f"cannot compare state traces of different lengths ({len(a)} and {len(b)} ticks)"
        )
    if not a:
        return 1.0
    return sum(x == y for x, y in zip(a, b, strict=True)) / len(a)


def window_ticks(window_ms: float, tick_ms: float) -> int:
    """The correction window in ticks (:func:`sortsketch.engine.interpreter.window_ticks`).

    Raises:
        UsageError: a negative window or a non-positive tick.
    """
    return engine_window_ticks(window_ms, tick_ms, "the correction window", clamp=False)


def fired_rows(
    states: Sequence[str], feedback: Sequence[tuple[FeedbackKind, np.ndarray]]
) -> list[np.ndarray]:
    """Each feedback input's taps as a bool array of shape ``(T,)``, checked.

    Raises:
        ValueError: a kind other than ``back`` or ``next``.
        LengthMismatchError: a row whose length is not the state trace's.
    """
    n_ticks = len(states)
    rows = []
    for k, (kind, fired) in enumerate(feedback):
        if kind not in ("back", "next"):
            raise ValueError(f"feedback {k}: unknown kind {kind!r} (expected 'back' or 'next')")
        row = np.asarray(fired, dtype=bool)
        if row.shape != (n_ticks,):
            raise LengthMismatchError(
                f"feedback {k} ({kind}) has shape {row.shape}, the state trace {n_ticks} ticks"
            )
        rows.append(row)
    return rows


def implicit_correction(
    states: Sequence[str],
    feedback: Sequence[tuple[FeedbackKind, np.ndarray]],
    window: int,
) -> list[str]:
    """The state trace the user meant, from the recorded one and their feedback taps.

    For each tick ``i >= 1`` where the recorded state changes and a feedback
    input fires (the first declared one if several do):

    - ``back``: the transition into ``states[i-1]`` was wrong, so the whole
      run of ``states[i-1]`` ending at ``i-1`` becomes ``states[i]``;
    - ``next``: the transition came too late, so ticks
      ``max(0, i - window) .. i-1`` become ``states[i]``.

    Changes and taps are read from the original trace, in tick order; later
    rules overwrite earlier ones where they overlap. No other tick changes.

    Args:
        states: the recorded state per tick, length ``T``.
        feedback: ``(kind, fired)`` per feedback input in declaration order;
            ``fired`` is a bool array of shape ``(T,)``.
        window: ticks a ``next`` correction reaches back, >= 0.

    Returns:
        A new list of length ``T``.
    """
    n_ticks = len(states)
    if window < 0:
        raise ValueError(f"window must be >= 0 ticks, got {window}")
    rows = fired_rows(states, feedback)
    corrected = list(states)
    if not rows or n_ticks < 2:
        return corrected
    fired_any = np.logical_or.reduce(rows)
    changed = np.array([states[i] != states[i - 1] for i in range(1, n_ticks)], dtype=bool)
    # Ticks i >= 1 where the state changes and some feedback input fires.
    for i in (np.flatnonzero(changed & fired_any[1:]) + 1).tolist():
        kind = next(feedback[k][0] for k, row in enumerate(rows) if row[i])
        if kind == "back":
            start = i - 1
            while start > 0 and states[start - 1] == states[i - 1]:
                start -= 1
        else:
            start = max(0, i - window)
        corrected[start:i] = [states[i]] * (i - start)
    return corrected


@dataclass(frozen=True)
class Correction:
    """A programmer's fix: ticks with ``from_ms <= t * tick < to_ms`` are in ``state``."""

    from_ms: float
    to_ms: float
    state: str


def _correction(path: str, line: int, index: int, item: Any) -> Correction:
    where = f"correction {index}"
    if not isinstance(item, dict):
        raise TraceFormatError(path, line, f"{where}: expected an object, got {_kind(item)}")
    for key in ("from_ms", "to_ms", "state"):
        if key not in item:
            raise TraceFormatError(path, line, f"{where}: missing key '{key}'")
    extra = sorted(set(item) - {"from_ms", "to_ms", "state"})
    if extra:
        raise TraceFormatError(path, line, f"{where}: unknown key '{extra[0]}'")
    for key in ("from_ms", "to_ms"):
        value = item[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TraceFormatError(path, line, f"{where}: '{key}' must be a number")
    if not isinstance(item["state"], str) or not item["state"]:
        raise TraceFormatError(path, line, f"{where}: 'state' must be a non-empty string")
    if item["from_ms"] > item["to_ms"]:
        raise TraceFormatError(
            path,
            line,
            f"{where}: from_ms ({item['from_ms']}) is after to_ms ({item['to_ms']})",
        )
    return Correction(float(item["from_ms"]), float(item["to_ms"]), item["state"])


def _kind(value: Any) -> str:
    return {list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number"
    )


def load_corrections(path: str | os.PathLike[str]) -> list[Correction]:
    """Read a corrections file: a JSON array of ``{"from_ms", "to_ms", "state"}`` objects.

    Linear in the file's size; the limits of :mod:`sortsketch.limits` apply
    (file size, nesting, number sizes, at most :data:`MAX_CORRECTIONS` items).

    Raises:
        SortsketchError: no such file, not a regular file, too large.
        TraceFormatError: invalid JSON, missing or unknown keys, wrong types,
            ``from_ms > to_ms``, too many corrections; located at the line
            where the item starts.
    """
    name = os.fspath(path)
    items = read_json_array(name, "corrections", max_items=MAX_CORRECTIONS)
    return [_correction(name, line, index, item) for index, (line, item) in enumerate(items)]


def save_corrections(path: str | os.PathLike[str], corrections: Sequence[Correction]) -> None:
    """Write corrections atomically (temp file in the same folder, fsync, ``os.replace``)."""
    write_json_atomic(path, [asdict(c) for c in corrections])


def apply_corrections(
    states: Sequence[str],
    corrections: Sequence[Correction],
    tick_ms: float,
    known_states: Collection[str] | None = None,
) -> list[str]:
    """Apply corrections in order: ticks with ``from_ms <= t * tick_ms < to_ms`` take ``state``.

    Later corrections win where intervals overlap; ticks outside every
    interval keep their state.

    Raises:
        SortsketchError: a correction names a state not in ``known_states``
            (when given).
    """
    corrected = list(states)
    times = np.arange(len(states), dtype=np.int64) * float(tick_ms)
    for index, c in enumerate(corrections):
        if known_states is not None and c.state not in known_states:
            known = ", ".join(sorted(known_states))
            raise SortsketchError(
                f"correction {index} ({c.from_ms:g}-{c.to_ms:g} ms): unknown state "
                f"'{c.state}' (the program's states: {known})"
            )
        for t in np.flatnonzero((c.from_ms <= times) & (times < c.to_ms)):
            corrected[t] = c.state
    return corrected
