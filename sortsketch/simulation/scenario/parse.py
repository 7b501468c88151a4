"""Parsing a scenario file: TOML text to a checked :class:`Scenario`, or one located error.

:func:`parse_scenario` reads the TOML (:mod:`tomllib`), checks the format and
version, reads each table (:mod:`~sortsketch.simulation.scenario.intentions`,
:mod:`~sortsketch.simulation.scenario.person`), applies ``[open_loop]`` over the
rest, and turns a problem's key path into ``FILE:LINE: error: MESSAGE``
(:mod:`~sortsketch.simulation.scenario.locate`).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from sortsketch.errors import SortsketchError, TraceFormatError
from sortsketch.language import Program
from sortsketch.repair.speech import MIN_SPEECH_MS, MS_PER_CHAR
from sortsketch.simulation.scenario.checks import (
    BadKeyError,
    as_duration,
    as_finite,
    as_probability,
    as_state,
    as_table,
    check_keys,
    name_list,
    shown,
)
from sortsketch.simulation.scenario.intentions import read_inputs, read_intention
from sortsketch.simulation.scenario.locate import line_of
from sortsketch.simulation.scenario.model import (
    FORMAT,
    READS,
    Duration,
    Intention,
    Scenario,
    Sometimes,
)
from sortsketch.simulation.scenario.person import (
    FEEDBACK_V3,
    read_feedback,
    read_miss,
    read_person,
    read_sometimes,
)

__all__ = ["load_scenario", "parse_scenario"]


_TOP_KEYS = {
    "format", "version", "description", "start", "max_s", "final", "final_s",
    "accept_final", "feedback", "speech", "reference", "inputs", "intentions", "open_loop",
    "person",
}
_SPEECH_KEYS = {"ms_per_char", "min_ms", "utterance_ms"}
_OPEN_LOOP_KEYS = {"changes", "tail_ms", "start", "max_s", "speech", "intentions"}


def parse_scenario(
    text: str, program: Program, path: str = "<scenario>", *, strict_reference: bool = True
) -> Scenario:
    """Parse and check scenario ``text`` against ``program``.

    ``strict_reference=False`` ignores ``[reference]`` holes the sketch lacks (a
    bundled task's scenario for a cut-down copy of its sketch, e.g. the README's).

    Raises:
        TraceFormatError: ``PATH:LINE: error: ...`` (or ``PATH: error: ...`` when
            the problem has no line, e.g. a missing key).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        message = str(e)
        found = re.search(r"\(at line (\d+), column \d+\)", message)
        line = int(found.group(1)) if found else None
        message = re.sub(r"\s*\(at (line \d+, column \d+|end of document)\)", "", message)
        raise TraceFormatError(path, line, f"not valid TOML: {message}") from None
    try:
        return _build(data, program, path, strict_reference)
    except BadKeyError as bad:
        raise TraceFormatError(path, line_of(text, bad.path), bad.message) from None


def load_scenario(path: str | Path, program: Program) -> Scenario:
    """Read and check the scenario file ``path`` for ``program`` (within the data limits)."""
    from sortsketch.limits import read_input_bytes

    data = read_input_bytes(path, "scenario")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise TraceFormatError(str(path), None, f"not UTF-8 text (byte {e.start})") from None
    return parse_scenario(text, program, str(path))


def _build(data: dict[str, Any], program: Program, path: str, strict: bool) -> Scenario:
    """The scenario ``data`` (parsed TOML) describes, checked against ``program``, its
    tables read in file-format order so that the first problem reported is the same
    whichever reader finds it."""
    check_keys((), data, _TOP_KEYS)
    _check_version(data)
    intentions, start = _intentions(data, program)
    max_ms, final, final_ms, accept = _ending(data, program)
    reaction, patience, miss, wrong = read_feedback(data.get("feedback", {}))
    per_char, min_ms, utterance = _speech(data)
    miss_by, go_along, late, early = _feedback_v3(data)
    away, rooms, jitter = read_person(data.get("person", {}), program)
    scenario = Scenario(
        path, program.name, start, intentions, max_ms, final, final_ms, accept,
        reaction, patience, miss, wrong, per_char, min_ms,
        _reference(data.get("reference", {}), program, strict), utterance,
        miss_by=miss_by, go_along=go_along, late=late, early=early, out_of_view=away,
        background_db=rooms, jitter=jitter,
    )
    if "open_loop" in data:
        scenario = replace(scenario, open_loop=_open_loop(data, program, path, strict))
    return scenario


