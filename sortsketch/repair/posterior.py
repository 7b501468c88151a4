"""Saved posteriors: continue Bayesian repair in a later session.

A posterior file is a numpy ``.npz`` archive holding the probabilities over the
grid and a JSON metadata record: the sketch's name and content hash, the grid
(hole names and values), and the history of updates. It is written to a
temporary file in the same folder, fsynced and renamed over the old one, so a
crash or Ctrl-C leaves either the old file or the new one, never a mix. Loading
checks the zip's CRCs, the array's shape and sum, and that the sketch and grid
match the program it is loaded for; any mismatch is a clear error.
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
from sortsketch.engine.vectorized import HoleGrid
from sortsketch.errors import SortsketchError
from sortsketch.language import Program

FORMAT = "sortsketch-posterior"
VERSION = 1


@dataclass
class Posterior:
    """Probabilities over a program's hole grid, with where they came from."""

    program: str
    sketch_hash: str
    grid: HoleGrid
    probs: np.ndarray  # (N,)
    history: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def prior_of(cls, program: Program, probs: np.ndarray) -> Posterior:
        return cls(program.name, program.content_hash, HoleGrid.of(program), probs)

    def map_index(self) -> int:
        return int(np.argmax(self.probs))

    def map_holes(self) -> dict[str, Any]:
        return self.grid.point(self.map_index())

    def marginal(self, name: str) -> np.ndarray:
        """The posterior marginal of one hole, shape ``(len(values),)``."""
        axis = self.grid.names.index(name)
        joint = self.probs.reshape(self.grid.shape)
        others = tuple(i for i in range(joint.ndim) if i != axis)
        return joint.sum(axis=others)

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


def _meta(p: Posterior) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "program": p.program,
        "sketch_hash": p.sketch_hash,
        "holes": [{"name": n, "values": list(v)} for n, v in zip(p.grid.names, p.grid.values, strict=True)],
        "history": p.history,
    }


def save_posterior(path: str | os.PathLike[str], posterior: Posterior) -> None:
    """Write atomically (see :mod:`sortsketch.atomic`)."""
    buffer = io.BytesIO()
    np.savez(
        buffer,
        probs=posterior.probs.astype(np.float64),
        meta=np.frombuffer(json.dumps(_meta(posterior)).encode(), dtype=np.uint8),
    )
    write_bytes_atomic(path, buffer.getvalue())


def load_posterior(path: str | os.PathLike[str]) -> Posterior:
    """Read a posterior file; :class:`SortsketchError` if it is missing, corrupt or truncated."""
    name = os.fspath(path)
    try:
        with np.load(name, allow_pickle=False) as data:
            probs = np.array(data["probs"], dtype=np.float64)
            meta = json.loads(bytes(data["meta"]).decode())
    except FileNotFoundError:
        raise SortsketchError(f"{name}: no such posterior file") from None
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError, UnicodeDecodeError) as e:
        raise SortsketchError(f"{name}: not a readable posterior file (corrupt or truncated: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise SortsketchError(f"{name}: not a sortsketch posterior (version {VERSION})")
    try:
        grid = HoleGrid(
            tuple(str(h["name"]) for h in meta["holes"]),
            tuple(tuple(h["values"]) for h in meta["holes"]),
        )
        posterior = Posterior(
            str(meta["program"]), str(meta["sketch_hash"]), grid, probs, list(meta["history"])
        )
    except (KeyError, TypeError) as e:
        raise SortsketchError(f"{name}: posterior metadata is incomplete ({e})") from None
    if probs.shape != (grid.size,) or not np.isfinite(probs).all() or (probs < 0).any():
        raise SortsketchError(f"{name}: posterior has {probs.shape} values for a grid of {grid.size}")
    if not abs(float(probs.sum()) - 1.0) < 1e-6:
        raise SortsketchError(f"{name}: posterior probabilities sum to {probs.sum():g}, not 1")
    return posterior
