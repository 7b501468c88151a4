"""The paper's Fig. 1 session: interactions, their replay, and the repair loop around them.

It sits on :mod:`sortsketch.runtime` (``run(main, drivers)``, ``make_main``, ticks) and
uses the repair pipeline and the concrete drivers, which the runtime does not:

- :mod:`~sortsketch.session.interactions`: one interaction on virtual time
  (:func:`interact`), on real time with the face page (:class:`RealtimeInteraction`),
  or on the robot (:class:`RobotInteraction`);
- :mod:`~sortsketch.session.replay`: a recording run back through ``main``;
- :mod:`~sortsketch.session.loop`: :func:`repair_loop`, the loop itself;
- :mod:`~sortsketch.session.robot`: the robot's devices, built from the flags and opened
  in order;
- :mod:`~sortsketch.session.ros`: runs and interactions on a ROS 2 robot.
"""

from sortsketch.session.interactions import (
    Interact,
    Interaction,
    RealtimeInteraction,
    RobotInteraction,
    interact,
)
from sortsketch.session.loop import Iteration, repair_loop
from sortsketch.session.replay import Replayed, recorded_outputs, replay

__all__ = [
    "Interact",
    "Interaction",
    "Iteration",
    "RealtimeInteraction",
    "Replayed",
    "RobotInteraction",
    "interact",
    "recorded_outputs",
    "repair_loop",
    "replay",
]
