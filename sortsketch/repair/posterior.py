"""Saved posteriors: continue Bayesian repair in a later session.

A posterior file is a numpy ``.npz`` archive holding the probabilities over the
grid and a JSON metadata record: the sketch's name and content hash, the grid
(hole names and values), and the history of updates. It is written to a
temporary file in the same folder, fsynced and renamed over the old one, so a
crash or Ctrl-C leaves either the old file or the new one, never a mix. Loading
checks the archive's members' headers before reading them (dtype, shape, size),
the zip's CRCs, the probabilities (finite, non-negative, summing to 1, one per
grid point), and that the sketch and grid match the program it is loaded for;
any mismatch is a clear error. :func:`update_posterior` is the locked
read-modify-write for processes sharing one file.

The metadata also keeps the **settings** the posterior was updated with (the
forgetting factor λ and the feedback-error rate ε, see :func:`forgotten` and
:mod:`sortsketch.repair.robust`), so a later session continues as the last one did;
a file without them (written before they existed) reads as the defaults,
λ = 1 and ε = 0, which are the paper's IterativeBayesRepair.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sortsketch.atomic import check_replaceable, locked, write_bytes_atomic
from sortsketch.engine.vectorized import HoleGrid
from sortsketch.errors import SortsketchError, UsageError
from sortsketch.language import Program
from sortsketch.limits import (
    MAX_FILE_BYTES,
    MAX_GRID_POINTS,
    MAX_META_BYTES,
    JsonError,
    parse_json,
    read_input_bytes,
)

if TYPE_CHECKING:
    from sortsketch.repair.particles import FactorPosterior

FORMAT = "sortsketch-posterior"
VERSION = 1

FORGET_DEFAULT = 1.0
"""λ = 1: nothing is forgotten, the posterior is the next prior (paper Alg. 3)."""

FEEDBACK_ERROR_DEFAULT = 0.0
"""ε = 0: every tap is taken as the user meant it (paper Eq. 3)."""

SETTINGS = ("forget", "feedback_error", "expected_sharpness")
"""The settings a posterior file records (``meta["settings"]``)."""


def check_forget(forget: float) -> float:
    """``forget`` if it is a forgetting factor λ in [0, 1], else :class:`UsageError`."""
    if isinstance(forget, bool) or not isinstance(forget, int | float) or not 0 <= forget <= 1:
        raise UsageError(f"the forgetting factor must be a number from 0 to 1, not {forget!r}")
    return float(forget)


def check_feedback_error(feedback_error: float) -> float:
    """``feedback_error`` if it is an error rate ε in [0, 1), else :class:`UsageError`."""
    if (
        isinstance(feedback_error, bool)
        or not isinstance(feedback_error, int | float)
        or not 0 <= feedback_error < 1
    ):
        raise UsageError(
            f"the feedback-error rate must be a number from 0 to below 1, not {feedback_error!r}"
        )
    return float(feedback_error)


def forgotten(probs: np.ndarray, base: np.ndarray, forget: float) -> np.ndarray:
    """Stabilized forgetting: ``probs^λ · base^(1-λ)``, normalized, shape ``(N,)``.

    Before each update the old posterior ``probs`` is flattened towards the
    sketch's own prior ``base`` (both shape ``(N,)``): λ = 1 keeps it as it is
    (the paper), λ = 0 forgets every past trace, and in between the evidence of
    a trace ``k`` updates ago counts ``λ^k`` times (its log-likelihood is
    scaled by ``λ^k``), so a changed room is not outvoted by the old one.
    A point either distribution rules out (probability 0) stays ruled out,
    except that λ = 0 returns ``base`` itself.

    Raises:
        UsageError: λ outside [0, 1], or the shapes differ.
    """
    lam = check_forget(forget)
    if probs.shape != base.shape:
        raise UsageError(f"forgetting: {probs.shape[0]} probabilities for a prior of {base.shape[0]}")
    if lam == 1.0:
        return probs
    if lam == 0.0:
        return base / base.sum()
    alive = (probs > 0) & (base > 0)
    log = np.full(probs.shape, -np.inf)
    log[alive] = lam * np.log(probs[alive]) + (1 - lam) * np.log(base[alive])
    if not alive.any():
        return probs
    out = np.exp(log - log[alive].max())
    return out / out.sum()


@dataclass
class Posterior:
    """Probabilities over a program's hole grid, with where they came from."""

    program: str
    sketch_hash: str
    grid: HoleGrid
    probs: np.ndarray  # (N,)
    history: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, float] = field(default_factory=dict)
    """``forget``, ``feedback_error`` and ``expected_sharpness`` as the last update used
    them (absent: the default; ``expected_sharpness`` present: the update's holes were
    chosen by expected overlap, :mod:`sortsketch.repair.decision`)."""

    @classmethod
    def prior_of(cls, program: Program, probs: np.ndarray) -> Posterior:
        """The posterior before any evidence: ``probs`` over ``program``'s grid, no history."""
        return cls(program.name, program.content_hash, HoleGrid.of(program), probs)

    def map_index(self) -> int:
        """The most probable grid point (the first in grid order on a tie)."""
        return int(np.argmax(self.probs))

    def map_holes(self) -> dict[str, Any]:
        """The holes of :meth:`map_index`."""
        return self.grid.point(self.map_index())

    @property
    def forget(self) -> float:
        """The forgetting factor λ the last update used (1 when it did not say)."""
        return float(self.settings.get("forget", FORGET_DEFAULT))

    @property
    def feedback_error(self) -> float:
        """The feedback-error rate ε the last update used (0 when it did not say)."""
        return float(self.settings.get("feedback_error", FEEDBACK_ERROR_DEFAULT))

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
        "settings": dict(p.settings),
    }


