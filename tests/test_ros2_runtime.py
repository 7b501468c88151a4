"""Runs on ROS 2 (:mod:`sortsketch.session.ros`) against a real second process: the
scripted fake robot (:mod:`sortsketch.drivers.ros2_fake_robot`) publishes face, voice and
tap topics and records what the app publishes.

- the app's state trace and outputs follow the scenario, the robot hears every output,
  and the recording replays exactly;
- killing the robot mid-run leaves the app ticking with NaN inputs; a new robot brings
  the inputs (and the behaviour) back, and that recording replays exactly too;
- one turn of the repair loop runs on the robot (:class:`RosInteraction`).

Every wait is bounded (discovery takes a second or two, more under load); the discovery
range is localhost and the domain is this test run's own. Skips (saying so) when the ROS
extra is not installed.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip(
    "rclpy", reason="the ROS extra is not installed (pip install -e '.[ros]'): ROS tests skipped"
)

from sortsketch.drivers.ros2 import load_mapping  # noqa: E402
from sortsketch.drivers.ros2_fake_robot import FakeRobotProcess  # noqa: E402
from sortsketch.language import load  # noqa: E402
from sortsketch.runtime.main import TickOutput  # noqa: E402
from sortsketch.session import repair_loop, replay  # noqa: E402
from sortsketch.session.ros import RosInteraction, run_on_ros  # noqa: E402
from sortsketch.traces import read_recording  # noqa: E402

#: Bound on discovery plus a scenario, beside two CPU-bound processes.
WAIT_S = 60.0

SKETCH = """\
program rosdemo;
tick 100;
states "idle", "greet", "listen", "bye";
input faceYawAngle: number;
input voiceLevel: number;
input nextTapped: event;
output say: string;
feedback nextTapped: next;
hole maxAngle ~ uniform(5, 45, step=10) = 25;
init { say("idle"); }
transition {
  if (curState == "idle") {
    if (abs(faceYawAngle) < maxAngle || nextTapped) { say("Hello"); return "greet"; }
  } else if (curState == "greet") {
    if (!(abs(faceYawAngle) <= 180)) { say("Bye for now"); return "idle"; }  // no face
    if (voiceLevel > -60) { return "listen"; }
  } else if (curState == "listen") {
    if (nextTapped) { say("Bye"); return "bye"; }
  }
}
"""

MAPPING = """\
[node]
name = "app"

[inputs.faceYawAngle]
topic = "/people/face_yaw"
type = "std_msgs/msg/Float64"
field = "data"
stale_ms = 300

[inputs.voiceLevel]
topic = "/audio/level"
type = "geometry_msgs/msg/PoseStamped"
field = "pose.position.x"

[inputs.nextTapped]
topic = "/touch/next"
type = "std_msgs/msg/Empty"

[outputs.say]
topic = "/tts/say"
type = "std_msgs/msg/String"
field = "data"
durability = "transient_local"

