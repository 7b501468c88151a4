"""The driver contract: which inputs the robot's drivers fill, which outputs they read.

A sketch talks to the robot by name only: an ``input`` is filled by the driver
whose stream has that name, an ``output`` is read by the driver that consumes
it. This module is the one place those names are written down: ``sortsketch
drivers`` prints :func:`drivers_table`, ``sortsketch check SKETCH --user
robot|sim`` prints :func:`driver_warnings`, and ``docs/drivers.md`` is the same
table in prose. A test checks the table against the drivers' own stream names.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from sortsketch.language import Program, ast

__all__ = [
    "INPUTS",
    "OUTPUTS",
    "DriverInput",
    "DriverOutput",
    "button_labels",
    "driver_warnings",
    "drivers_table",
]


@dataclass(frozen=True)
class DriverInput:
    """An input a driver fills: its name, type, unit, rate and what NaN means."""

    name: str
    driver: str
    type: str
    unit: str
    rate: str
    nan: str


@dataclass(frozen=True)
class DriverOutput:
    """An output a driver reads, and what it does with it."""

    name: str
    driver: str
    type: str
    effect: str


INPUTS: tuple[DriverInput, ...] = (
    DriverInput("faceYawAngle", "camera", "number", "degrees, 0 = looking at the robot, "
                "< 0 turned to the user's left", "every tick (10 fps)", "no face in the frame"),
    DriverInput("headTiltAngle", "camera", "number", "degrees, 0 = upright, < 0 tilted to "
                "the user's left", "every tick (10 fps)", "no face in the frame"),
    DriverInput("facePresent", "camera", "bool", "true while a face is found",
                "every tick (10 fps)", "never NaN"),
    DriverInput("voiceLevel", "microphone", "number", "dB, about SPL - 120 (quiet room "
                "-90..-80, speech at 1 m -65..-55)", "every tick (one 100 ms block)",
                "never NaN (silence is -100)"),
    DriverInput("sayFinished", "speech", "event", "fires when a say(...) has been spoken",
                "once per say, in order", "an event: no value"),
    DriverInput("<label>Tapped", "touchscreen", "event", "fires when the person taps the "
                "button labelled LABEL (\"Go back\" -> goBackTapped, \"Next\" -> nextTapped)",
                "on each tap", "an event: no value"),
)

OUTPUTS: tuple[DriverOutput, ...] = (
    DriverOutput("say", "speech", "string", "speaks the text (espeak-ng); sayFinished follows"),
    DriverOutput("show", "touchscreen", "string", "shows the text on the face page"),
    DriverOutput("buttons", "touchscreen", "string", "shows one button per comma-separated "
                 "label (\"Go back,Next\"); \"\" clears them; taps need them shown"),
    DriverOutput("gesture", "arm", "string", "moves the neck: nod, shake, tilt_left, "
                 "tilt_right, rest (with --arm)"),
)


def _table(rows: Sequence[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]


def drivers_table() -> str:
    """What ``sortsketch drivers`` prints: the inputs the drivers fill, the outputs they read."""
    inputs = [("input", "driver", "type", "rate", "NaN means", "unit / meaning")]
    inputs += [(i.name, i.driver, i.type, i.rate, i.nan, i.unit) for i in INPUTS]
    outputs = [("output", "driver", "type", "effect")]
    outputs += [(o.name, o.driver, o.type, o.effect) for o in OUTPUTS]
    return "\n".join([
        "Inputs the robot's drivers fill (declare them with these names and types):",
        *_table(inputs),
        "",
        "Outputs the drivers read:",
        *_table(outputs),
        "",
        "Taps: a button's label becomes the event input lowerCamel(label) + \"Tapped\";",
        "declare it (input goBackTapped: event;), say what it means (feedback goBackTapped:",
        "back; or next), and show the button (output buttons: string; buttons(\"Go back,Next\")).",
        "With --user sim the scenario fills the sensor inputs and the simulated person",
        "taps the buttons shown; the simulated speaker fires sayFinished.",
    ]) + "\n"


def _statements(stmts: tuple[ast.Stmt, ...]) -> Iterator[ast.Stmt]:
    for stmt in stmts:
        yield stmt
        if isinstance(stmt, ast.If):
            yield from _statements(stmt.then)
            yield from _statements(stmt.orelse)


def _strings(program: Program, expr: ast.Expr) -> Iterator[str]:
    """The string literals (and string consts) an expression may evaluate to."""
    if isinstance(expr, ast.String):
        yield expr.value
    elif isinstance(expr, ast.Name) and isinstance(program.consts.get(expr.id), str):
        yield str(program.consts[expr.id])
    else:
        for child in ast.children(expr):
            yield from _strings(program, child)
        if isinstance(expr, ast.Index) and isinstance(expr.target, ast.Name):
            values = program.consts.get(expr.target.id)
            if isinstance(values, (list, tuple)):
                yield from (v for v in values if isinstance(v, str))


def button_labels(program: Program) -> set[str]:
    """Every label a ``buttons(...)`` output of the sketch can show."""
    from sortsketch.runtime.main import buttons_of

    labels: set[str] = set()
    for stmt in _statements(program.init + program.transition):
        if isinstance(stmt, ast.Emit) and stmt.output == "buttons":
            for text in _strings(program, stmt.expr):
                labels.update(buttons_of(text))
    return labels


def driver_warnings(program: Program, user: str) -> list[str]:
    """One line per problem between the sketch and the drivers of ``user`` (robot or sim).

    - an input no driver fills (robot), naming the nearest known name;
    - a feedback tap with no button: no ``output buttons``, or no ``buttons(...)``
      label that taps it (then neither the touchscreen nor the simulated person
      can ever tap it, and repair gets no feedback).

    With ``sim`` the scenario fills every sensor input (a scenario that misses
    one is an error when it is read), so only the taps are checked.
    """
    from sortsketch.drivers.touchscreen import tap_input, tap_inputs

    where = program.filename
    found: list[str] = []
    labels = button_labels(program)
    tapped = {tap_input(label): label for label in labels}
    known = [i.name for i in INPUTS if not i.name.startswith("<")]
    taps = tap_inputs(program)
    for name in program.inputs:
        if name in taps:
            continue  # checked below, with the buttons
        if user == "robot" and name not in known:
            near = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
            hint = f" (did you mean {near[0]}?)" if near else f" (drivers fill {', '.join(known)})"
            found.append(f"{where}: input {name}: no robot driver fills it{hint}")
    for name, _kind in program.feedback:
        if "buttons" not in program.outputs:
            found.append(f"{where}: feedback {name}: no button can tap it: declare "
                         "'output buttons: string;' and show one, e.g. "
                         f"buttons(\"{_label_for(name)}\") in init")
        elif name not in tapped:
            found.append(f"{where}: feedback {name}: no buttons(...) call shows a label that "
                         f"taps it (it needs a button labelled \"{_label_for(name)}\")")
    for name in taps:
        if name not in tapped and name not in dict(program.feedback):
            found.append(f"{where}: input {name}: no buttons(...) call shows a label that taps it")
    return found


def _label_for(input_name: str) -> str:
    """``goBackTapped`` -> ``Go back``: the label the touchscreen turns into that input."""
    import re

    stem = input_name[: -len("Tapped")] if input_name.endswith("Tapped") else input_name
    words = re.findall(r"[A-Z]?[a-z0-9]+|[A-Z]+(?![a-z])", stem)
    text = " ".join(w.lower() for w in words)
    return text[:1].upper() + text[1:]
