"""The SoRTSketch language: source → AST → checked :class:`Program`.

``compile_source`` and ``load`` are the public entry points; the stages live in
``parser`` (lark grammar → AST), ``checker`` (names, types, rules) and
``program`` (the checked result the engines consume).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from sortsketch.errors import SketchErrors, SortsketchError
from sortsketch.language.checker import check
from sortsketch.language.parser import parse
from sortsketch.language.program import HoleSpec, Program

__all__ = ["HoleSpec", "Program", "bundled_sketches", "compile_source", "load", "resolve_sketch"]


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
        try:
            return str(path), path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise SortsketchError(f"{name_or_path}: no such sketch file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise SortsketchError(f"{name_or_path}: cannot read sketch: {e}") from None
    resource = resources.files("sortsketch.sketches").joinpath(f"{name_or_path}.sks")
    if not resource.is_file():
        known = ", ".join(bundled_sketches())
        raise SortsketchError(
            f"{name_or_path}: no such sketch file or bundled sketch (bundled: {known})"
        )
    return f"{name_or_path}.sks", resource.read_text(encoding="utf-8")


def load(name_or_path: str) -> Program:
    """Load, parse and check a sketch by path or bundled name."""
    filename, source = resolve_sketch(name_or_path)
    return compile_source(source, filename)


del SketchErrors
