"""The recordings under review: found once at start-up, then known by name only.

Each recording is known by a short *name* (its file name; a clash gets ``-2``,
``-3``, ...); the page asks for recordings by name, so no request can reach a file
that was not listed at start-up. For a recording this module also finds its
sketch, its trace, the holes it ran with and the evidence repair sees in it.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sortsketch.behaviour.folder import Behaviour, open_behaviour
from sortsketch.errors import SortsketchError
from sortsketch.language import Program, load
from sortsketch.repair.corrections import Correction
from sortsketch.repair.evidence import Evidence, evidence_of
from sortsketch.review.corrections import read_corrections
from sortsketch.review.errors import NotFoundError, ReviewRequestError
from sortsketch.sketches import load_program_name, resolve_program_name
from sortsketch.traces import Trace, load_trace, read_recording


def behaviour_folder(path: str | Path) -> Behaviour | None:
    """``path`` as a behaviour folder, else None.

    A behaviour folder holds a ``recordings/`` folder and its sketch; a plain
    folder of recordings is reviewed as before.

    Raises:
        SortsketchError: a folder with ``recordings/`` but no ``.sks``, or several.
    """
    folder = Path(path)
    if not (folder / "recordings").is_dir():
        return None
    return open_behaviour(folder)


@dataclass
class Entry:
    """One recording under review: the name the page uses and the file it stands for."""

    name: str
    path: Path



def natural_key(name: str) -> list[tuple[int, int | str]]:
    """Sort key that reads runs of digits as numbers, so ``iter2`` lists before ``iter10``
    (a session's order, which the page's Bayes repair counts its recordings in)."""
    return [(0, int(part)) if part.isdigit() else (1, part)
            for part in re.split(r"(\d+)", name) if part]

class Recordings:
    """The recordings found in the paths given, and the sketches they are read with.

    Args:
        paths: recording files (``.jsonl``) and/or folders holding them.
        sketch: a sketch (bundled name or path) for every recording, instead of
            each recording header's ``"program"``.
        out_dir: the output folder; default the folder of the first recording,
            or the first folder given (set by :meth:`scan`).

    The constructor only stores configuration; :meth:`scan` reads the folders.
    """

    def __init__(
        self, paths: Sequence[str | Path], sketch: str | None = None,
        out_dir: str | Path | None = None,
    ):
        """Store the configuration; nothing is read until :meth:`scan`."""
        self.paths = [Path(p) for p in paths]
        self.sketch = sketch
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.entries: dict[str, Entry] = {}
        self._programs: dict[tuple[str, object], Program] = {}

    def scan(self) -> None:
        """Find the recordings. Symlinks in a folder that lead outside it are skipped.

        Raises:
            SortsketchError: a path does not exist or is not a recording.
        """
        self.entries = {}
        for p in self.paths:
            if p.is_dir():
                root = p.resolve()
                for f in sorted(p.glob("*.jsonl"), key=lambda f: natural_key(f.name)):
                    real = f.resolve()
                    if real.parent != root or not real.is_file():
                        continue
                    self._add(f.name, real)
                if self.out_dir is None:
                    self.out_dir = root
            elif p.is_file():
                if p.suffix != ".jsonl":
                    raise SortsketchError(f"{p}: not a .jsonl recording")
                self._add(p.name, p.resolve())
                if self.out_dir is None:
                    self.out_dir = p.resolve().parent
            else:
                raise SortsketchError(f"{p}: no such recording or folder")
        if self.out_dir is None:
            self.out_dir = Path.cwd()

    def _add(self, name: str, path: Path) -> None:
        if name in self.entries and self.entries[name].path != path:
            stem, n = Path(name).stem, 2
            while f"{stem}-{n}.jsonl" in self.entries:
                n += 1
            name = f"{stem}-{n}.jsonl"
        self.entries[name] = Entry(name, path)

    def entry(self, name: str) -> Entry:
        """The recording called ``name``; :class:`NotFoundError` for any other string."""
        found = self.entries.get(name)
        if found is None:
            raise NotFoundError(f"no recording named {name!r} in this review session")
        return found

    def program_for(self, entry: Entry) -> Program:
        """The sketch of a recording, parsed once.

        ``--sketch``, else the one its header names: a bundled sketch or a
        ``NAME.sks`` beside it, never a path (see
        :func:`sortsketch.sketches.resolve_program_name`).

        Raises:
            ReviewRequestError: the header names no program, or one that cannot be loaded.
        """
        if self.sketch is not None:
            key: tuple[str, object] = ("sketch", self.sketch)
            if key not in self._programs:
                self._programs[key] = load(self.sketch)
            return self._programs[key]
        name = read_recording(entry.path).header.get("program")
        if not name:
            raise ReviewRequestError(
                f"{entry.name}: the header names no program; start the review with --sketch"
            )
        try:
            key = (str(entry.path.parent), str(resolve_program_name(name, entry.path.parent)))
        except SortsketchError as e:
            raise ReviewRequestError(f"{entry.name}: {e}") from None
        if key not in self._programs:
            try:
                self._programs[key] = load_program_name(name, entry.path.parent)
            except SortsketchError as e:
                raise ReviewRequestError(f"{entry.name}: {e}") from None
        return self._programs[key]


def trace_of(entry: Entry, program: Program) -> Trace:
    """A recording's inputs and states, sampled on its sketch's ticks."""
    return load_trace(entry.path, program.inputs, program.tick_ms)


def recorded_holes(program: Program, trace: Trace) -> dict[str, Any]:
    """The holes the recording ran with (read leniently: what ran, even off the grid)."""
    recorded = (trace.header or {}).get("holes")
    return program.bind_recorded(recorded if isinstance(recorded, dict) else {})


def evidence(
    entry: Entry, program: Program, window_ms: float,
    corrections: Sequence[Correction] | None = None,
) -> Evidence:
    """The recording as repair sees it.

    Recorded states, the corrected target, taps removed from the scoring inputs
    (see :mod:`sortsketch.repair.evidence`).

    Args:
        entry: the recording.
        program: its sketch.
        window_ms: the implicit-correction window.
        corrections: the programmer's corrections; default those saved beside it.
    """
    trace = trace_of(entry, program)
    return evidence_of(
        program,
        trace.inputs,
        trace.n_ticks,
        label=entry.name,
        states=trace.states,
        holes=recorded_holes(program, trace),
        window_ms=window_ms,
        corrections=read_corrections(entry.path) if corrections is None else corrections,
    )
