"""A starting scenario for any sketch (``sortsketch scenario new``)."""

from __future__ import annotations

import re

from sortsketch.language import Program
from sortsketch.simulation.scenario.model import FORMAT, VERSION, sensor_inputs

__all__ = ["scenario_template"]


def _toml_key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else '"' + name + '"'


def _guess(name: str, kind: str) -> str:
    """A starting distribution for an input, by what its name suggests."""
    if kind != "number":
        return "{ probability = 0.0 }" if kind == "event" else "false"
    lowered = name.lower()
    if "yaw" in lowered or "angle" in lowered or "tilt" in lowered:
        return "{ uniform = [-10, 10] }   # degrees"
    if "voice" in lowered or "level" in lowered or "db" in lowered:
        return "{ uniform = [-90, -75] }  # dB, about SPL - 120: a quiet room"
    if "present" in lowered:
        return "1"
    return "{ uniform = [0, 1] }      # EDIT: the range this input reads"


def scenario_template(program: Program) -> str:
    """A starting scenario for ``program``: two intentions, one section per sensor input.

    The text parses (a test reads it back); the person in it wants the
    sketch's first state, then its next ones, and every input reads a guess
    from its name that the comments ask to edit.
    """
    inputs = sensor_inputs(program)
    first = program.states[0]
    second = program.states[1] if len(program.states) > 1 else first
    lines = [
        f"# A simulated person for sketch {program.name} (docs/scenarios.md has the format).",
        "# Edit the intentions, what each one makes the sensors read, and the state",
        "# the person wants the robot in during each.",
        f'format = "{FORMAT}"',
        f"version = {VERSION}",
        'start = "first"',
        "max_s = 60                     # the interaction's cap",
        f'final = ["{program.states[-1]}"]          # over {2} s after the robot reaches it',
        "",
        "[feedback]",
        "reaction_ms = [700, 1500]      # noticing that the robot is wrong",
        "patience_ms = [1500, 3000]     # waiting for it to move on before tapping Next",
        "miss = 0.0                     # probability of missing a tap",
        "wrong = 0.0                    # probability of tapping the other button",
        "",
        "[reference]                    # holes of a robot that behaves well (open-loop runs)",
    ]
    lines += [f"# {h.name} = ..." for h in program.holes]
    lines += ["", "# Defaults for every intention: one line per input of the sketch.", "[inputs]"]
    lines += [f"{_toml_key(name)} = {_guess(name, program.inputs[name])}" for name in inputs]
    lines += [
        "",
        "[intentions.first]",
        f'want = "{first}"',
        "duration_ms = [3000, 6000]",
        'next = { second = 1.0 }',
        "",
        "[intentions.second]",
        f'want = "{second}"               # or "next": the state after the one wanted',
        "duration_ms = [3000, 6000]",
        'next = { first = 1.0 }',
        "[intentions.second.inputs]     # what differs during this intention",
    ]
    lines += [f"# {_toml_key(name)} = ..." for name in inputs]
    return "\n".join(lines) + "\n"
