"""The posterior past enumeration: a factorized form plus weighted particles.

A grid of 10^21 points has no dense posterior. Past the exhaustive budget,
Bayesian repair (see :mod:`sortsketch.repair.scalable`) keeps instead:

- **factors**: per hole, a distribution over its grid values, shape
  ``(k_h,)``: the exact conditional posterior of that hole with every other
  hole at the chosen point (what the last coordinate sweep computed). Their
  product is the prior of the next session (a mean-field approximation of the
  true posterior, which is prior x every trace's overlap), and each factor is
  the per-hole marginal the review page shows;
- **particles**: the distinct local optima the search found, shape
  ``(M, H)`` grid coordinates (the chosen point first), with normalized
  weights ``(M,)`` proportional to their posterior scores. The next session
  starts its search from them, so what one session found is not lost.

The file is an ``.npz`` archive like a dense posterior's (members
``factors``, ``particles``, ``weights`` and a JSON ``meta`` record with the
sketch's name and content hash, the grid and the history), written atomically
(:func:`sortsketch.atomic.write_bytes_atomic`) and read within
:mod:`sortsketch.limits`: every member's header is checked before it is
read, every factor must be finite, non-negative and sum to 1, every particle
must lie on the grid. :meth:`FactorPosterior.check_for` refuses it for another
sketch.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sortsketch.atomic import write_bytes_atomic
from sortsketch.engine.grid import HoleGrid
from sortsketch.errors import SortsketchError
from sortsketch.language import Program
from sortsketch.limits import (
    MAX_GRID_POINTS,
)
from sortsketch.repair.posterior import (
    FEEDBACK_ERROR_DEFAULT,
    FORGET_DEFAULT,
    _bad,
    _field,
    _file_bytes,
    _grid,
    _read_archive,
    settings_of,
)

FORMAT = "sortsketch-factored-posterior"
VERSION = 1

MAX_PARTICLES = 10_000
"""Most particles a file may hold."""


@dataclass
class FactorPosterior:
    """A posterior over a grid too large to enumerate: per-hole factors and particles.

    Attributes:
        program, sketch_hash: the sketch it belongs to.
        grid: the hole grid (names and values, declaration order).
        factors: per hole, shape ``(k_h,)``, summing to 1.
        particles: shape ``(M, H)``, grid coordinates, the chosen point first.
        weights: shape ``(M,)``, summing to 1.
        history: one entry per update, as for a dense posterior.
    """

    program: str
    sketch_hash: str
    grid: HoleGrid
    factors: list[np.ndarray]
    particles: np.ndarray
    weights: np.ndarray
    history: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, float] = field(default_factory=dict)
    """As a dense posterior's (:attr:`sortsketch.repair.posterior.Posterior.settings`)."""

    @classmethod
    def prior_of(cls, program: Program) -> FactorPosterior:
        """The holes' own priors as factors, with the initial holes as the one particle."""
        grid = HoleGrid.of(program)
        init = program.initial_holes()
        point = [h.grid.index(init[h.name]) if init[h.name] in h.grid else 0 for h in program.holes]
        return cls(
            program.name, program.content_hash, grid,
            [np.asarray(h.prior, dtype=np.float64) for h in program.holes],
            np.array([point], dtype=np.int64).reshape(1, len(program.holes)), np.ones(1),
        )

    def marginal(self, name: str) -> np.ndarray:
        """The factor of one hole, shape ``(k_h,)``."""
        return self.factors[self.grid.names.index(name)]

    def map_holes(self) -> dict[str, Any]:
        """The holes of the first particle (the point the last repair chose)."""
        return {
            n: vals[int(i)]
            for n, vals, i in zip(self.grid.names, self.grid.values, self.particles[0], strict=True)
        }

    def check_for(self, program: Program, path: str) -> None:
        """Raise if this posterior was made for another sketch or grid."""
        if self.sketch_hash != program.content_hash:
            raise SortsketchError(
                f"{path}: this posterior was made for another version of the sketch "
                f"(program '{self.program}', hash {self.sketch_hash[:12]}; "
                f"'{program.name}' has hash {program.content_hash[:12]})"
            )
        if self.grid != HoleGrid.of(program):
            raise SortsketchError(f"{path}: this posterior's hole grid differs from the sketch's")

    @property
    def forget(self) -> float:
        """The forgetting factor λ the last update used (1 when it did not say)."""
        return float(self.settings.get("forget", FORGET_DEFAULT))

    @property
    def feedback_error(self) -> float:
        """The feedback-error rate ε the last update used (0 when it did not say)."""
        return float(self.settings.get("feedback_error", FEEDBACK_ERROR_DEFAULT))

    def dense(self) -> np.ndarray:
        """The product of the factors over the whole grid, shape ``(N,)``: only for grids
        small enough to enumerate (the caller checks)."""
        probs = np.ones(1)
        for f in self.factors:
            probs = np.multiply.outer(probs, f).reshape(-1)
        return probs / probs.sum()


