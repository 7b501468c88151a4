"""Hole settings inside each bundled sketch's best region for the simulated users.

Hand-picked (see the docstring of ``sortsketch.simulation.humans``); the
sketches' initial holes sit outside these regions. Shared by the simulator tests.
"""

from __future__ import annotations

GOOD_HOLES: dict[str, dict[str, float | bool]] = {
    "storytelling": {
        "maxEngagedAngle": 20,
        "engagedWindow": 0,
        "minSpeakingLevel": -70,
        "speakingWindow": 200,
        "useAvgOp": False,
    },
    "neck": {"minTiltAngle": 10, "tiltWindow": 1000, "useAvgOp": False},
    "qa": {
        "minVoiceLevel": -70,
        "voiceWindow": 200,
        "silenceTimeout": 500,
        "maxEngagedAngle": 15,
        "engagedWindow": 500,
        "minDisengagedAngle": 20,
        "disengagedTimeout": 0,
    },
}
