"""A museum-guide sketch with 10, 20 or 30 holes, and visitors to drive it.

The sketch (:func:`museum_source`) is one behaviour in seven states: idle →
noticed (someone in view) → greet → listen ⇄ explain ⇄ checkin → farewell.
Its thresholds and windows are holes: distances, yaw angles and voice levels,
debounce and averaging windows, four timeouts and three operator choices.
The 30-hole sketch has all of them; the 20- and 10-hole ones are the same
sketch with some holes made constants at their true values, so the true
setting is on every grid.

:func:`visitor_inputs` makes structured input traces: people who approach,
attend, talk, look away and leave, with sensor noise and missing faces
(``NaN`` distance and yaw for a few ticks, and while no one is in view).
Targets are the sketch's own state traces under :data:`TRUTH`.
"""

from __future__ import annotations

import numpy as np

TICK_MS = 100

# (name, distribution, initial value, true value), in the order they are made holes
HOLES: list[tuple[str, str, str, str]] = [
    # the 10-hole sketch
    ("nearDistance", "uniform(0.5, 3.0, step=0.1)", "1.0", "2.2"),
    ("nearWindow", "uniform(0, 2000, step=100)", "500", "800"),
    ("farDistance", "uniform(1.0, 5.0, step=0.2)", "3.0", "2.4"),
    ("leaveWindow", "uniform(0, 3000, step=100)", "1000", "1500"),
    ("maxEngagedYaw", "uniform(5, 60, step=5)", "30", "20"),
    ("engagedWindow", "uniform(0, 2000, step=100)", "300", "600"),
    ("minVoice", "uniform(-90, -30, step=2.5)", "-60", "-55"),
    ("silenceWindow", "uniform(0, 4000, step=100)", "1500", "2200"),
    ("explainTimeout", "uniform(5000, 30000, step=1000)", "15000", "12000"),
    ("interruptOnVoice", "bernoulli(0.5)", "false", "true"),
    # ... 20
    ("useAvgDistance", "bernoulli(0.5)", "false", "false"),
    ("distanceAvgWindow", "uniform(100, 2000, step=100)", "500", "700"),
    ("missingWindow", "uniform(0, 3000, step=100)", "1000", "2000"),
    ("minAvertedYaw", "uniform(10, 90, step=5)", "45", "35"),
    ("avertedWindow", "uniform(0, 3000, step=100)", "1000", "1200"),
    ("voiceWindow", "uniform(0, 1500, step=100)", "200", "300"),
    ("greetTimeout", "uniform(1000, 10000, step=500)", "4000", "3000"),
    ("checkinTimeout", "uniform(1000, 10000, step=500)", "5000", "6000"),
    ("farewellTimeout", "uniform(1000, 6000, step=500)", "3000", "2500"),
    ("requireLookToGreet", "bernoulli(0.5)", "false", "true"),
    # ... 30
    ("listenMaxYaw", "uniform(5, 60, step=5)", "30", "25"),
    ("listenEngagedWindow", "uniform(0, 2000, step=100)", "300", "500"),
    ("explainMinAvertedYaw", "uniform(10, 90, step=5)", "45", "40"),
    ("explainAvertedWindow", "uniform(0, 3000, step=100)", "1000", "1800"),
    ("checkinMinVoice", "uniform(-90, -30, step=2.5)", "-60", "-50"),
    ("checkinVoiceWindow", "uniform(0, 1500, step=100)", "200", "400"),
    ("noticeDistance", "uniform(1.0, 6.0, step=0.2)", "4.0", "3.6"),
    ("noticeWindow", "uniform(0, 2000, step=100)", "500", "300"),
    ("idleReturnWindow", "uniform(0, 5000, step=250)", "2000", "3000"),
    ("farewellOnAvert", "bernoulli(0.5)", "false", "true"),
]


def _parse(text: str) -> float | bool:
    return text == "true" if text in ("true", "false") else float(text)


TRUTH: dict[str, float | bool] = {name: _parse(true) for name, _, _, true in HOLES}
"""The true hole setting targets come from."""

