"""Reading the person beyond their intentions: ``[feedback]`` (how they tap: reaction,
patience, missed, wrong, late and early taps, going along) and ``[person]`` (leaving the
camera's view, a room level, jitter); and :func:`with_settings`, which lays such tables
over a checked scenario (the simulated behaviours of :mod:`sortsketch.simulation.behaviours`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from sortsketch.errors import SortsketchError
from sortsketch.language import Program
from sortsketch.simulation.scenario.checks import (
    BadKeyError,
    as_duration,
    as_finite,
    as_probability,
    as_table,
    check_keys,
    name_list,
    shown,
)
from sortsketch.simulation.scenario.model import (
    FACE_INPUTS,
    Duration,
    OutOfView,
    Scenario,
    Sometimes,
    sensor_inputs,
)

__all__ = [
    "FEEDBACK_V3",
    "read_feedback",
    "read_miss",
    "read_person",
    "read_sometimes",
    "with_settings",
]


_FEEDBACK_KEYS = {"reaction_ms", "patience_ms", "miss", "wrong", "go_along", "late", "early"}
FEEDBACK_V3 = ("go_along", "late", "early")
_PERSON_KEYS = {"out_of_view", "background_db", "jitter"}
_BUTTONS = ("back", "next")


def with_settings(
    scenario: Scenario, program: Program, settings: Mapping[str, Mapping[str, Any]]
) -> Scenario:
    """``scenario`` with ``settings`` over its own: the tables ``feedback`` (keys ``miss``,
    ``wrong``, ``go_along``, ``late``, ``early``) and ``person`` (``out_of_view``,
    ``background_db``, ``jitter``) as a version-3 scenario file writes them, checked the same
    way; room levels and jitter add to the scenario's, per input.

    Raises:
        SortsketchError: a bad setting, ``TABLE.KEY: MESSAGE``.
    """
    changes: dict[str, Any] = {}
    try:
        check_keys((), settings, {"feedback", "person"})
        feedback = as_table(("feedback",), settings.get("feedback", {}))
        check_keys(("feedback",), feedback, {"miss", "wrong", *FEEDBACK_V3})
        if "miss" in feedback:
            changes["miss"], changes["miss_by"] = read_miss(feedback["miss"])
        for key in ("wrong", "go_along"):
            if key in feedback:
                changes[key] = as_probability(("feedback", key), feedback[key], key)
        for key in ("late", "early"):
            if key in feedback:
                changes[key] = read_sometimes(("feedback", key), feedback[key])
        person = as_table(("person",), settings.get("person", {}))
        away, rooms, jitter = read_person(person, program)
        if "out_of_view" in person:
            changes["out_of_view"] = away
        changes["background_db"] = {**scenario.background_db, **rooms}
        changes["jitter"] = {**scenario.jitter, **jitter}
    except BadKeyError as bad:
        raise SortsketchError(f"{'.'.join(bad.path)}: {bad.message}") from None
    return replace(scenario, **changes)


def read_feedback(table: Any) -> tuple[Duration, Duration, float, float]:
    """``[feedback]``'s version-1 keys: ``(reaction, patience, miss, wrong)``."""
    table = as_table(("feedback",), table)
    check_keys(("feedback",), table, _FEEDBACK_KEYS)
    reaction = as_duration(("feedback", "reaction_ms"), table.get("reaction_ms", [700, 1500]))
    patience = as_duration(("feedback", "patience_ms"), table.get("patience_ms", [1500, 3000]))
    miss, _ = read_miss(table.get("miss", 0.0))
    wrong = as_probability(("feedback", "wrong"), table.get("wrong", 0.0), "wrong")
    return reaction, patience, miss, wrong


def read_miss(value: Any) -> tuple[float, dict[str, float]]:
    """``miss = P`` (every button) or ``miss = { back = P, next = P }`` (per button)."""
    at = ("feedback", "miss")
    if not isinstance(value, dict):
        return as_probability(at, value, "miss"), {}
    unknown = sorted(set(value) - set(_BUTTONS))
    if unknown or not value:
        raise BadKeyError(at, "miss must be a probability or a table of buttons "
                               f"{{ back = P, next = P }}, not {shown(value)}")
    return 0.0, {k: as_probability((*at, k), v, f"miss.{k}") for k, v in value.items()}