def save_posterior(path: str | os.PathLike[str], posterior: Posterior | FactorPosterior) -> None:
    """Write atomically (see :mod:`sortsketch.atomic`); only over a regular file.

    A factored posterior (a grid past enumeration) is written in its own format
    (:func:`sortsketch.repair.particles.save_factored`), so every caller saves
    whatever the pipeline returned.

    Raises:
        SortsketchError: the target is a directory, FIFO, device or link, its
            folder is missing, or the write fails (the old file is intact).
    """
    from sortsketch.repair import particles  # it imports this module's readers

    if isinstance(posterior, particles.FactorPosterior):
        particles.save_factored(path, posterior)
        return
    buffer = io.BytesIO()
    np.savez(
        buffer,
        probs=posterior.probs.astype(np.float64),
        meta=np.frombuffer(json.dumps(_meta(posterior)).encode(), dtype=np.uint8),
    )
    write_bytes_atomic(path, buffer.getvalue())


def update_posterior(
    path: str | os.PathLike[str], update: Callable[[Posterior | None], Posterior]
) -> Posterior:
    """Read-modify-write the posterior file ``path`` under a lock; return what was saved.

    Takes :func:`sortsketch.atomic.locked` on ``path``, loads the current
    posterior (None if the file does not exist yet), saves ``update(current)``
    atomically and releases the lock. Two processes updating one file this way
    compose: the second sees the first's result (its ``history`` included),
    so no update is lost, as it would be if both loaded, then both saved.

    ``update`` runs while the lock is held: do the slow part (the repair
    itself) inside it only if it depends on the current posterior.

    Raises:
        SortsketchError: the file exists but is not a valid posterior, or
            cannot be written; nothing is saved then.
    """
    name = os.fspath(path)
    check_replaceable(name)  # before the lock's sidecar file is made beside it
    with locked(name):
        current = load_posterior(name) if os.path.lexists(name) else None
        new = update(current)
        save_posterior(name, new)
    return new


def _bad(name: str, reason: str) -> SortsketchError:
    return SortsketchError(f"{name}: not a readable posterior file ({reason})")


