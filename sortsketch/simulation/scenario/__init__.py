"""Scenario files: a simulated person for any sketch, written as TOML (format version 2).

A scenario says who the robot meets: the person's **intentions** (what they
are doing), how long each lasts and what follows it, what every sensor input
of the sketch reads during each one, which state the person wants the robot
to be in, and how they give feedback. :class:`~sortsketch.simulation.user.SimulatedUser`
runs any sketch against any scenario; the three bundled tasks are three
bundled scenario files (``sortsketch/scenarios/*.toml``). The format is
documented in ``docs/scenarios.md``; in short::

    format = "sortsketch-scenario"
    version = 3                  # 1 and 2 are read too (no [person], no [open_loop], ...)
    start = "engaged"            # the first intention
    max_s = 120                  # the interaction's cap
    final = ["stop"]             # over this long after the robot reaches one:
    final_s = 2
    accept_final = true          # once the robot is in a final state, the person wants it

    [feedback]
    reaction_ms = [700, 1500]    # noticing the robot is wrong (uniform bounds)
    patience_ms = [1500, 3000]   # waiting for the robot to move on before Next
    miss = 0.0                   # probability of missing a tap (or { back = P, next = P })
    wrong = 0.0                  # probability of tapping the other button
    go_along = 0.0               # robot skipped ahead: follow it instead of tapping Go back
    late = { probability = 0.0, ms = [1000, 3000] }   # a tap this much later (version 3)
    early = { probability = 0.0, ms = [0, 300] }      # Next this soon, not after patience

    [person]                     # version 3: who the person is beyond their intentions
    out_of_view = { per_min = 0.0, ms = [1000, 4000] }   # leaves the camera: face inputs NaN
    background_db = { voiceLevel = [-78, -62] }          # a noisier room on an input
    jitter = { faceYawAngle = 5 }                        # noisier readings: + N(0, SD)

    [reference]                  # a well-behaved robot's holes (open-loop runs)
    maxEngagedAngle = 20

    [inputs]                     # defaults for every intention
    voiceLevel = { uniform = [-90, -75] }

    [intentions.engaged]
    want = "read"                # a state, or "next" (the state after the wanted one)
    duration_ms = [3000, 7000]
    next = { looking_away = 0.5, speaking = 0.5 }
    inputs.faceYawAngle = { uniform = [-10, 10] }

    [open_loop]                  # the Fig. 5 experiment's traces (paper Sec. IV-B)
    changes = 5                  # stop once the truth has changed this often ...
    tail_ms = 1000               # ... this long after that change
    speech = { utterance_ms = [2200, 3200] }   # each sentence U(2.2, 3.2) s
    intentions.engaged = { times = 3 }         # at most two pauses

``[open_loop]`` is the setup of the open-loop traces, over the rest of the
file: the experiment's person is the closed-loop one with these settings
replaced (:attr:`Scenario.open_loop`), so the paper's fixed stop rule and
timing do not change the repair sessions.

TOML because the standard library reads it (:mod:`tomllib`), it has
comments, and it has tables for the nested per-intention sections; JSON has
no comments and YAML needs a dependency. tomllib gives no positions for
values, so a bad value's line is found by a scan of the text for its table
and key (:mod:`~sortsketch.simulation.scenario.locate`); every error is
``FILE:LINE: error: MESSAGE``.

Names in a scenario (intentions, inputs, states) are names, never paths.

The package, one module per stage: :mod:`~.model` (the checked data),
:mod:`~.parse` (TOML to a scenario, with :mod:`~.checks`, :mod:`~.distributions`,
:mod:`~.intentions`, :mod:`~.person` reading its tables and :mod:`~.locate`
placing errors), :mod:`~.sensors` (the paper's sensor model or ours),
:mod:`~.bundled` (the bundled tasks' scenarios) and :mod:`~.template` (a
starting scenario). This module re-exports their public names.
"""

from __future__ import annotations

from sortsketch.simulation.scenario.bundled import (
    bundled_scenario,
    bundled_scenario_names,
    bundled_scenario_text,
    scenario_for,
)
from sortsketch.simulation.scenario.model import (
    FACE_INPUTS,
    FORMAT,
    MAX_MS,
    READS,
    SPEAKER_INPUT,
    VERSION,
    Distribution,
    Duration,
    Intention,
    OutOfView,
    Pauses,
    Scenario,
    Sometimes,
    sensor_inputs,
)
from sortsketch.simulation.scenario.parse import load_scenario, parse_scenario
from sortsketch.simulation.scenario.person import with_settings
from sortsketch.simulation.scenario.sensors import SENSOR_MODELS, with_sensor_model
from sortsketch.simulation.scenario.template import scenario_template

__all__ = [
    "FACE_INPUTS",
    "FORMAT",
    "MAX_MS",
    "READS",
    "SENSOR_MODELS",
    "SPEAKER_INPUT",
    "VERSION",
    "Distribution",
    "Duration",
    "Intention",
    "OutOfView",
    "Pauses",
    "Scenario",
    "Sometimes",
    "bundled_scenario",
    "bundled_scenario_names",
    "bundled_scenario_text",
    "load_scenario",
    "parse_scenario",
    "scenario_for",
    "scenario_template",
    "sensor_inputs",
    "with_sensor_model",
    "with_settings",
]