def read_sometimes(path: Sequence[str], value: Any) -> Sometimes:
    """``{ probability = P, ms = [LOW, HIGH] }``."""
    what = path[-1]
    if not isinstance(value, dict) or set(value) != {"probability", "ms"}:
        raise BadKeyError(path, f"{what} must be a table {{ probability = P, ms = [LOW, HIGH] }}, "
                                 f"not {shown(value)}")
    return Sometimes(as_probability((*path, "probability"), value["probability"], "probability"),
                     as_duration((*path, "ms"), value["ms"], f"{what}'s ms"))


def read_person(
    table: Any, program: Program
) -> tuple[OutOfView | None, dict[str, tuple[float, float]], dict[str, float]]:
    """``[person]``: leaving the camera's view, a room level and a jitter per input."""
    table = as_table(("person",), table)
    check_keys(("person",), table, _PERSON_KEYS)
    away = None
    if "out_of_view" in table:
        away = _out_of_view(table["out_of_view"], program)
    rooms: dict[str, tuple[float, float]] = {}
    if "background_db" in table:
        rooms = _rooms(table["background_db"], program)
    jitter: dict[str, float] = {}
    if "jitter" in table:
        jitter = _jitter(table["jitter"], program)
    return away, rooms, jitter


def _out_of_view(raw: Any, program: Program) -> OutOfView:
    """``out_of_view = { per_min = N, ms = [LOW, HIGH], inputs = [...] }``, the inputs
    (default: the sketch's camera inputs) among :data:`FACE_INPUTS`."""
    at = ("person", "out_of_view")
    if not isinstance(raw, dict) or not {"per_min", "ms"} <= set(raw) <= {"per_min", "ms", "inputs"}:
        raise BadKeyError(at, "out_of_view must be a table { per_min = N, ms = [LOW, HIGH] } "
                               f"(and optionally inputs = [...]), not {shown(raw)}")
    per_min = as_finite((*at, "per_min"), raw["per_min"], "per_min")
    if not 0 <= per_min <= 600:
        raise BadKeyError((*at, "per_min"), f"per_min must be in [0, 600], not {per_min:g}")
    camera = [n for n in FACE_INPUTS if n in sensor_inputs(program)]
    names = raw.get("inputs", camera)
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise BadKeyError((*at, "inputs"), "out_of_view's inputs must be a list of input names")
    for name in names:
        if name not in FACE_INPUTS or name not in program.inputs:
            have = [n for n in FACE_INPUTS if n in program.inputs]
            raise BadKeyError((*at, "inputs"), f"out_of_view blanks camera inputs; '{name}' "
                                                f"is not one of sketch {program.name}'s "
                                                f"({name_list(have)})")
    if not names:
        raise BadKeyError(at, f"out_of_view: sketch {program.name} has no camera input "
                               f"({name_list(list(FACE_INPUTS))})")
    return OutOfView(per_min, as_duration((*at, "ms"), raw["ms"], "out_of_view's ms"),
                     tuple(names))


def _rooms(raw: Any, program: Program) -> dict[str, tuple[float, float]]:
    """``background_db = { INPUT = [LOW, HIGH] }``: a room level per number input."""
    at = ("person", "background_db")
    rooms: dict[str, tuple[float, float]] = {}
    for name, bounds in as_table(at, raw).items():
        _check_number_input((*at, name), program)
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise BadKeyError((*at, name), f"a room level must be [LOW, HIGH] in dB, not "
                                            f"{shown(bounds)}")
        low, high = (as_finite((*at, name), v, "a room level") for v in bounds)
        if not low <= high:
            raise BadKeyError((*at, name), f"a room level needs LOW <= HIGH, not "
                                            f"[{low:g}, {high:g}]")
        rooms[name] = (low, high)
    return rooms


def _jitter(raw: Any, program: Program) -> dict[str, float]:
    """``jitter = { INPUT = SD }``: a noise SD per number input."""
    at = ("person", "jitter")
    jitter: dict[str, float] = {}
    for name, sd in as_table(at, raw).items():
        _check_number_input((*at, name), program)
        jitter[name] = as_finite((*at, name), sd, "a jitter")
        if jitter[name] < 0:
            raise BadKeyError((*at, name), f"a jitter is a standard deviation >= 0, not "
                                            f"{jitter[name]:g}")
    return jitter


def _check_number_input(at: Sequence[str], program: Program) -> None:
    """An error unless ``at`` (``person.KEY.INPUT``) names a number sensor input."""
    key, name = at[-2], at[-1]
    if program.inputs.get(name) != "number" or name not in sensor_inputs(program):
        numbers = [n for n in sensor_inputs(program) if program.inputs[n] == "number"]
        raise BadKeyError(at, f"{key} is for number inputs; '{name}' is not one of sketch "
                              f"{program.name}'s ({name_list(numbers)})")
