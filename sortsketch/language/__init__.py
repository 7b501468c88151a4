"""The SoRTSketch language: source → AST → checked :class:`Program`.

``compile_source`` and ``load`` are the public entry points; the stages live in
``parser`` (lark grammar → AST), ``checker`` (names, types, rules) and
``program`` (the checked result the engines consume).
"""

from __future__ import annotations

import os
import stat
from importlib import resources
from pathlib import Path

from sortsketch.errors import SketchError, SketchErrors, SortsketchError, Span
from sortsketch.language.checker import check
from sortsketch.language.limits import MAX_SOURCE_BYTES
from sortsketch.language.parser import parse
from sortsketch.language.program import HoleSpec, Program

__all__ = [
    "HoleSpec",
    "Program",
    "bundled_sketches",
    "compile_source",
    "decode_sketch",
    "load",
    "read_sketch_file",
    "resolve_sketch",
]


def compile_source(source: str, filename: str = "<sketch>") -> Program:
    """Parse and check SoRTSketch source."""
    return check(parse(source, filename))


def bundled_sketches() -> list[str]:
    """Names of the sketches shipped with the package."""
    folder = resources.files("sortsketch.sketches")
    return sorted(p.name[: -len(".sks")] for p in folder.iterdir() if p.name.endswith(".sks"))


def resolve_sketch(name_or_path: str) -> tuple[str, str]:
    """``(filename, source)`` of a sketch given by path or by bundled name."""
    path = Path(name_or_path)
    if path.suffix == ".sks" or path.exists() or "/" in name_or_path:
        return str(path), read_sketch_file(path)
    resource = resources.files("sortsketch.sketches").joinpath(f"{name_or_path}.sks")
    if not resource.is_file():
        known = ", ".join(bundled_sketches())
        raise SortsketchError(
            f"{name_or_path}: no such sketch file or bundled sketch (bundled: {known})"
        )
    return f"{name_or_path}.sks", resource.read_text(encoding="utf-8")


def read_sketch_file(path: Path) -> str:
    """The text of a sketch file, read without ever holding more than the size limit.

    Only regular files are read (a directory, a FIFO or a device such as
    ``/dev/zero`` is refused before it is opened, so nothing blocks), at most
    :data:`~sortsketch.language.limits.MAX_SOURCE_BYTES` + 1 bytes of them;
    bytes that are not UTF-8 are reported at their line and column.
    """
    name = str(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise SortsketchError(f"{name}: no such sketch file") from None
    except OSError as e:
        raise SortsketchError(f"{name}: cannot read sketch: {e.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        what = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
        raise SortsketchError(f"{name}: cannot read sketch: {what}")
    if info.st_size > MAX_SOURCE_BYTES:
        raise SortsketchError(f"{name}: error: the sketch is larger than {MAX_SOURCE_BYTES} bytes")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        with os.fdopen(fd, "rb") as f:
            data = f.read(MAX_SOURCE_BYTES + 1)
    except OSError as e:
        raise SortsketchError(f"{name}: cannot read sketch: {e.strerror}") from None
    if len(data) > MAX_SOURCE_BYTES:  # it grew since stat
        raise SortsketchError(f"{name}: error: the sketch is larger than {MAX_SOURCE_BYTES} bytes")
    return decode_sketch(data, name)


def decode_sketch(data: bytes, filename: str) -> str:
    """``data`` as UTF-8 text; a byte that is not UTF-8 is a positioned error."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line_start = data.rfind(b"\n", 0, e.start) + 1
        line = data.count(b"\n", 0, e.start) + 1
        column = len(data[line_start : e.start].decode("utf-8", "replace")) + 1
        text = data.decode("utf-8", "replace")
        raise SketchError(
            f"the sketch is not UTF-8 text (byte 0x{data[e.start]:02x})",
            Span(line, column),
            filename,
            text,
        ) from None


def load(name_or_path: str) -> Program:
    """Load, parse and check a sketch by path or bundled name."""
    filename, source = resolve_sketch(name_or_path)
    return compile_source(source, filename)


del SketchErrors
