"""The devices and services a run talks to, installed as ``sortsketch.drivers``.

Camera, microphone, speech, arm, touchscreen, ROS 2, recording, replay and the
simulated user. Each ``make_<x>_driver(config)`` checks its configuration and
returns a :class:`~sortsketch.runtime.run.Driver`: sink observable in, source out.
"""
