"""The behaviour folder: one behaviour's sketch, scenario, recordings and learned holes.

Layout (``sortsketch new NAME`` writes it; ``docs/scenarios.md`` documents it)::

    NAME/
      NAME.sks         the sketch (the folder's one .sks file)
      scenario.toml    the simulated person for --user sim
      README.md        what to edit
      recordings/      every run and session interaction (JSONL)
      holes.json       the latest repaired holes, {"holes": {...}}, after every repair
      posterior.npz    the posterior over the holes, after every repair

``run``, ``session`` and ``review`` given the folder (instead of a sketch) read
the sketch and scenario from it, start from the latest holes (the posterior's
MAP if there is one, else ``holes.json``, else the sketch's initial holes),
record into ``recordings/`` and save the posterior and holes back. Every file
written here is written atomically (:mod:`sortsketch.atomic`). The folder is a
path the user gave; nothing in it (a recording's header, a scenario) names a
file to open.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sortsketch.errors import SortsketchError

__all__ = [
    "HOLES_FILE",
    "POSTERIOR_FILE",
    "RECORDINGS",
    "SCENARIO_FILE",
    "Behaviour",
    "Resolved",
    "create_behaviour",
    "open_behaviour",
    "resolve",
    "write_holes",
]

SCENARIO_FILE = "scenario.toml"
HOLES_FILE = "holes.json"
POSTERIOR_FILE = "posterior.npz"
RECORDINGS = "recordings"


@dataclass(frozen=True)
class Behaviour:
    """A behaviour folder's paths (which may not exist yet, except the sketch)."""

    folder: Path
    sketch: Path

    @property
    def name(self) -> str:
        """The behaviour's name: its sketch's file name without ``.sks``."""
        return self.sketch.stem

    @property
    def scenario(self) -> Path:
        """The folder's ``scenario.toml`` (the simulated person for ``--user sim``)."""
        return self.folder / SCENARIO_FILE

    @property
    def recordings(self) -> Path:
        """The folder's ``recordings/`` (every run and session interaction)."""
        return self.folder / RECORDINGS

    @property
    def holes(self) -> Path:
        """The folder's ``holes.json`` (the latest repaired holes)."""
        return self.folder / HOLES_FILE

    @property
    def posterior(self) -> Path:
        """The folder's ``posterior.npz`` (the posterior over the holes)."""
        return self.folder / POSTERIOR_FILE

    def latest_holes_source(self) -> Path | None:
        """Where the latest holes are: the posterior, else ``holes.json``, else None."""
        for path in (self.posterior, self.holes):
            if path.is_file():
                return path
        return None


def open_behaviour(path: str | os.PathLike[str]) -> Behaviour | None:
    """The behaviour folder at ``path``, or None if ``path`` is not a folder.

    Raises:
        SortsketchError: a folder with no ``.sks`` file or with several.
    """
    folder = Path(path)
    if not folder.is_dir():
        return None
    sketches = sorted(p for p in folder.iterdir() if p.suffix == ".sks" and p.is_file())
    if not sketches:
        raise SortsketchError(f"{folder}: a behaviour folder holds one .sks sketch; found none")
    if len(sketches) > 1:
        names = ", ".join(p.name for p in sketches[:4])
        raise SortsketchError(f"{folder}: a behaviour folder holds one .sks sketch; found "
                              f"{len(sketches)} ({names})")
    return Behaviour(folder, sketches[0])


def write_holes(path: str | os.PathLike[str], holes: Mapping[str, Any]) -> None:
    """Write ``{"holes": {...}}`` atomically: what ``--holes`` and the folder read back."""
    from sortsketch.atomic import write_text_atomic
    from sortsketch.jsonvalues import json_value

    text = json.dumps({"holes": {k: json_value(v) for k, v in holes.items()}}, indent=2)
    write_text_atomic(path, text + "\n")


def create_behaviour(parent: str | os.PathLike[str], name: str, template: str) -> Behaviour:
    """Write a new behaviour folder ``parent/name`` from ``template`` and return it.

    Raises:
        SortsketchError: the folder exists, ``parent`` is not a folder, or a bad
            name or template.
    """
    from sortsketch.atomic import write_text_atomic
    from sortsketch.templates import template_files

    files = template_files(name, template)
    base = Path(parent)
    if not base.is_dir():
        raise SortsketchError(f"{base}: no such folder")
    folder = base / name
    try:
        folder.mkdir()
    except FileExistsError:
        raise SortsketchError(f"{folder}: exists; not overwritten") from None
    except OSError as e:
        raise SortsketchError(f"{folder}: cannot create: {e.strerror}") from None
    for file_name, text in files.items():
        write_text_atomic(folder / file_name, text)
    (folder / RECORDINGS).mkdir()
    return Behaviour(folder, folder / f"{name}.sks")


@dataclass(frozen=True)
class Resolved:
    """What ``run`` and ``session`` work on, from SKETCH (a sketch or a behaviour folder)
    and their flags: the program, the simulated person, the holes, where to write."""

    program: Any
    behaviour: Behaviour | None
    scenario: Any
    holes: dict[str, Any]
    record_dir: str
    posterior: str | None
    holes_path: str | None


def resolve(
    sketch: str,
    *,
    user: str = "sim",
    scenario: str | None = None,
    holes: str | None = None,
    posterior: str | None = None,
    record: str | None = None,
    default_record_dir: str = "recordings",
) -> Resolved:
    """Resolve SKETCH and the flags of ``run``/``session`` (None: not given).

    A behaviour folder gives the sketch, ``scenario.toml`` (unless ``--scenario``),
    ``recordings/`` (unless ``--record``), and the latest holes and posterior
    (unless ``--holes``/``--posterior``); the session saves its posterior and holes
    there. With ``user == "sim"`` the person is ``--scenario``, else the folder's,
    else the bundled scenario of a sketch named like a bundled task.

    Raises:
        SortsketchError: a bad sketch, scenario or holes file, or a simulated user
            with no scenario to follow (the message says how to write one).
    """
    from sortsketch.language import load
    from sortsketch.simulation.scenario import load_scenario, scenario_for

    behaviour = open_behaviour(sketch)
    program = load(str(behaviour.sketch) if behaviour else sketch)
    person = None
    if user == "sim":
        if scenario is not None:
            person = load_scenario(scenario, program)
        elif behaviour is not None and behaviour.scenario.is_file():
            person = load_scenario(behaviour.scenario, program)
        else:
            person = scenario_for(program)  # a bundled task's own, or a one-line error
    holes_source = holes or posterior
    posterior_path = posterior
    holes_path = None
    if behaviour is not None:
        if holes_source is None:
            found = behaviour.latest_holes_source()
            holes_source = str(found) if found is not None else None
        posterior_path = posterior or str(behaviour.posterior)
        holes_path = str(behaviour.holes)
        if record is None:
            behaviour.recordings.mkdir(exist_ok=True)
    if holes_source is not None:
        from sortsketch.repair.holes import read_holes_file

        bound = read_holes_file(program, holes_source)
    else:
        bound = program.initial_holes()
    record_dir = record or (str(behaviour.recordings) if behaviour else default_record_dir)
    return Resolved(program, behaviour, person, bound, record_dir, posterior_path, holes_path)
