"""Simulated humans for the bundled sketches.

- :func:`simulate` (open loop, paper Sec. IV-B): an intention process, the
  ground-truth state trace and the sensor inputs it implies; no robot in the
  loop. :func:`noisy_truth` jitters the truth as a noisy corrector would,
  :func:`write_simulation` stores a simulation as a JSONL recording.
- :class:`SimulatedUser` (closed loop): a person reacting to the running
  robot tick by tick, tapping Go back / Next when it gets things wrong, and
  standing in for the robot's speaker; :func:`run_closed_loop` runs a sketch
  against one.
"""

from sortsketch.simulation.humans import TASKS, Simulation, noisy_truth, simulate, write_simulation
from sortsketch.simulation.user import ClosedLoopRun, SimulatedUser, run_closed_loop

__all__ = [
    "TASKS",
    "ClosedLoopRun",
    "SimulatedUser",
    "Simulation",
    "noisy_truth",
    "run_closed_loop",
    "simulate",
    "write_simulation",
]