BODY = """
let noticed = debounce(faceDistance < noticeDistance, noticeWindow);
let present = useAvgDistance
  ? average(faceDistance, distanceAvgWindow) < nearDistance
  : debounce(faceDistance < nearDistance, nearWindow);
let gone = debounce(!(faceDistance < farDistance), leaveWindow)
  || debounce(!(faceDistance >= 0), missingWindow);
let idleLong = debounce(!(faceDistance < noticeDistance), idleReturnWindow);
let looking = debounce(abs(faceYaw) < maxEngagedYaw, engagedWindow);
let averted = debounce(abs(faceYaw) > minAvertedYaw, avertedWindow);
let listenLooking = debounce(abs(faceYaw) < listenMaxYaw, listenEngagedWindow);
let explainAverted = debounce(abs(faceYaw) > explainMinAvertedYaw, explainAvertedWindow);
let speaking = debounce(voiceLevel > minVoice, voiceWindow);
let silent = debounce(voiceLevel <= minVoice, silenceWindow);
let checkinSpeaking = debounce(voiceLevel > checkinMinVoice, checkinVoiceWindow);

var elapsed = 0;
var spoke = false;

transition {
  elapsed = elapsed + 100;
  if (curState == "idle") {
    if (noticed) { elapsed = 0; return "noticed"; }
  } else if (curState == "noticed") {
    if (present && (!requireLookToGreet || looking)) { elapsed = 0; say("Hello!"); return "greet"; }
    if (idleLong) { elapsed = 0; return "idle"; }
  } else if (curState == "greet") {
    if (gone) { elapsed = 0; return "idle"; }
    if (sayFinished || elapsed >= greetTimeout) { elapsed = 0; spoke = false; return "listen"; }
  } else if (curState == "listen") {
    if (gone) { elapsed = 0; say("Goodbye!"); return "farewell"; }
    if (speaking) { spoke = true; }
    if (spoke && silent && listenLooking) { elapsed = 0; say("Let me tell you."); return "explain"; }
    if (!spoke && elapsed >= checkinTimeout) { elapsed = 0; say("Any questions?"); return "checkin"; }
  } else if (curState == "explain") {
    if (gone) { elapsed = 0; say("Goodbye!"); return "farewell"; }
    if (interruptOnVoice && speaking) { elapsed = 0; spoke = false; return "listen"; }
    if (explainAverted || elapsed >= explainTimeout) { elapsed = 0; say("Any questions?"); return "checkin"; }
  } else if (curState == "checkin") {
    if (gone) { elapsed = 0; say("Goodbye!"); return "farewell"; }
    if (checkinSpeaking) { elapsed = 0; spoke = false; return "listen"; }
    if (farewellOnAvert && averted) { elapsed = 0; say("Goodbye!"); return "farewell"; }
    if (elapsed >= checkinTimeout) { elapsed = 0; say("Let me tell you more."); return "explain"; }
  } else if (curState == "farewell") {
    if (elapsed >= farewellTimeout) { elapsed = 0; return "idle"; }
  }
}
"""


def museum_source(n_holes: int) -> str:
    """The museum guide with its first ``n_holes`` holes (10, 20 or 30; the rest
    are constants at their true values)."""
    if not 1 <= n_holes <= len(HOLES):
        raise ValueError(f"n_holes must be 1..{len(HOLES)}")
    lines = [
        f"program museum{n_holes};",
        f"tick {TICK_MS};",
        'states "idle", "noticed", "greet", "listen", "explain", "checkin", "farewell";',
        "input faceDistance: number;  // metres, NaN when no face is seen",
        "input faceYaw: number;       // degrees, 0 = looking at the robot, NaN when no face",
        "input voiceLevel: number;    // dB",
        "input sayFinished: event;",
        "output say: string;",
    ]
    for i, (name, dist, init, true) in enumerate(HOLES):
        if i < n_holes:
            lines.append(f"hole {name} ~ {dist} = {init};")
        else:
            lines.append(f"const {name} = {true};")
    return "\n".join(lines) + "\n" + BODY


def visitor_inputs(rng: np.random.Generator, n_ticks: int) -> dict[str, np.ndarray]:
    """Visitors one after another: each approaches, attends, talks, looks away and leaves.

    Shapes ``(n_ticks,)``. Distance and yaw are ``NaN`` while no one is in view
    and for short dropouts (missing faces); all signals carry sensor noise.
    """
    dist = np.full(n_ticks, np.nan)
    yaw = np.full(n_ticks, np.nan)
    voice = rng.normal(-80, 4, n_ticks)
    t = int(rng.integers(10, 60))
    while t < n_ticks:
        # approach from ~5 m to a viewing distance
        stop = float(rng.uniform(0.8, 2.0))
        steps = int(rng.integers(20, 60))
        seg = slice(t, min(t + steps, n_ticks))
        n = seg.stop - seg.start
        dist[seg] = np.linspace(5.0, stop, steps)[:n]
        yaw[seg] = rng.normal(rng.uniform(-30, 30), 8, n)
        t = seg.stop
        # engaged: phases of attending, talking and looking away
        for _ in range(int(rng.integers(2, 6))):
            if t >= n_ticks:
                break
            phase = rng.choice(["attend", "talk", "away"], p=[0.4, 0.35, 0.25])
            length = int(rng.integers(15, 80))
            seg = slice(t, min(t + length, n_ticks))
            n = seg.stop - seg.start
            dist[seg] = stop + rng.normal(0, 0.1, n)
            if phase == "away":
                yaw[seg] = rng.choice([-1, 1]) * rng.uniform(35, 80) + rng.normal(0, 5, n)
            else:
                yaw[seg] = rng.normal(0, rng.uniform(3, 15), n)
            if phase == "talk":
                on = np.repeat(rng.random(n // 5 + 1) < 0.6, 5)[:n]
                voice[seg] = np.where(on, rng.normal(-48, 5, n), voice[seg])
            t = seg.stop
        # leave
        steps = int(rng.integers(15, 50))
        seg = slice(t, min(t + steps, n_ticks))
        n = seg.stop - seg.start
        dist[seg] = np.linspace(stop, 6.0, steps)[:n]
        yaw[seg] = rng.normal(rng.choice([-1, 1]) * 60, 10, n)
        t = seg.stop + int(rng.integers(20, 120))  # nobody in view
    # missing faces: short dropouts
    for start in np.flatnonzero(rng.random(n_ticks) < 0.02):
        drop = slice(int(start), int(start) + int(rng.integers(1, 6)))
        dist[drop] = np.nan
        yaw[drop] = np.nan
    dist = dist + rng.normal(0, 0.05, n_ticks)
    say_finished = rng.random(n_ticks) < 0.03
    return {"faceDistance": dist, "faceYaw": yaw, "voiceLevel": voice, "sayFinished": say_finished}
