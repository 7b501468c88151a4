"""Sensor models: how a scenario's sensor values are drawn, the paper's way or ours.

The paper's simulator (Sec. IV-B) draws each input per intention from its
distribution; a scenario file may say more (speech pauses, missing readings,
leaving the camera's view, a room level, jitter), which ``realistic`` keeps
and ``paper`` drops (:func:`with_sensor_model`).
"""

from __future__ import annotations

from dataclasses import replace

from sortsketch.simulation.scenario.model import Scenario

__all__ = ["SENSOR_MODELS", "with_sensor_model"]

SENSOR_MODELS = ("paper", "realistic")
"""How sensor values are drawn (:func:`with_sensor_model`): ``paper``, per intention as the
paper describes (Sec. IV-B: no pauses, no dropouts, no room, no leaving the camera's view);
``realistic``, everything the scenario says."""


def with_sensor_model(scenario: Scenario, model: str) -> Scenario:
    """``scenario`` with its sensors drawn as ``model`` says (one of :data:`SENSOR_MODELS`).

    ``paper``: every input drawn per intention from its distribution, as the
    paper's simulator does (Sec. IV-B): no speech pauses, no missing readings,
    no leaving the camera's view and no room level of ``[person]`` (a room the
    caller gives :class:`~sortsketch.simulation.user.SimulatedUser` still
    applies). ``realistic``: the scenario unchanged.

    Raises:
        UsageError: an unknown model.
    """
    from sortsketch.errors import UsageError

    if model not in SENSOR_MODELS:
        raise UsageError(f"unknown sensor model '{model[:40]}' (models: {', '.join(SENSOR_MODELS)})")
    if model == "realistic":
        return scenario
    plain = {
        name: replace(it, inputs={k: replace(d, pauses=None, missing=0.0)
                                  for k, d in it.inputs.items()})
        for name, it in scenario.intentions.items()
    }
    open_loop = None if scenario.open_loop is None else with_sensor_model(scenario.open_loop, model)
    return replace(scenario, intentions=plain, out_of_view=None, background_db={}, jitter={},
                   open_loop=open_loop)
