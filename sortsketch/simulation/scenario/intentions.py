"""Reading ``[inputs]`` and ``[intentions.NAME]``: what each sensor input reads, what the
person wants, how long an intention lasts and what follows it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sortsketch.language import Program
from sortsketch.simulation.scenario.checks import (
    BadKeyError,
    as_duration,
    as_probability,
    as_state,
    as_table,
    check_keys,
    name_list,
    nearest,
    shown,
)
from sortsketch.simulation.scenario.distributions import read_distribution
from sortsketch.simulation.scenario.model import (
    SPEAKER_INPUT,
    Distribution,
    Duration,
    Intention,
    sensor_inputs,
)

__all__ = ["read_inputs", "read_intention"]


_INTENTION_KEYS = {
    "want", "want_after_ms", "duration_ms", "next", "until", "delay_ms", "next_by_state",
    "times", "back_taps", "inputs", "description",
}


def read_inputs(path: Sequence[str], table: Any, program: Program) -> dict[str, Distribution]:
    """A table of input name → distribution (``[inputs]`` or an intention's ``inputs``),
    every name a sensor input of ``program``."""
    table = as_table(path, table)
    fed = {name for name, _ in program.feedback}
    out: dict[str, Distribution] = {}
    for name, value in table.items():
        at = (*path, name)
        if name in fed:
            raise BadKeyError(at, f"input {name} is a feedback tap: the person's taps fill it")
        if name == SPEAKER_INPUT and name in program.inputs:
            raise BadKeyError(at, f"input {name} is filled by the simulated speaker")
        if name not in program.inputs:
            known = sensor_inputs(program)
            near = nearest(name, known)
            raise BadKeyError(at, f"unknown input '{name}': sketch {program.name} has "
                           f"{name_list(known)}" + (f" (did you mean {near}?)" if near else ""))
        out[name] = read_distribution(at, value, program.inputs[name])
    return out


def read_intention(name: str, table: Any, program: Program,
               defaults: Mapping[str, Distribution]) -> Intention:
    """``[intentions.NAME]``: an intention, each sensor input's distribution its own or
    from ``defaults`` (``[inputs]``)."""
    path = ("intentions", name)
    table = as_table(path, table)
    check_keys(path, table, _INTENTION_KEYS)
    inputs = _intention_inputs(path, table, program, defaults)
    want = table.get("want")
    if want is not None and want != "next":
        want = as_state((*path, "want"), want, program, "want")
    want_after = as_duration((*path, "want_after_ms"), table.get("want_after_ms", 0)).low
    duration = None
    if "duration_ms" in table:
        duration = as_duration((*path, "duration_ms"), table["duration_ms"])
    nxt = _next(path, table)
    until = table.get("until")
    if until is not None and until not in ("asked", "spoken"):
        raise BadKeyError((*path, "until"), f"until must be \"asked\" or \"spoken\", not {shown(until)}")
    by_state = _next_by_state(path, table, program, until)
    _check_ending(path, duration, until, nxt, by_state)
    delay = None
    if "delay_ms" in table:
        if until is None:
            raise BadKeyError((*path, "delay_ms"), "delay_ms needs until")
        delay = as_duration((*path, "delay_ms"), table["delay_ms"])
    times, back_taps = _visits(path, table)
    return Intention(name, inputs, want, want_after, duration, nxt, until, delay, by_state,
                     times, back_taps)


def _intention_inputs(
    path: Sequence[str], table: dict[str, Any], program: Program,
    defaults: Mapping[str, Distribution],
) -> dict[str, Distribution]:
    """Every sensor input's distribution during the intention at ``path``: its own, else the
    default, else (an event) never firing."""
    inputs = {**defaults, **read_inputs((*path, "inputs"), table.get("inputs", {}), program)}
    for input_name in sensor_inputs(program):
        if input_name not in inputs:
            if program.inputs[input_name] == "event":
                inputs[input_name] = Distribution("constant", value=False)
                continue
            raise BadKeyError(path, f"intention '{path[-1]}' gives no distribution for input "
                             f"{input_name} (give one here or in [inputs])")
    return inputs


def _next(path: Sequence[str], table: dict[str, Any]) -> dict[str, float]:
    """``next``: the intentions that may follow → probability (adding up to 1); a name
    alone is that one for certain."""
    nxt: dict[str, float] = {}
    if "next" in table:
        raw = table["next"]
        if isinstance(raw, str):
            raw = {raw: 1.0}
        raw = as_table((*path, "next"), raw)
        nxt = {k: as_probability((*path, "next", k), v, "a probability") for k, v in raw.items()}
        total = sum(nxt.values())
        if not nxt or abs(total - 1) > 1e-6:
            raise BadKeyError((*path, "next"), f"next's probabilities must add up to 1, not {total:g}")
    return nxt


def _next_by_state(
    path: Sequence[str], table: dict[str, Any], program: Program, until: str | None
) -> dict[str, str]:
    """``next_by_state``: the robot's state → the intention that follows (with ``until``)."""
    by_state: dict[str, str] = {}
    if "next_by_state" in table:
        raw = as_table((*path, "next_by_state"), table["next_by_state"])
        for state, follow in raw.items():
            as_state((*path, "next_by_state", state), state, program, "next_by_state's")
            if not isinstance(follow, str):
                raise BadKeyError((*path, "next_by_state", state), "next_by_state maps a state to "
                                                            "an intention's name")
            by_state[state] = follow
        if until is None:
            raise BadKeyError((*path, "next_by_state"), "next_by_state needs until")
    return by_state


def _check_ending(
    path: Sequence[str], duration: Duration | None, until: str | None,
    nxt: Mapping[str, float], by_state: Mapping[str, str],
) -> None:
    """An error unless the intention ends one way (``duration_ms`` or ``until``) and, if it
    ends, says what follows one way (``next`` or ``next_by_state``)."""
    if until is not None and duration is not None:
        raise BadKeyError((*path, "until"), "an intention ends by duration_ms or by until, not both")
    if (duration is not None or until is not None) and not nxt and not by_state:
        raise BadKeyError(path, f"intention '{path[-1]}' ends but says nothing about what follows (next)")
    if nxt and by_state:
        raise BadKeyError((*path, "next"), "give next or next_by_state, not both")


def _visits(path: Sequence[str], table: dict[str, Any]) -> tuple[int | None, bool]:
    """``(times, back_taps)``: how often the intention may be entered, and whether the
    person taps Go back during it."""
    times = table.get("times")
    if times is not None and (isinstance(times, bool) or not isinstance(times, int) or times < 1):
        raise BadKeyError((*path, "times"), f"times must be a whole number >= 1, not {shown(times)}")
    back_taps = table.get("back_taps", True)
    if not isinstance(back_taps, bool):
        raise BadKeyError((*path, "back_taps"), "back_taps must be true or false")
    return times, back_taps
