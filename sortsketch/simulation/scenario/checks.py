"""The checks every scenario reader shares: one value or table at a key path, or an error.

A problem raises :class:`BadKeyError` with the key path it is at;
:func:`~sortsketch.simulation.scenario.parse.parse_scenario` turns the path into
a line of the file (:mod:`sortsketch.simulation.scenario.locate`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from sortsketch.language import Program
from sortsketch.simulation.scenario.model import MAX_MS, Duration

__all__ = [
    "BadKeyError",
    "as_duration",
    "as_finite",
    "as_number",
    "as_probability",
    "as_state",
    "as_table",
    "check_keys",
    "name_list",
    "nearest",
    "shown",
]


class BadKeyError(Exception):
    """A problem at a key path of the scenario, located later
    (:func:`~sortsketch.simulation.scenario.locate.line_of`)."""

    def __init__(self, path: Sequence[str], message: str):
        super().__init__(message)
        self.path = tuple(path)
        self.message = message


def shown(value: Any) -> str:
    """``value`` as an error message quotes it: its repr, cut to 40 characters."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def name_list(names: Sequence[str]) -> str:
    """``names`` for a message: comma-separated, ``none`` when empty."""
    return ", ".join(names) or "none"


def as_table(path: Sequence[str], value: Any) -> dict[str, Any]:
    """``value`` if it is a table (a dict), else an error at ``path``."""
    if not isinstance(value, dict):
        raise BadKeyError(path, f"[{'.'.join(path)}] must be a table, not {shown(value)}")
    return value


def check_keys(path: Sequence[str], table: Mapping[str, Any], allowed: set[str]) -> None:
    """An error at the first key of ``table`` (at ``path``) not in ``allowed``."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        where = f"[{'.'.join(path)}]" if path else "the scenario"
        raise BadKeyError((*path, unknown[0]), f"unknown key '{unknown[0]}' in {where} "
                                        f"(keys: {', '.join(sorted(allowed))})")


def as_number(path: Sequence[str], value: Any, what: str) -> float:
    """``value`` as a float if it is a number (not a bool), else an error naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BadKeyError(path, f"{what} must be a number, not {shown(value)}")
    return float(value)


def as_finite(path: Sequence[str], value: Any, what: str) -> float:
    """:func:`as_number`, and finite."""
    number = as_number(path, value, what)
    if not math.isfinite(number):
        raise BadKeyError(path, f"{what} must be finite, not {number}")
    return number


def as_probability(path: Sequence[str], value: Any, what: str) -> float:
    """:func:`as_finite`, and in [0, 1]."""
    p = as_finite(path, value, what)
    if not 0 <= p <= 1:
        raise BadKeyError(path, f"{what} must be a probability in [0, 1], not {p:g}")
    return p


def as_duration(path: Sequence[str], value: Any, what: str = "a duration") -> Duration:
    """``MS`` or ``[LOW, HIGH]`` (ms, uniform), ``0 <= LOW <= HIGH <= 24 h``."""
    if isinstance(value, list):
        if len(value) != 2:
            raise BadKeyError(path, f"{what} must be MS or [LOW, HIGH], not a list of {len(value)}")
        low, high = (as_finite(path, v, what) for v in value)
    else:
        low = high = as_finite(path, value, what)
    if not 0 <= low <= high <= MAX_MS:
        raise BadKeyError(path, f"{what} must have 0 <= LOW <= HIGH <= 24 h, not [{low:g}, {high:g}]")
    return Duration(low, high)


def as_state(path: Sequence[str], value: Any, program: Program, what: str) -> str:
    """``value`` if it names a state of ``program``, else an error naming ``what``."""
    if not isinstance(value, str):
        raise BadKeyError(path, f"{what} must be a state name, not {shown(value)}")
    if value not in program.states:
        raise BadKeyError(path, f"{what} '{value}' is not a state of {program.name} "
                         f"({name_list(program.states)})")
    return value


def nearest(name: str, known: Sequence[str]) -> str | None:
    """The name in ``known`` closest to ``name`` (a typo's fix), if any is close."""
    import difflib

    found = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return found[0] if found else None