def is_factored(data: bytes) -> bool:
    """Whether an archive's bytes hold a factored posterior (it has a ``factors`` member)."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            return "factors.npy" in archive.namelist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError):
        return False


def save_factored(path: str | os.PathLike[str], posterior: FactorPosterior) -> None:
    """Write atomically (see :mod:`sortsketch.atomic`); only over a regular file."""
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "program": posterior.program,
        "sketch_hash": posterior.sketch_hash,
        "holes": [
            {"name": n, "values": list(v)}
            for n, v in zip(posterior.grid.names, posterior.grid.values, strict=True)
        ],
        "history": posterior.history,
        "settings": dict(posterior.settings),
    }
    buffer = io.BytesIO()
    np.savez(
        buffer,
        factors=np.concatenate([np.asarray(f, dtype=np.float64) for f in posterior.factors])
        if posterior.factors else np.zeros(0),
        particles=np.asarray(posterior.particles, dtype=np.int64).reshape(-1),
        weights=np.asarray(posterior.weights, dtype=np.float64),
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
    )
    write_bytes_atomic(path, buffer.getvalue())


def load_factored(path: str | os.PathLike[str], data: bytes | None = None) -> FactorPosterior:
    """Read a factored posterior file, validating everything before trusting it.

    Raises:
        SortsketchError: missing, not a regular file, corrupt, truncated or invalid.
    """
    name = os.fspath(path)
    arrays, meta = _read_archive(name, _file_bytes(name, data), {
        "factors": ("f", MAX_GRID_POINTS),
        "particles": ("i", MAX_GRID_POINTS),
        "weights": ("f", MAX_PARTICLES),
    })
    factors, particles, weights = arrays["factors"], arrays["particles"], arrays["weights"]
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise SortsketchError(f"{name}: not a sortsketch factored posterior (version {VERSION})")
    grid = _grid(name, meta)
    shape = grid.shape
    if factors.shape != (sum(shape),):
        raise _bad(name, f"{factors.size} factor values for holes of {sum(shape)} grid values")
    split = np.split(factors.astype(np.float64), np.cumsum(shape)[:-1]) if shape else []
    for hole, f in zip(grid.names, split, strict=True):
        _check_distribution(name, f"the factor of hole '{hole}'", f)
    n_holes = len(shape)
    m = int(weights.size)
    if m < 1 or particles.size != m * n_holes:
        raise _bad(name, f"{particles.size} particle coordinates for {m} weights of {n_holes} holes")
    coords = particles.astype(np.int64).reshape(m, n_holes)
    if n_holes and ((coords < 0) | (coords >= np.array(shape))).any():
        raise _bad(name, "a particle lies outside the hole grid")
    _check_distribution(name, "the particle weights", weights.astype(np.float64))
    return FactorPosterior(
        _field(name, meta, "program", str),
        _field(name, meta, "sketch_hash", str),
        grid,
        split,
        coords,
        weights.astype(np.float64),
        _field(name, meta, "history", list),
        settings_of(name, meta),
    )


def _check_distribution(name: str, what: str, p: np.ndarray) -> None:
    if not np.isfinite(p).all() or (p < 0).any():
        raise SortsketchError(f"{name}: {what} has NaN, infinite or negative values")
    total = float(p.sum())
    if not abs(total - 1.0) < 1e-6:
        raise SortsketchError(f"{name}: {what} sums to {total:g}, not 1")
