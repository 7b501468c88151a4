"""Templates for ``sortsketch new NAME --template T``: a working sketch and its scenario.

Each template is a sketch that passes ``check`` and a scenario whose person it
serves: ``storytelling``, ``neck`` and ``qa`` are the bundled sketches and
their bundled scenarios (one home: the same files the paper's tasks run);
``greeter`` and ``blank`` are ``greeter.sks``/``greeter.toml`` and
``blank.sks``/``blank.toml`` here. :func:`template_files` renames the sketch's
``program`` to the behaviour's name and adds a README of what to edit.
"""

from __future__ import annotations

import re
from importlib import resources

from sortsketch.errors import UsageError

__all__ = ["TEMPLATES", "template_files"]

TEMPLATES: tuple[str, ...] = ("storytelling", "neck", "qa", "greeter", "blank")
NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
_PROGRAM_LINE = re.compile(r"^program\s+[A-Za-z_][A-Za-z0-9_]*\s*;", re.MULTILINE)

_README = """# {name}

A behaviour folder made by `sortsketch new {name} --template {template}`.

| file | what it is |
| --- | --- |
| `{name}.sks` | the sketch: states, inputs, outputs, holes and transitions |
| `scenario.toml` | the simulated person for dry runs (`--user sim`) |
| `recordings/` | every run and session interaction, one JSONL file each |
| `holes.json` | the latest repaired holes (written after every repair) |
| `posterior.npz` | the posterior over the holes (saved after every repair) |

## Try it

    sortsketch check {name}                 # the sketch is well formed
    sortsketch run {name} --fast            # one dry run with the simulated person
    sortsketch session {name}               # 5 interactions: taps, repair, repeat
    sortsketch review {name}                # look at the recordings
    sortsketch session {name} --user robot  # the same loop on the robot

`run`, `session` and `review` given this folder read the sketch, the scenario
and the latest holes and posterior from it, and write there.

## What to edit

1. The states and transitions in `{name}.sks`: what the robot should do.
2. The holes: the thresholds and time windows you are unsure of, each with the
   range repair may search (`hole NAME ~ uniform(LOW, HIGH, step=S) = START;`).
3. The inputs: use the names the drivers fill (`sortsketch drivers` lists
   them); `sortsketch check {name} --user robot` warns about any other.
4. `scenario.toml`: who the robot meets: what they do (intentions), what the
   sensors read meanwhile, and which state they want the robot in. Keep a
   gap between the conditions (e.g. looking: yaw within 10 degrees, looking
   away: beyond 30) or no threshold can tell them apart.
5. Keep the `buttons("Go back,Next")` call: without buttons no one can tap,
   and repair gets no feedback.
{notes}"""

_NOTES = {
    "storytelling": "\nThe paper's storytelling robot (Fig. 3): it pauses when the listener "
                    "looks away or speaks.\n",
    "neck": "\nThe paper's neck exercise: six tilt instructions, each advanced when the "
            "tilt is seen.\n",
    "qa": "\nThe paper's open-ended Q&A: five questions, each moved on from when the "
          "person has finished answering.\n",
    "greeter": "\nA greeter: hello when someone looks at the robot, goodbye when they "
               "leave (no face: NaN).\n",
    "blank": "\nA blank start: two states and a hole, three rounds of looking at the "
             "robot and away.\n",
}


def _sketch_text(template: str) -> str:
    if template in ("storytelling", "neck", "qa"):
        return resources.files("sortsketch.sketches").joinpath(f"{template}.sks").read_text("utf-8")
    return resources.files(__name__).joinpath(f"{template}.sks").read_text("utf-8")


def _scenario_text(template: str) -> str:
    if template in ("storytelling", "neck", "qa"):
        from sortsketch.simulation.scenario import bundled_scenario_text

        return bundled_scenario_text(template)
    return resources.files(__name__).joinpath(f"{template}.toml").read_text("utf-8")


def template_files(name: str, template: str) -> dict[str, str]:
    """The files of a new behaviour ``name`` from ``template``: file name → text.

    Raises:
        UsageError: ``name`` is not an identifier (it names the folder, the file
            and the ``program``), or an unknown template.
    """
    if NAME.fullmatch(name) is None:
        raise UsageError(f"a behaviour's name is a sketch name (letters, digits and '_', "
                         f"starting with a letter, at most 64), not {name[:40]!r}")
    if template not in TEMPLATES:
        raise UsageError(f"unknown template '{template[:40]}' (templates: {', '.join(TEMPLATES)})")
    sketch = _PROGRAM_LINE.sub(f"program {name};", _sketch_text(template), count=1)
    return {
        f"{name}.sks": sketch,
        "scenario.toml": _scenario_text(template),
        "README.md": _README.format(name=name, template=template, notes=_NOTES[template]),
    }
