"""The bundled sketches (``*.sks`` package data), and the resolver for sketch names from data.

A recording's header names the program it was made with (``"program"``).
That name comes from a file, not from the user, so it is never opened as a
path (a header naming ``/etc/passwd`` must not read it):
:func:`resolve_program_name` accepts only a bare identifier and maps it to a
bundled sketch or to ``NAME.sks`` directly in the recording's folder (or, for a
behaviour folder's ``recordings/``, in the behaviour folder);
:func:`load_program_name` loads that sketch.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from sortsketch.errors import SortsketchError

if TYPE_CHECKING:
    from sortsketch.language import Program

MAX_NAME_LENGTH = 100
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
_PROGRAM_LINE = re.compile(r"^program\s+([A-Za-z_][A-Za-z0-9_]*)\s*;", re.MULTILINE)


def _shown(name: str) -> str:
    """The name quoted for an error message, cut to 40 characters."""
    return repr(name if len(name) <= 40 else name[:37] + "...")


def bundled_program_names() -> dict[str, str]:
    """Every name that means a bundled sketch → its name for ``load``.

    A bundled sketch is named by its file's stem (``neck-reference``) and by the
    ``program`` it declares (``neck_reference``, which is what a run of it writes
    in a recording's header).
    """
    names: dict[str, str] = {}
    for entry in resources.files(__name__).iterdir():
        if not entry.name.endswith(".sks"):
            continue
        stem = entry.name[: -len(".sks")]
        declared = _PROGRAM_LINE.search(entry.read_text(encoding="utf-8"))
        if declared is not None:
            names.setdefault(declared.group(1), stem)
        names[stem] = stem
    return names


def resolve_program_name(name: object, folder: Path) -> str | Path:
    """The sketch a recording's header names: a bundled sketch's name, or a file's path.

    ``name`` must be a bare identifier (``[A-Za-z_][A-Za-z0-9_-]*``, at most
    100 characters): no slash, dot, dot-dot or absolute path. It names, first,
    ``folder/NAME.sks`` if that is a file directly in ``folder`` (after
    following links: a link out of the folder is refused), the sketch kept
    beside its recordings; then, when ``folder`` is a behaviour folder's
    ``recordings/`` (:mod:`sortsketch.behaviour.folder`), ``NAME.sks`` directly
    in the behaviour folder, under the same rule; else the bundled sketch of that name (file stem or
    declared ``program`` name), returned as its file stem (load it with
    :func:`load_program_name`, not :func:`sortsketch.language.load`, which
    would read a file of that name in the working directory first).

    Raises:
        SortsketchError: the name is not a string, not a bare identifier, too
            long, links out of ``folder``, or names no sketch. The message
            quotes the name (truncated), never a file's content.
    """
    if not isinstance(name, str):
        raise SortsketchError(
            f"the header's program must be a sketch name, not a JSON {_json_type(name)}"
        )
    if len(name) > MAX_NAME_LENGTH:
        raise SortsketchError(
            f"the header's program {_shown(name)} is longer than {MAX_NAME_LENGTH} characters"
        )
    if _NAME.fullmatch(name) is None:
        raise SortsketchError(
            f"the header's program {_shown(name)} is not a sketch name (letters, digits, "
            "'_' and '-'; a name, never a path)"
        )
    from sortsketch.behaviour.folder import RECORDINGS

    places = [(folder, "the recording's folder")]
    if folder.name == RECORDINGS:
        places.append((folder.parent, "the behaviour folder"))
    for place, what in places:
        candidate = place / f"{name}.sks"
        if candidate.is_symlink() or candidate.exists():
            try:
                real = candidate.resolve(strict=True)
                inside = real.parent == place.resolve(strict=True) and real.is_file()
            except (OSError, RuntimeError):  # a dangling or looping link
                inside = False
            if not inside:
                raise SortsketchError(
                    f"the header's program {_shown(name)}: {name}.sks in {what} "
                    "is not a file in that folder"
                )
            return candidate
    bundled = bundled_program_names()
    if name in bundled:
        return bundled[name]
    known = ", ".join(sorted(set(bundled.values())))
    raise SortsketchError(
        f"the header's program {_shown(name)} is neither a bundled sketch ({known}) "
        f"nor a {name}.sks beside the recording"
        + (" or in its behaviour folder" if folder.name == RECORDINGS else "")
    )


def load_program_name(name: object, folder: Path) -> Program:
    """Load and check the sketch a recording's header names (:func:`resolve_program_name`).

    A bundled sketch is read from the package, never from a file of that name
    in the working directory (which :func:`sortsketch.language.load` would
    prefer).

    Raises:
        SortsketchError: as :func:`resolve_program_name`, or the sketch does not
            check (its errors name its file).
    """
    from sortsketch.language import compile_source, load

    resolved = resolve_program_name(name, folder)
    if isinstance(resolved, Path):
        return load(str(resolved))
    source = resources.files(__name__).joinpath(f"{resolved}.sks").read_text(encoding="utf-8")
    return compile_source(source, f"{resolved}.sks")


def _json_type(value: object) -> str:
    """The JSON name of a parsed value's type (for messages that must not echo it)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "object"
    return type(value).__name__


__all__ = [
    "MAX_NAME_LENGTH",
    "bundled_program_names",
    "load_program_name",
    "resolve_program_name",
]