def _check_version(data: dict[str, Any]) -> None:
    """An error unless ``data`` is a scenario of a version read here that uses only the
    keys its version has."""
    if data.get("format") != FORMAT:
        raise BadKeyError(("format",), f"not a scenario: format must be \"{FORMAT}\"")
    version = data.get("version")
    if isinstance(version, bool) or version not in READS:
        raise BadKeyError(("version",), f"scenario version {shown(version)} is not supported "
                                 f"(this sortsketch reads versions "
                                 f"{', '.join(map(str, READS))})")
    if version < 2:
        for newer in (("open_loop",), ("speech", "utterance_ms")):
            if _holds(data, newer):
                raise BadKeyError(newer, f"{'.'.join(newer)} needs version = 2")
    if version < 3:
        feedback = data.get("feedback")
        newer3: list[tuple[str, ...]] = [("person",), *(("feedback", k) for k in FEEDBACK_V3)]
        if isinstance(feedback, dict) and isinstance(feedback.get("miss"), dict):
            newer3.append(("feedback", "miss"))
        for at in newer3:
            if _holds(data, at):
                what = "a per-button miss" if at == ("feedback", "miss") else ".".join(at)
                raise BadKeyError(at, f"{what} needs version = 3")


def _intentions(data: dict[str, Any], program: Program) -> tuple[dict[str, Intention], str]:
    """``([intentions.NAME] by name, start)``: every intention read over the ``[inputs]``
    defaults, each one that follows another defined, and the one the person starts in."""
    defaults = read_inputs(("inputs",), data.get("inputs", {}), program)
    raw = as_table(("intentions",), data.get("intentions", {}))
    if not raw:
        raise BadKeyError(("intentions",), "a scenario needs at least one [intentions.NAME]")
    intentions = {name: read_intention(name, table, program, defaults) for name, table in raw.items()}
    for it in intentions.values():
        for key, names in (("next", list(it.next)), ("next_by_state", list(it.next_by_state.values()))):
            for follow in names:
                if follow not in intentions:
                    at = ("intentions", it.name, key)
                    raise BadKeyError(at, f"unknown intention '{follow}' (intentions: "
                                   f"{name_list(list(intentions))})")
    start = data.get("start", next(iter(intentions)))
    if not isinstance(start, str) or start not in intentions:
        raise BadKeyError(("start",), f"start must name an intention ({name_list(list(intentions))})")
    return intentions, start


def _ending(
    data: dict[str, Any], program: Program
) -> tuple[float, tuple[str, ...], float, bool]:
    """``(max_ms, final, final_ms, accept_final)``: how the interaction ends."""
    max_s = as_finite(("max_s",), data.get("max_s", 120), "max_s")
    if not 0 < max_s <= 24 * 3600:
        raise BadKeyError(("max_s",), f"max_s must be in (0, 86400], not {max_s:g}")
    final_raw = data.get("final", [program.states[-1]])
    if not isinstance(final_raw, list):
        raise BadKeyError(("final",), "final must be a list of states")
    final = tuple(as_state(("final",), s, program, "final state") for s in final_raw)
    final_s = as_finite(("final_s",), data.get("final_s", 2), "final_s")
    if not 0 <= final_s <= 3600:
        raise BadKeyError(("final_s",), f"final_s must be in [0, 3600], not {final_s:g}")
    accept = data.get("accept_final", False)
    if not isinstance(accept, bool):
        raise BadKeyError(("accept_final",), "accept_final must be true or false")
    return max_s * 1000, final, final_s * 1000, accept