def _file_bytes(name: str, data: bytes | None) -> bytes:
    """``data``, or the posterior file's bytes read within the limits."""
    if data is not None:
        return data
    if not os.path.lexists(name):
        raise SortsketchError(f"{name}: no such posterior file")
    return read_input_bytes(name, "posterior file", MAX_FILE_BYTES)


def _read_archive(
    name: str, data: bytes, members: dict[str, tuple[str, int]]
) -> tuple[dict[str, np.ndarray], Any]:
    """The named array members of a posterior archive, each checked by :func:`_member`
    (``{member: (dtype kind, size limit)}``), and its parsed ``meta`` record."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            arrays = {key: _member(name, archive, key, kind, limit)
                      for key, (kind, limit) in members.items()}
            meta_bytes = _member(name, archive, "meta", "u", MAX_META_BYTES)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError,
            NotImplementedError, RuntimeError) as e:
        raise _bad(name, f"corrupt or truncated: {e}") from None
    try:
        meta = parse_json(meta_bytes.astype(np.uint8).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, JsonError) as e:
        raise _bad(name, f"its metadata is not valid JSON: {e}") from None
    return arrays, meta


def load_posterior(path: str | os.PathLike[str], data: bytes | None = None) -> Posterior:
    """Read a posterior file, validating everything before trusting it.

    The file must be an ``.npz`` archive (a renamed ``.npy`` is named as
    such) of at most :data:`MAX_FILE_BYTES`; each member's ``.npy`` header is
    read first, so a declared shape of 10^11 values, a complex, object or
    structured dtype or a size that disagrees with the member is refused
    before any allocation; the zip's CRCs are checked; the probabilities must
    be finite, non-negative and sum to 1, one per grid point.

    ``data``, when given, is the file's content already read (within the
    limits, by :func:`~sortsketch.limits.read_input_bytes`); ``path`` then only
    names it in messages.

    Raises:
        SortsketchError: missing, not a regular file, corrupt, truncated or
            invalid, with the reason.
    """
    name = os.fspath(path)
    data = _file_bytes(name, data)
    if data.startswith(b"\x93NUMPY"):
        raise _bad(name, "a single .npy array, not an .npz archive: was a .npy file renamed?")
    arrays, meta = _read_archive(name, data, {"probs": ("f", MAX_GRID_POINTS)})
    probs = arrays["probs"]
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise SortsketchError(f"{name}: not a sortsketch posterior (version {VERSION})")
    posterior = Posterior(
        _field(name, meta, "program", str),
        _field(name, meta, "sketch_hash", str),
        _grid(name, meta),
        probs.astype(np.float64),
        _field(name, meta, "history", list),
        settings_of(name, meta),
    )
    _check_probs(name, posterior.probs, posterior.grid.size)
    return posterior


def settings_of(name: str, meta: dict[str, Any]) -> dict[str, float]:
    """A posterior file's recorded settings (see :data:`SETTINGS`); ``{}`` for a file
    written before they were recorded.

    Raises:
        SortsketchError: ``settings`` is not an object of known names with values in
            range (λ in [0, 1], ε in [0, 1)).
    """
    raw = meta.get("settings", {})
    if not isinstance(raw, dict):
        raise SortsketchError(f"{name}: posterior metadata is incomplete ('settings' is not an object)")
    from sortsketch.repair.decision import check_sharpness

    checks = {"forget": check_forget, "feedback_error": check_feedback_error,
              "expected_sharpness": check_sharpness}
    out: dict[str, float] = {}
    for key, value in raw.items():
        if key not in checks:
            raise SortsketchError(
                f"{name}: posterior setting '{key}' is unknown (known: {', '.join(SETTINGS)})"
            )
        try:
            out[key] = checks[key](value)
        except UsageError:
            raise SortsketchError(
                f"{name}: posterior setting '{key}' is {value!r}, out of range"
            ) from None
    return out


def _member(name: str, archive: zipfile.ZipFile, key: str, kind: str, max_size: int) -> np.ndarray:
    """Array ``key`` of the archive, its header checked before its data is read.

    ``kind`` is the numpy dtype kind wanted ("f" real floats, "u" bytes);
    the array must be 1-D, hold at most ``max_size`` values, and its declared
    size must match the member's length exactly.
    """
    try:
        info = archive.getinfo(f"{key}.npy")
    except KeyError:
        raise _bad(name, f"corrupt or truncated: no '{key}' array in the archive") from None
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        readers = {
            (1, 0): np.lib.format.read_array_header_1_0,
            (2, 0): np.lib.format.read_array_header_2_0,
        }
        what = f"'{key}'"
        if version not in readers:
            raise _bad(name, f"{what} is in .npy format version {version[0]}.{version[1]}")
        shape, _, dtype = readers[version](member, max_header_size=10_000)
        header_bytes = member.tell()
        if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
            raise _bad(name, f"{what} has the dtype {dtype}, not plain numbers")
        if dtype.kind == "c" and kind == "f":
            raise _bad(name, f"{what} holds complex numbers ({dtype}); probabilities are real")
        if (dtype.kind != kind and not (kind == "f" and dtype.kind in "iu")) or (
            kind == "u" and dtype.itemsize != 1
        ):
            raise _bad(name, f"{what} has the dtype {dtype}")
        if len(shape) != 1:
            raise _bad(name, f"{what} has the shape {shape}; expected one axis")
        count = int(shape[0])
        if count > max_size:
            raise _bad(name, f"{what} declares {count} values; at most {max_size} are read")
        if header_bytes + count * dtype.itemsize != info.file_size:
            raise _bad(
                name,
                f"corrupt or truncated: {what} declares {count} values of {dtype.itemsize} bytes "
                f"in a member of {info.file_size - header_bytes}",
            )
        raw = member.read()  # the zip checks the CRC at the end of the member
    return np.frombuffer(raw, dtype=dtype)


def _field(name: str, meta: dict[str, Any], key: str, kind: type) -> Any:
    value = meta.get(key)
    if not isinstance(value, kind):
        raise SortsketchError(
            f"{name}: posterior metadata is incomplete ('{key}' is not a {kind.__name__})"
        )
    return value


def _grid(name: str, meta: dict[str, Any]) -> HoleGrid:
    holes = _field(name, meta, "holes", list)
    names: list[str] = []
    values: list[tuple[Any, ...]] = []
    for k, hole in enumerate(holes):
        if (
            not isinstance(hole, dict)
            or not isinstance(hole.get("name"), str)
            or not isinstance(hole.get("values"), list)
            or not all(isinstance(v, bool | int | float | str) for v in hole["values"])
        ):
            raise SortsketchError(
                f"{name}: posterior metadata is incomplete (hole {k} is not "
                f'{{"name": string, "values": [numbers, booleans or strings]}})'
            )
        names.append(hole["name"])
        values.append(tuple(hole["values"]))
    return HoleGrid(tuple(names), tuple(values))


def _check_probs(name: str, probs: np.ndarray, grid_size: int) -> None:
    """Probabilities: one per grid point, finite, non-negative, summing to 1."""
    if probs.shape != (grid_size,):
        raise SortsketchError(
            f"{name}: posterior has {probs.size} values for a grid of {grid_size} points"
        )
    for mask, what in (
        (np.isnan(probs), "NaN"),
        (np.isinf(probs), "infinite"),
        (probs < 0, "negative"),
    ):
        bad = int(np.count_nonzero(mask))
        if bad:
            first = int(np.flatnonzero(mask)[0])
            raise SortsketchError(
                f"{name}: posterior has {what} probabilities ({bad} of {probs.size}, "
                f"the first at point {first})"
            )
    total = float(probs.sum())
    if total == 0:
        raise SortsketchError(f"{name}: posterior probabilities are all 0")
    if not abs(total - 1.0) < 1e-6:
        raise SortsketchError(f"{name}: posterior probabilities sum to {total:g}, not 1")
