"""The bundled scenarios (``sortsketch/scenarios/NAME.toml``): one per bundled task,
looked up by name (a name, never a path)."""

from __future__ import annotations

from importlib import resources

from sortsketch.errors import SortsketchError
from sortsketch.language import Program
from sortsketch.simulation.scenario.model import Scenario
from sortsketch.simulation.scenario.parse import parse_scenario

__all__ = ["bundled_scenario", "bundled_scenario_names", "bundled_scenario_text", "scenario_for"]


def bundled_scenario_names() -> list[str]:
    """The bundled scenarios (``sortsketch/scenarios/NAME.toml``), by name."""
    folder = resources.files("sortsketch.scenarios")
    return sorted(e.name[:-5] for e in folder.iterdir() if e.name.endswith(".toml"))


def bundled_scenario_text(name: str) -> str:
    """The text of the bundled scenario ``name`` (a name, never a path).

    Raises:
        SortsketchError: no bundled scenario of that name.
    """
    names = bundled_scenario_names()
    if name not in names:
        raise SortsketchError(f"no bundled scenario '{name[:40]}' (scenarios: {', '.join(names)})")
    return resources.files("sortsketch.scenarios").joinpath(f"{name}.toml").read_text("utf-8")


def bundled_scenario(name: str, program: Program) -> Scenario:
    """The bundled scenario ``name`` checked against ``program`` (its reference holes
    that ``program`` lacks are ignored)."""
    return parse_scenario(bundled_scenario_text(name), program, f"<bundled scenario {name}>",
                          strict_reference=False)


def scenario_for(program: Program) -> Scenario:
    """The bundled scenario of the task ``program`` is named like.

    Raises:
        SortsketchError: no bundled scenario has that name (the message says how to
            write one).
    """
    if program.name not in bundled_scenario_names():
        raise SortsketchError(
            f"sketch {program.name} has no scenario for the simulated user: give "
            f"--scenario FILE (write one with: sortsketch scenario new {program.filename} "
            f"--out {program.name}.toml), or make a behaviour folder (sortsketch new NAME)"
        )
    return bundled_scenario(program.name, program)