def _speech(data: dict[str, Any]) -> tuple[float, float, Duration | None]:
    """``[speech]``: ``(ms_per_char, min_ms, utterance)``, how long the robot's speech lasts."""
    speech = as_table(("speech",), data.get("speech", {}))
    check_keys(("speech",), speech, _SPEECH_KEYS)
    per_char = as_finite(("speech", "ms_per_char"), speech.get("ms_per_char", MS_PER_CHAR),
                          "ms_per_char")
    min_ms = as_finite(("speech", "min_ms"), speech.get("min_ms", MIN_SPEECH_MS), "min_ms")
    if per_char < 0 or min_ms < 0:
        raise BadKeyError(("speech",), "speech durations must be >= 0")
    utterance = None
    if "utterance_ms" in speech:
        utterance = as_duration(("speech", "utterance_ms"), speech["utterance_ms"],
                              "an utterance's length")
    return per_char, min_ms, utterance


def _feedback_v3(
    data: dict[str, Any]
) -> tuple[dict[str, float], float, Sometimes | None, Sometimes | None]:
    """``[feedback]``'s version-3 keys: ``(miss_by, go_along, late, early)``."""
    feedback = as_table(("feedback",), data.get("feedback", {}))
    _, miss_by = read_miss(feedback.get("miss", 0.0))
    go_along = as_probability(("feedback", "go_along"), feedback.get("go_along", 0.0), "go_along")
    late = early = None
    if "late" in feedback:
        late = read_sometimes(("feedback", "late"), feedback["late"])
    if "early" in feedback:
        early = read_sometimes(("feedback", "early"), feedback["early"])
    return miss_by, go_along, late, early


def _open_loop(data: dict[str, Any], program: Program, path: str, strict: bool) -> Scenario:
    """The scenario with ``[open_loop]`` applied: its ``start``, ``max_s``, ``speech`` keys and
    ``intentions.NAME`` keys replace the file's; ``changes`` and ``tail_ms`` set the stop rule.

    A problem in a replaced value is located at its ``[open_loop]`` line.
    """
    over = as_table(("open_loop",), data["open_loop"])
    check_keys(("open_loop",), over, _OPEN_LOOP_KEYS)
    merged = {key: value for key, value in data.items() if key != "open_loop"}
    for key in ("start", "max_s"):
        if key in over:
            merged[key] = over[key]
    if "speech" in over:
        merged["speech"] = {**as_table(("speech",), data.get("speech", {})),
                            **as_table(("open_loop", "speech"), over["speech"])}
    if "intentions" in over:
        own = as_table(("intentions",), data.get("intentions", {}))
        changed = as_table(("open_loop", "intentions"), over["intentions"])
        intentions = dict(own)
        for name, table in changed.items():
            if name not in own:
                raise BadKeyError(("open_loop", "intentions", name),
                                   f"[open_loop] changes intention '{name}', which the scenario "
                                   f"does not define ({name_list(list(own))})")
            intentions[name] = {**as_table(("intentions", name), own[name]),
                                **as_table(("open_loop", "intentions", name), table)}
        merged["intentions"] = intentions
    try:
        scenario = _build(merged, program, path, strict)
    except BadKeyError as bad:
        if _holds(over, bad.path):
            raise BadKeyError(("open_loop", *bad.path), bad.message) from None
        raise
    changes = over.get("changes")
    if changes is not None and (isinstance(changes, bool) or not isinstance(changes, int)
                                or changes < 1):
        raise BadKeyError(("open_loop", "changes"), "changes must be a whole number >= 1, "
                                                     f"not {shown(changes)}")
    tail = as_duration(("open_loop", "tail_ms"), over.get("tail_ms", 1000), "tail_ms")
    if tail.low != tail.high:
        raise BadKeyError(("open_loop", "tail_ms"), "tail_ms must be one number of ms")
    return replace(scenario, stop_changes=changes, tail_ms=tail.low)


def _reference(table: Any, program: Program, strict: bool) -> dict[str, Any]:
    table = as_table(("reference",), table)
    out: dict[str, Any] = {}
    names = [h.name for h in program.holes]
    for name, value in table.items():
        if name not in names:
            if not strict:
                continue
            raise BadKeyError(("reference", name), f"unknown hole '{name}' ({name_list(names)})")
        try:
            out[name] = program.hole(name).check_value(value)
        except SortsketchError as e:
            raise BadKeyError(("reference", name), str(e)) from None
    return out


def _holds(table: Any, path: Sequence[str]) -> bool:
    """Whether the nested ``table`` has a value at ``path`` or at one of its prefixes."""
    for key in path:
        if not isinstance(table, dict) or key not in table:
            return False
        table = table[key]
    return True
