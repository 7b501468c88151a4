"""Simulated people: one generic simulator, driven by scenario files.

- :mod:`~sortsketch.simulation.scenario`: the scenario format (TOML): who the
  robot meets, for any sketch; the bundled tasks' scenarios.
- :class:`SimulatedUser` (closed loop): a scenario's person reacting to the
  running robot tick by tick, tapping Go back / Next when it gets things wrong,
  and standing in for the robot's speaker; :func:`run_closed_loop` runs a sketch
  against one.
- :func:`simulate` / :func:`simulate_scenario` (open loop, paper Sec. IV-B): the
  same person with a well-behaved robot and no taps: inputs and ground truth;
  :func:`noisy_truth` jitters the truth as a noisy corrector would,
  :func:`write_simulation` stores a simulation as a JSONL recording.
"""

from sortsketch.simulation.humans import (
    TASKS,
    Simulation,
    noisy_truth,
    simulate,
    simulate_scenario,
    write_simulation,
)
from sortsketch.simulation.scenario import Scenario, load_scenario, parse_scenario
from sortsketch.simulation.user import ClosedLoopRun, SimulatedUser, run_closed_loop, user_for_task

__all__ = [
    "TASKS",
    "ClosedLoopRun",
    "Scenario",
    "SimulatedUser",
    "Simulation",
    "load_scenario",
    "noisy_truth",
    "parse_scenario",
    "run_closed_loop",
    "simulate",
    "simulate_scenario",
    "user_for_task",
    "write_simulation",
]
