"""The programmer's corrections to a recording: checked from the page, kept beside it.

A recording ``REC.jsonl`` keeps its corrections in ``REC.corrections.json`` (a JSON
array of ``{"from_ms", "to_ms", "state"}``), written atomically by
:func:`sortsketch.repair.corrections.save_corrections`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sortsketch.repair.corrections import Correction, load_corrections, save_corrections
from sortsketch.review.errors import ReviewRequestError

CORRECTIONS_SUFFIX = ".corrections.json"
"""What a recording's corrections file adds to its stem."""


def corrections_path(recording: Path) -> Path:
    """``REC.corrections.json`` next to ``REC.jsonl``."""
    return recording.with_name(recording.stem + CORRECTIONS_SUFFIX)


def read_corrections(recording: Path) -> list[Correction]:
    """The corrections saved for a recording (``[]`` if it has no corrections file)."""
    path = corrections_path(recording)
    return load_corrections(path) if path.exists() else []


def write_corrections(recording: Path, corrections: Sequence[Correction]) -> Path:
    """Save a recording's corrections atomically; the file written."""
    path = corrections_path(recording)
    save_corrections(path, corrections)
    return path


def as_json(corrections: Sequence[Correction]) -> list[dict[str, Any]]:
    """Corrections as the page reads them: ``[{"from_ms", "to_ms", "state"}]``."""
    return [vars(c) for c in corrections]


def parse_corrections(data: Any, states: Sequence[str]) -> list[Correction]:
    """Corrections sent by the page (``[{"from_ms", "to_ms", "state"}]``), checked.

    Raises:
        ReviewRequestError: not a list, an item with missing/unknown keys, a
            non-number time, ``from_ms > to_ms``, or a state the program lacks.
    """
    if not isinstance(data, list):
        raise ReviewRequestError("corrections must be a JSON array of {from_ms, to_ms, state}")
    out = []
    for i, item in enumerate(data):
        if not isinstance(item, dict) or set(item) != {"from_ms", "to_ms", "state"}:
            raise ReviewRequestError(
                f"correction {i}: expected an object with exactly from_ms, to_ms and state"
            )
        lo, hi, state = item["from_ms"], item["to_ms"], item["state"]
        for key, v in (("from_ms", lo), ("to_ms", hi)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ReviewRequestError(f"correction {i}: '{key}' must be a finite number")
        if lo > hi:
            raise ReviewRequestError(f"correction {i}: from_ms ({lo}) is after to_ms ({hi})")
        if state not in states:
            raise ReviewRequestError(
                f"correction {i}: unknown state {state!r} (states: {', '.join(states)})"
            )
        out.append(Correction(float(lo), float(hi), state))
    return out
