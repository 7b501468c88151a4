"""Hole values read from a file: a JSON object, ``repair --json`` output or a posterior.

One reader for every place that takes ``--holes FILE`` (``apply``, ``run``, ``diagram``,
a behaviour folder's ``holes.json``), so they accept the same files with the same errors.
"""

from __future__ import annotations

from typing import Any

from sortsketch.errors import SortsketchError
from sortsketch.language import Program

__all__ = ["read_holes_file"]


def read_holes_file(program: Program, path: str) -> dict[str, Any]:
    """Hole values from a JSON file (``{NAME: VALUE}``, or ``repair --json`` output),
    or the MAP of a saved posterior (``.npz``), checked against ``program``."""
    if path.endswith(".npz"):
        from sortsketch.repair.posterior_files import holes_from_posterior, load_prior

        return holes_from_posterior(program, load_prior(program, path))
    from sortsketch.traces.recording import read_json_file

    data = read_json_file(path, "holes file")
    if isinstance(data, dict) and isinstance(data.get("holes"), dict):
        data = data["holes"]
    if not isinstance(data, dict):
        raise SortsketchError(f"{path}: expected a JSON object of hole values")
    return program.bind(data)