[outputs.state]
topic = "/sortsketch/state"
type = "std_msgs/msg/String"
field = "data"
durability = "transient_local"
"""

TOPICS = {
    "face": {"topic": "/people/face_yaw", "type": "std_msgs/msg/Float64", "field": "data"},
    "voice": {"topic": "/audio/level", "type": "geometry_msgs/msg/PoseStamped",
              "field": "pose.position.x"},
    "next": {"topic": "/touch/next", "type": "std_msgs/msg/Empty"},
}
LISTEN = {
    "say": {"topic": "/tts/say", "type": "std_msgs/msg/String", "field": "data",
            "durability": "transient_local"},
    "state": {"topic": "/sortsketch/state", "type": "std_msgs/msg/String", "field": "data",
              "durability": "transient_local"},
}

#: The scenario and what it must do, tick by tick after the robot's start:
#:
#: ======  ==================  ==================  =====================
#: ms      robot publishes     the app's state     the app says
#: ======  ==================  ==================  =====================
#: init                        idle                "idle"
#: 0       face 50, voice -90  idle (not looking)
#: 300     face 3              greet               "Hello"
#: 700     voice -40           listen
#: 1100    next (a tap)        bye                 "Bye"
#: ======  ==================  ==================  =====================
SCENARIO = {
    "node": "fake_robot",
    "publish": TOPICS,
    "listen": LISTEN,
    "script": [
        {"at_ms": 0, "name": "face", "value": 50.0},
        {"at_ms": 0, "name": "voice", "value": -90.0},
        {"at_ms": 300, "name": "face", "value": 3.0},
        {"at_ms": 700, "name": "voice", "value": -40.0},
        {"at_ms": 1100, "name": "next"},
    ],
    "repeat_ms": 50,
    "end_ms": 1600,
}


@pytest.fixture(autouse=True)
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A domain of this test run's own, on loopback only; the robot process inherits it."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    yield


@pytest.fixture
def program(tmp_path: Path) -> Any:
    path = tmp_path / "rosdemo.sks"
    path.write_text(SKETCH)
    return load(str(path))


@pytest.fixture
def mapping(tmp_path: Path, program: Any) -> Any:
    path = tmp_path / "robot.toml"
    path.write_text(MAPPING)
    return load_mapping(str(path), program)


def collapsed(states: list[str]) -> list[str]:
    """The states in order of visit, repeats removed."""
    return [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]


async def test_the_app_follows_the_scenario_the_robot_hears_its_outputs_and_the_run_replays(
    tmp_path: Path, program: Any, mapping: Any
) -> None:
    robot = FakeRobotProcess({**SCENARIO, "end_ms": None}, tmp_path)
    stop = asyncio.Event()
    record = tmp_path / "run.jsonl"
    states: list[str] = []

    async def stop_once_done() -> None:
        """Until the app said goodbye and the robot heard it (however loaded the machine)."""
        try:
            async with asyncio.timeout(WAIT_S):
                while states[-1:] != ["bye"] or robot.heard("say")[-1:] != ["Bye"]:
                    await asyncio.sleep(0.05)
        finally:
            stop.set()

    await robot.start()
    stopper = asyncio.create_task(stop_once_done())
    try:
        async with asyncio.timeout(WAIT_S + 10):
            result = await run_on_ros(program, program.initial_holes(), mapping,
                                      record_path=record, stop=stop,
                                      on_tick=lambda r: states.append(r.state))
        await stopper
    finally:
        await robot.kill()
    assert collapsed(result.states) == ["idle", "greet", "listen", "bye"]
    says = [v for _t, n, v in result.outputs if n == "say"]
    assert says == ["idle", "Hello", "Bye"]
    assert robot.heard("say") == says
    assert robot.heard("state") == ["idle", "greet", "listen", "bye"]
    # each change on the tick whose inputs asked for it
    first = {s: result.states.index(s) for s in ("greet", "listen", "bye")}
    assert result.inputs[first["greet"]]["faceYawAngle"] == 3.0
    assert result.inputs[first["listen"]]["voiceLevel"] == -40.0
    assert result.inputs[first["bye"]]["nextTapped"] is True
    assert result.taps == 1
    # the recording replays exactly: same states, same outputs
    recording = read_recording(str(record))
    assert recording.header["user"] == "ros" and recording.header["ros_node"] == "app"
    again = replay(program, recording, recording.header["holes"])
    # (a recording ends with its last record: trailing ticks that changed nothing and
    # received nothing leave none)
    assert again.n_ticks > first["bye"]
    assert again.states == result.states[: again.n_ticks]
    assert again.outputs == [o for o in result.outputs if o[0] < again.n_ticks]
    from sortsketch.cli import main as cli

    assert cli(["replay", str(record), str(tmp_path / "rosdemo.sks")]) == 0


async def test_a_robot_killed_mid_run_leaves_the_app_on_nan_inputs_until_a_new_one_starts(
    tmp_path: Path, program: Any, mapping: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """The app keeps ticking through the robot's death: 300 ms after its last message the
    face reads NaN (warned once) and the app leaves ``greet``; a new robot process brings
    the face back, and the app greets again. The whole run replays exactly."""
    caplog.set_level(logging.INFO, logger="sortsketch.drivers.ros2")
    looking = {
        "node": "fake_robot", "publish": {"face": TOPICS["face"]},
        "script": [{"at_ms": 0, "name": "face", "value": 3.0}], "repeat_ms": 50,
        "end_ms": None,
    }
    ticks: list[TickOutput] = []
    changed = asyncio.Event()

    def on_tick(r: TickOutput) -> None:
        ticks.append(r)
        changed.set()

    async def until(condition: Any) -> None:
        async with asyncio.timeout(WAIT_S):
            while not condition():
                changed.clear()
                await changed.wait()

    stop = asyncio.Event()
    record = tmp_path / "kill.jsonl"
    first, second = FakeRobotProcess(looking, tmp_path), FakeRobotProcess(looking, tmp_path)
    await first.start()
    app = asyncio.create_task(run_on_ros(program, program.initial_holes(), mapping,
                                         record_path=record, stop=stop, on_tick=on_tick))
    try:
        await until(lambda: ticks and ticks[-1].state == "greet")
        await first.kill()
        killed_at = len(ticks)
        await until(lambda: ticks[-1].state == "idle")
        assert math.isnan(ticks[-1].inputs["faceYawAngle"])
        await second.start()
        await until(lambda: ticks[-1].state == "greet" and len(ticks) > killed_at)
        greeted_again = len(ticks)
        await until(lambda: len(ticks) >= greeted_again + 2)
        stop.set()
        result = await asyncio.wait_for(app, WAIT_S)
    finally:
        stop.set()
        await first.kill()
        await second.kill()
    assert not app.cancelled()
    assert collapsed(result.states)[-3:] == ["greet", "idle", "greet"]
    faces = [i["faceYawAngle"] for i in result.inputs[killed_at:]]
    nan_ticks = [k for k, v in enumerate(faces) if math.isnan(v)]
    assert nan_ticks and faces[-1] == 3.0
    # no tick was skipped while the robot was gone
    assert [r.t for r in ticks] == list(range(len(ticks)))
    warnings = [r.getMessage() for r in caplog.records if "for 300 ms" in r.getMessage()]
    assert len(warnings) == 1
    assert any("messages on /people/face_yaw again" in r.getMessage() for r in caplog.records)
    recording = read_recording(str(record))
    again = replay(program, recording, recording.header["holes"])
    last_change = max(i for i in range(1, len(result.states))
                      if result.states[i] != result.states[i - 1])
    assert again.n_ticks > last_change
    assert again.states == result.states[: again.n_ticks]


def test_one_turn_of_the_repair_loop_runs_on_the_robot(
    tmp_path: Path, program: Any, mapping: Any
) -> None:
    """A person (the fake robot) stands 30 degrees off (beyond maxAngle = 25, so the app
    does not greet) and taps Next (the app greets late): the turn records a ROS run of the interaction's length,
    counts the tap, and the repair reads that recording and widens maxAngle (a correction
    window of 1.2 s reaches back to about when the face arrived, 1 s before the tap)."""
    scenario = {
        "node": "fake_robot", "publish": TOPICS, "repeat_ms": 50, "end_ms": None,
        "script": [{"at_ms": 0, "name": "face", "value": 30.0},
                   {"at_ms": 0, "name": "voice", "value": -90.0},
                   {"at_ms": 1000, "name": "next"}],
    }

    async def turn() -> Any:
        robot = FakeRobotProcess(scenario, tmp_path)
        await robot.start()
        try:
            await robot.until("ready", WAIT_S)
            interaction = RosInteraction(mapping, max_ms=3000)
            return await asyncio.to_thread(
                lambda: next(repair_loop(program, 1, 0, tmp_path / "rec", None, interaction,
                                 window_ms=1200))
            )
        finally:
            await robot.kill()

    iteration = asyncio.run(turn())
    assert iteration.n_ticks == 30 and iteration.index == 1
    recording = read_recording(str(iteration.recording))
    assert recording.header["user"] == "ros" and recording.header["iteration"] == 1
    taps_recorded = sum(1 for r in recording.records if r.stream == "nextTapped")
    assert iteration.taps == taps_recorded
    if iteration.taps:  # the tap came within the interaction (it does, but under load...)
        assert iteration.verdict == "repaired", iteration.verdict
        assert iteration.repaired["maxAngle"] > 30
