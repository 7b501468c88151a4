"""Sub-commands for writing your own behaviour: ``new``, ``scenario``, ``drivers``,
``diagram`` and ``check --user``.

:func:`register` adds them to the CLI's sub-parsers (called from
:func:`sortsketch.cli.build_parser` after ``check`` exists: it adds ``--user`` and
``--scenario`` to ``check`` and lets ``check`` take a behaviour folder). Each ``cmd_*`` returns the exit status and raises
:class:`~sortsketch.errors.SortsketchError` for bad input (one line, exit 2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sortsketch.errors import SortsketchError

if TYPE_CHECKING:
    from sortsketch.language import Program

__all__ = [
    "cmd_check_for_drivers",
    "cmd_diagram",
    "cmd_drivers",
    "cmd_new",
    "cmd_scenario_check",
    "cmd_scenario_new",
    "load_sketch",
    "register",
    "sketch_argument",
]


def sketch_argument(text: str) -> tuple[str, Any]:
    """A SKETCH argument: a behaviour folder's sketch (and the folder), or the text as given
    (a ``.sks`` path or a bundled sketch's name) and None."""
    from sortsketch.behaviour.folder import open_behaviour

    behaviour = open_behaviour(text)
    if behaviour is None:
        return text, None
    return str(behaviour.sketch), behaviour


def load_sketch(text: str) -> Program:
    """Load a SKETCH argument (:func:`sketch_argument`): a behaviour folder's sketch, a
    ``.sks`` path or a bundled sketch's name."""
    from sortsketch.language import load

    return load(sketch_argument(text)[0])


def cmd_scenario_new(args: argparse.Namespace) -> int:
    """Write a starting scenario for SKETCH: one section per input, two intentions."""
    from sortsketch.atomic import write_text_atomic
    from sortsketch.language import load
    from sortsketch.simulation.scenario import parse_scenario, scenario_template, sensor_inputs

    sketch, _ = sketch_argument(args.sketch)
    program = load(sketch)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise SortsketchError(f"{out}: exists; not overwritten (--force replaces it)")
    text = scenario_template(program)
    parse_scenario(text, program, str(out))  # what we write must read back
    write_text_atomic(out, text)
    print(f"{out}: a scenario for {program.name} with {len(sensor_inputs(program))} inputs "
          "and two intentions; edit it (docs/scenarios.md), then: "
          f"sortsketch session {args.sketch} --scenario {out}")
    return 0


def cmd_scenario_check(args: argparse.Namespace) -> int:
    """Check a scenario against SKETCH; print a one-line summary."""
    from sortsketch.language import load
    from sortsketch.simulation.scenario import load_scenario

    sketch, _ = sketch_argument(args.sketch)
    program = load(sketch)
    scenario = load_scenario(args.scenario, program)
    print(f"{args.scenario}: ok: a person for {program.name}, "
          f"{len(scenario.intentions)} intentions (start {scenario.start}), "
          f"at most {scenario.max_ms / 1000:g} s, over in {', '.join(scenario.final)}")
    return 0


def cmd_drivers(args: argparse.Namespace) -> int:
    """Print the driver contract: the inputs the drivers fill and the outputs they read."""
    from sortsketch.behaviour.contract import drivers_table

    sys.stdout.write(drivers_table())
    return 0


def cmd_new(args: argparse.Namespace) -> int:
    """Write a behaviour folder NAME from a template."""
    from sortsketch.behaviour.folder import create_behaviour

    behaviour = create_behaviour(args.dir, args.name, args.template)
    print(f"{behaviour.folder}: a new behaviour from the {args.template} template "
          f"({behaviour.sketch.name}, scenario.toml, README.md, recordings/); try: "
          f"sortsketch session {behaviour.folder}")
    return 0


def cmd_check_for_drivers(args: argparse.Namespace) -> int:
    """``check``, on a sketch or a behaviour folder, then the driver warnings for ``--user``."""
    from sortsketch.behaviour.contract import driver_warnings
    from sortsketch.cli.language import cmd_check
    from sortsketch.language import load

    sketch, behaviour = sketch_argument(args.sketch)
    args.sketch = sketch
    status = cmd_check(args)
    if args.user is None:
        return status
    program = load(sketch)
    if args.user == "sim":
        scenario_path = args.scenario or (
            str(behaviour.scenario) if behaviour and behaviour.scenario.exists() else None
        )
        if scenario_path is not None:  # it must describe every input: else an error
            from sortsketch.simulation.scenario import load_scenario

            load_scenario(scenario_path, program)
    for line in driver_warnings(program, args.user):
        # written, not warnings.warn: Python shows a repeated warning once per process
        sys.stderr.write(f"sortsketch: warning: {line}\n")
    return status


def cmd_diagram(args: argparse.Namespace) -> int:
    """Draw SKETCH's states and transitions (Graphviz) with the holes' current values."""
    from sortsketch.atomic import write_text_atomic
    from sortsketch.behaviour.diagram import render_svg, to_dot
    from sortsketch.behaviour.folder import resolve

    resolved = resolve(args.sketch, user="robot", holes=args.holes)
    dot = to_dot(resolved.program, resolved.holes)
    out = Path(args.out)
    text = dot if out.suffix == ".dot" else render_svg(dot)
    write_text_atomic(out, text)
    print(f"{out}: the state diagram of {resolved.program.name} "
          f"({len(resolved.program.states)} states)")
    return 0


def register(sub: Any) -> None:
    """Register ``new``, ``scenario`` and ``drivers``; give ``check`` ``--user`` and
    ``--scenario`` (``check`` must be registered already)."""
    from sortsketch.templates import TEMPLATES

    p = sub.add_parser("new", help="write a behaviour folder from a template")
    p.add_argument("name", metavar="NAME", help="the behaviour's (and its folder's) name")
    p.add_argument("--template", choices=TEMPLATES, default="greeter")
    p.add_argument("--dir", default=".", metavar="DIR", help="where to make NAME/ (default .)")
    p.set_defaults(run=cmd_new)

    p = sub.add_parser("scenario", help="write or check a simulated person's scenario")
    scenario = p.add_subparsers(dest="scenario_command", metavar="ACTION",
                                parser_class=type(p))
    scenario.required = True
    q = scenario.add_parser("new", help="write a starting scenario for SKETCH")
    q.add_argument("sketch", metavar="SKETCH")
    q.add_argument("--out", required=True, metavar="FILE.toml")
    q.add_argument("--force", action="store_true", help="replace FILE if it exists")
    q.set_defaults(run=cmd_scenario_new)
    q = scenario.add_parser("check", help="check a scenario against SKETCH")
    q.add_argument("sketch", metavar="SKETCH")
    q.add_argument("scenario", metavar="FILE.toml")
    q.set_defaults(run=cmd_scenario_check)

    p = sub.add_parser("drivers", help="the inputs the robot's drivers fill, the outputs "
                                       "they read")
    p.set_defaults(run=cmd_drivers)

    p = sub.add_parser("diagram", help="draw the states and transitions (Graphviz SVG)")
    p.add_argument("sketch", metavar="SKETCH", help="a sketch or a behaviour folder")
    p.add_argument("--out", required=True, metavar="FILE.svg", help="an .svg (or .dot) file")
    p.add_argument("--holes", metavar="FILE", help="hole values to show (JSON or a posterior)")
    p.set_defaults(run=cmd_diagram)

    check = sub.choices["check"]
    check.add_argument("--user", choices=("robot", "sim"), default=None,
                       help="also warn about inputs no driver fills and taps no button makes")
    check.add_argument("--scenario", metavar="FILE.toml",
                       help="with --user sim: the scenario to check the inputs against")
    check.set_defaults(run=cmd_check_for_drivers)
