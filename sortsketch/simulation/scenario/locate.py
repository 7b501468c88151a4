"""Locating a problem in scenario text: the line of a table or key path.

:mod:`tomllib` gives no positions for values, so the line is found by a scan of
the text that follows ``[table]`` headers and ``key =`` lines.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

__all__ = ["line_of"]


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-.\"' ]+?)\s*=")


def _split_key(text: str) -> tuple[str, ...]:
    return tuple(part.strip().strip("\"'") for part in text.split("."))


def line_of(text: str, path: Sequence[str]) -> int | None:
    """The line of ``path`` (a table or key) in TOML ``text``: the best match of a scan
    that follows ``[table]`` headers and ``key =`` lines (inline tables: their key's line)."""
    best, best_len = None, 0
    table: tuple[str, ...] = ()
    target = tuple(path)
    for number, line in enumerate(text.splitlines(), start=1):
        header = _HEADER.match(line)
        if header:
            table = _split_key(header.group(1))
            full = table
        else:
            key = _KEY.match(line)
            if not key:
                continue
            full = table + _split_key(key.group(1))
        common = 0
        for a, b in zip(full, target, strict=False):
            if a != b:
                break
            common += 1
        if common == len(full) and common > best_len:
            best, best_len = number, common
    return best
