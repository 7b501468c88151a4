"""The scripted fake robot (:mod:`sortsketch.drivers.ros2_fake_robot`): scenarios are
checked before the node starts (one line, exit 2), the script runs in time order once a
subscriber is there, a ``reply`` answers what it hears, and with nobody listening it
gives up after its discovery timeout (exit 3). Skips without the ROS extra."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip(
    "rclpy", reason="the ROS extra is not installed (pip install -e '.[ros]'): ROS tests skipped"
)

from sortsketch.drivers.ros2_fake_robot import FakeRobotProcess, parse_scenario  # noqa: E402

WAIT_S = 60.0
FLOAT = {"topic": "/f/value", "type": "std_msgs/msg/Float64", "field": "data"}
TEXT = {"topic": "/f/text", "type": "std_msgs/msg/String", "field": "data"}
DONE = {"topic": "/f/done", "type": "std_msgs/msg/Empty", "durability": "transient_local"}


@pytest.fixture(autouse=True)
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setenv("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    yield


def test_the_shipped_qa_scenario_fits_the_example_mapping() -> None:
    """docs/ros2-qa-scenario.json publishes on the topics docs/ros2-qa.toml reads, with
    the same types and fields, and listens where it publishes."""
    from sortsketch.drivers.ros2 import load_mapping
    from sortsketch.language import load

    docs = Path(__file__).resolve().parent.parent / "docs"
    scenario = parse_scenario(json.loads((docs / "ros2-qa-scenario.json").read_text()))
    mapping = load_mapping(str(docs / "ros2-qa.toml"), load("qa"))
    reads = {s.topic: (s.msg_type, s.field) for s in mapping.inputs}
    writes = {s.topic: (s.msg_type, s.field) for s in mapping.outputs}
    for spec in scenario.publish.values():
        assert reads[spec.topic] == (spec.msg_type, spec.field)
    for spec in scenario.listen.values():
        assert writes[spec.topic] == (spec.msg_type, spec.field)


def test_a_script_is_sorted_by_time_and_names_only_published_topics() -> None:
    scenario = parse_scenario({
        "publish": {"v": FLOAT, "done": DONE}, "listen": {"t": TEXT},
        "script": [{"at_ms": 500, "name": "v", "value": 2.0}, {"at_ms": 0, "name": "done"}],
        "reply": {"t": {"publish": "done", "after_ms": 100}},
    })
    assert scenario.script == [(0.0, "done", None), (500.0, "v", 2.0)]
    assert scenario.reply == {"t": ("done", 100.0)}
    assert scenario.wait_for == ["v", "done"]
    assert (scenario.publish["v"].kind, scenario.publish["done"].kind) == ("number", "event")
    assert scenario.listen["t"].kind == "string"
    with pytest.raises(ValueError, match="script step publishes 'w', which is not in 'publish'"):
        parse_scenario({"publish": {"v": FLOAT}, "script": [{"at_ms": 0, "name": "w"}]})
    with pytest.raises(ValueError, match="reply 't' -> 'done': listen to the first"):
        parse_scenario({"publish": {"v": FLOAT}, "reply": {"t": {"publish": "done"}}})


@pytest.mark.parametrize(("scenario", "message"), [
    ({"publish": {"v": {**FLOAT, "type": "std_msgs/msg/Nope"}}},
     "unknown message type 'std_msgs/msg/Nope': std_msgs has no message Nope"),
    ({"publish": {"v": {**FLOAT, "field": "nope"}}},
     "std_msgs/msg/Float64 has no field 'nope' (data)"),
])
def test_a_bad_scenario_is_one_line_and_exit_2(
    tmp_path: Path, scenario: dict[str, Any], message: str
) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(scenario))
    done = subprocess.run([sys.executable, "-m", "sortsketch.drivers.ros2_fake_robot", str(path)],
                          capture_output=True, text=True, timeout=WAIT_S)
    assert done.returncode == 2
    assert done.stderr == f"ros2_fake_robot: error: {path}: {message}\n"


async def test_the_robot_replies_to_what_it_hears_and_runs_its_script_in_order(
    tmp_path: Path,
) -> None:
    """Two fake robots face each other: one says a text and listens for "done"; the other
    listens for the text and replies "done" 100 ms later (kept for a late subscriber:
    transient local)."""
    speaker = FakeRobotProcess({
        "node": "speaker", "publish": {"text": TEXT}, "listen": {"done": DONE},
        "script": [{"at_ms": 0, "name": "text", "value": "hello"},
                   {"at_ms": 50, "name": "text", "value": "again"}],
        "end_ms": None,
    }, tmp_path)
    listener = FakeRobotProcess({
        "node": "listener", "publish": {"done": DONE}, "listen": {"text": TEXT},
        "reply": {"text": {"publish": "done", "after_ms": 100}}, "end_ms": None,
        "wait_for": [],  # started at once, so it replies to the first text too
    }, tmp_path)
    await listener.start()
    await speaker.start()
    try:
        async with asyncio.timeout(WAIT_S):
            while len(speaker.heard("done")) < 2:
                await asyncio.sleep(0.05)
    finally:
        await speaker.kill()
        await listener.kill()
    assert listener.heard("text") == ["hello", "again"]
    said = [e for e in speaker.events if e["event"] == "published"]
    assert [e["value"] for e in said] == ["hello", "again"]
    assert said[0]["t_ms"] <= said[1]["t_ms"]
    replies = [e for e in listener.events if e["event"] == "published"]
    heard = [e for e in listener.events if e["event"] == "heard"]
    assert len(replies) == 2
    assert all(r["t_ms"] >= h["t_ms"] + 100 for r, h in zip(replies, heard, strict=True))


async def test_with_nobody_listening_the_robot_gives_up_after_its_discovery_timeout(
    tmp_path: Path,
) -> None:
    robot = FakeRobotProcess({"publish": {"v": FLOAT}, "script": [], "discovery_timeout_s": 0.5},
                             tmp_path)
    await robot.start()
    try:
        status = await robot.wait(WAIT_S)
    finally:
        await robot.kill()
    assert status == 3
    assert [e["event"] for e in robot.events] == ["ready", "no-subscribers"]
