"""Streams shaped for the review page's plots: state bands and decimated numbers.

A recording of an hour at 10 Hz has 36 000 ticks; the page draws state traces as
run-length *segments* and number streams as at most ``max_points`` points, so a
response stays small whatever the recording's length.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sortsketch.jsonvalues import json_value

DEFAULT_MAX_POINTS = 2000
"""Points per number stream the page asks for unless it says otherwise."""


def segments(states: Sequence[str]) -> list[dict[str, Any]]:
    """Run-length encoding of a state trace: ``[{"from", "to", "state"}]`` in ticks.

    ``to`` is exclusive. A band of an hour at 10 Hz is a few dozen segments, not
    36 000 labels.
    """
    out: list[dict[str, Any]] = []
    for t, s in enumerate(states):
        if out and out[-1]["state"] == s:
            out[-1]["to"] = t + 1
        else:
            out.append({"from": t, "to": t + 1, "state": s})
    return out


def decimate(values: np.ndarray, tick_ms: float, max_points: int) -> dict[str, list[Any]]:
    """A number stream for plotting, at most ``max_points`` points.

    Short streams are returned per tick. Longer ones are cut into
    ``max_points // 2`` buckets, each giving its minimum and its maximum (in time
    order), so spikes survive the decimation as they would on a full plot.

    Args:
        values: shape ``(n_ticks,)`` float64, NaN where unknown.
        tick_ms: the tick length, to turn tick indices into milliseconds.
        max_points: the most points returned.

    Returns:
        ``{"t": [ms...], "v": [value or null...]}``.
    """
    n = len(values)
    ticks = np.arange(n)
    if n <= max_points:
        return {"t": (ticks * tick_ms).tolist(), "v": [json_value(x) for x in values.tolist()]}
    n_buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, n_buckets + 1).astype(np.int64)
    t_out: list[float] = []
    v_out: list[Any] = []
    for lo, hi in zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True):
        chunk = values[lo:hi]
        finite = np.flatnonzero(~np.isnan(chunk))
        if finite.size == 0:
            t_out.append(lo * tick_ms)
            v_out.append(None)
            continue
        i_min = lo + int(finite[np.argmin(chunk[finite])])
        i_max = lo + int(finite[np.argmax(chunk[finite])])
        for i in sorted({i_min, i_max}):
            t_out.append(i * tick_ms)
            v_out.append(float(values[i]))
    return {"t": t_out, "v": v_out}


def input_plots(
    kinds: Mapping[str, str], inputs: Mapping[str, np.ndarray], tick_ms: float, max_points: int
) -> dict[str, Any]:
    """Each input stream as the page plots it, by kind.

    A number stream is decimated (:func:`decimate`), a bool stream becomes
    segments of ``"True"``/``"False"``, an event stream the times it fired.

    Args:
        kinds: input name to kind (``"number"``, ``"bool"`` or ``"event"``).
        inputs: input name to its values, shape ``(n_ticks,)``.
        tick_ms: the tick length.
        max_points: the most points per number stream.
    """
    out: dict[str, Any] = {}
    for name, kind in kinds.items():
        arr = inputs[name]
        if kind == "number":
            out[name] = {"kind": kind, **decimate(arr, tick_ms, max_points)}
        elif kind == "bool":
            out[name] = {"kind": kind, "segments": segments([str(bool(x)) for x in arr.tolist()])}
        else:
            out[name] = {"kind": kind, "t": (np.flatnonzero(arr) * tick_ms).tolist()}
    return out
