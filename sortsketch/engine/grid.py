"""The hole grid the vectorized engine enumerates, and its order.

Grid points are numbered in C order: holes in declaration order, each hole's
values in grid order, the last hole varying fastest. Ties in repair go to the
first grid point in this order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sortsketch.language import ast
from sortsketch.language.program import Program


@dataclass(frozen=True)
class HoleGrid:
    """The grid the engine enumerates: per hole (declaration order) its values."""

    names: tuple[str, ...]
    values: tuple[tuple[ast.Value, ...], ...]

    @classmethod
    def of(cls, program: Program) -> HoleGrid:
        """The program's own grid: every hole's declared values."""
        return cls(tuple(h.name for h in program.holes), tuple(h.grid for h in program.holes))

    @property
    def shape(self) -> tuple[int, ...]:
        """Values per hole, in declaration order."""
        return tuple(len(v) for v in self.values)

    @property
    def size(self) -> int:
        """The number of grid points."""
        return math.prod(self.shape)

    def point(self, index: int) -> dict[str, ast.Value]:
        """The hole values of grid point ``index``."""
        if not 0 <= index < self.size:
            raise IndexError(f"grid point {index} outside 0..{self.size - 1}")
        coords = np.unravel_index(index, self.shape) if self.names else ()
        return {n: v[int(i)] for n, v, i in zip(self.names, self.values, coords, strict=True)}

    def index_of(self, holes: Mapping[str, ast.Value]) -> int | None:
        """The grid index of an assignment, or None if a value is not a grid point."""
        coords = []
        for n, vals in zip(self.names, self.values, strict=True):
            try:
                coords.append(vals.index(holes[n]))
            except ValueError:
                return None
        return int(np.ravel_multi_index(coords, self.shape)) if coords else 0
