"""People as the paper saw them (Sec. IV-C, V): named behaviours to switch on in any scenario.

The paper's analysis of its user study names what made repair fail: people
who did not tap Go back when the robot skipped ahead, people who moved out of
the camera's view, noisier signals; and the lead's list adds taps that come
late or early. Each is a setting of the scenario format (version 3,
``docs/scenarios.md``); here each gets a name and the values we chose for it
(the paper gives no numbers for any of them), so that an experiment can switch
them on alone or together::

    scenario = with_behaviours(bundled_scenario("qa", program), program, ["go_along"])

:data:`BEHAVIOURS` holds the settings as a scenario file writes them (the
tables ``[feedback]`` and ``[person]``), applied through
:func:`~sortsketch.simulation.scenario.with_settings`, which checks them as
the parser does. Settings of inputs a sketch does not have are left out (a
room level on ``voiceLevel`` means nothing to the neck exercise).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sortsketch.errors import UsageError
from sortsketch.language import Program
from sortsketch.simulation.scenario import FACE_INPUTS, Scenario, with_settings

__all__ = ["BEHAVIOURS", "PEOPLE_MODELS", "Behaviour", "behaviours_of", "with_behaviours"]


@dataclass(frozen=True)
class Behaviour:
    """One behaviour: what it is (``description``) and its scenario ``settings``."""

    description: str
    settings: Mapping[str, Mapping[str, Any]]


BEHAVIOURS: dict[str, Behaviour] = {
    "go_along": Behaviour(
        "half the times the robot skips ahead, no Go back tap: the person follows the robot",
        {"feedback": {"go_along": 0.5}},
    ),
    "late": Behaviour(
        "half the taps come 1-3 s later than the person's reaction delay or patience",
        {"feedback": {"late": {"probability": 0.5, "ms": [1000, 3000]}}},
    ),
    "early": Behaviour(
        "half the Next taps come 0-0.5 s after the wish changed, not after the patience",
        {"feedback": {"early": {"probability": 0.5, "ms": [0, 500]}}},
    ),
    "out_of_view": Behaviour(
        "leaves the camera's view twice a minute for 1-5 s: the face inputs read NaN",
        {"person": {"out_of_view": {"per_min": 2, "ms": [1000, 5000]}}},
    ),
    "noisy_room": Behaviour(
        "a loud, variable room (-78 to -62 dB heard with the voice) and face angles "
        "jittered by N(0, 5 degrees)",
        {"person": {"background_db": {"voiceLevel": [-78, -62]},
                    "jitter": {"faceYawAngle": 5, "headTiltAngle": 5}}},
    ),
}
"""The behaviours by name, with our values (the paper gives none)."""

PEOPLE_MODELS: dict[str, tuple[str, ...]] = {
    "plain": (),
    "paper": tuple(BEHAVIOURS),
}
"""``--people-model``: ``plain`` (the scenario's person as written) or ``paper`` (every
behaviour of :data:`BEHAVIOURS` on, the people the paper's analysis describes)."""


def behaviours_of(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` checked against :data:`BEHAVIOURS`.

    Raises:
        UsageError: an unknown name (the message lists the known ones).
    """
    for name in names:
        if name not in BEHAVIOURS:
            raise UsageError(f"unknown behaviour '{name[:40]}' (behaviours: "
                             f"{', '.join(BEHAVIOURS)})")
    return tuple(names)


def _for_sketch(settings: Mapping[str, Mapping[str, Any]], program: Program
                ) -> dict[str, dict[str, Any]]:
    """``settings`` without the per-input entries (room levels, jitter, camera inputs) of
    inputs ``program`` does not have."""
    out: dict[str, dict[str, Any]] = {}
    for table, values in settings.items():
        out[table] = {}
        for key, value in values.items():
            if key in ("background_db", "jitter"):
                value = {k: v for k, v in value.items() if k in program.inputs}
            if key == "out_of_view" and not set(FACE_INPUTS) & set(program.inputs):
                continue
            out[table][key] = value
    return out


def with_behaviours(scenario: Scenario, program: Program, names: Sequence[str]) -> Scenario:
    """``scenario`` (for ``program``) with the behaviours ``names`` switched on, in order.

    Raises:
        UsageError: an unknown behaviour.
    """
    for name in behaviours_of(names):
        scenario = with_settings(scenario, program, _for_sketch(BEHAVIOURS[name].settings,
                                                                program))
    return scenario
