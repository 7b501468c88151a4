"""The ROS 2 driver (:mod:`sortsketch.drivers.ros2`): the mapping file is checked against
the sketch with one-line located errors; messages from a publisher in another rclpy
context reach the input streams on the run's loop; outputs are published; a silent input
goes stale (NaN, warned once) and recovers; dispose destroys the node.

Skips (saying so) when the ROS extra is not installed.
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

from reactivex import Subject  # noqa: E402
from reactivex.scheduler.eventloop import AsyncIOScheduler  # noqa: E402

from sortsketch.drivers.ros2 import (  # noqa: E402
    Qos,
    RosMappingError,
    build_message,
    load_mapping,
    make_ros_driver,
    message_class,
    parse_mapping,
    qos_profile,
    read_field,
)
from sortsketch.errors import SortsketchError  # noqa: E402
from sortsketch.language import load  # noqa: E402

DOCS = Path(__file__).resolve().parent.parent / "docs"
INPUTS = {"faceYawAngle": "number", "facePresent": "bool", "nextTapped": "event"}
OUTPUTS = {"say": "string", "gaze": "number", "busy": "bool"}
#: Bound on any wait for discovery and delivery beside two CPU-bound processes.
WAIT_S = 30.0


@pytest.fixture(autouse=True)
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A domain of this test run's own, on loopback only (parallel runs do not cross)."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    yield


def mapping_of(text: str, path: str = "robot.toml") -> Any:
    return parse_mapping(text, path, INPUTS, OUTPUTS, "demo")


GOOD = """\
[node]
name = "app"
namespace = "/robot"

[qos]
depth = 5

[inputs.faceYawAngle]
topic = "/people/face_pose"
type = "geometry_msgs/msg/PoseStamped"
field = "pose.orientation.z"
stale_ms = 500

[inputs.facePresent]
topic = "present"
type = "std_msgs/msg/Bool"
field = "data"
reliability = "best_effort"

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
"""


def test_a_good_mapping_gives_each_input_and_output_its_topic_type_field_and_qos() -> None:
    mapping = mapping_of(GOOD)
    assert (mapping.node, mapping.namespace) == ("app", "/robot")
    face, present, tapped = mapping.inputs
    assert (face.name, face.topic, face.msg_type, face.field, face.field_type, face.kind) == (
        "faceYawAngle", "/people/face_pose", "geometry_msgs/msg/PoseStamped",
        ("pose", "orientation", "z"), "double", "number",
    )
    assert face.stale_ms == 500.0 and face.qos == Qos("reliable", 5, "volatile")
    assert present.qos == Qos("best_effort", 5, "volatile") and present.stale_ms is None
    assert (tapped.kind, tapped.field) == ("event", ())
    say, state = mapping.outputs
    assert say.qos == Qos("reliable", 5, "transient_local")
    assert (state.name, state.kind) == ("state", "string")


BAD = [
    ("unknown input",
     '[inputs.faceYaw]\ntopic = "/a"\ntype = "std_msgs/msg/Float64"\nfield = "data"\n',
     "robot.toml:1: error: input 'faceYaw' is not an input of demo "
     "(faceYawAngle, facePresent, nextTapped)"),
    ("unknown output",
     '\n[outputs.speak]\ntopic = "/a"\ntype = "std_msgs/msg/String"\nfield = "data"\n',
     "robot.toml:2: error: output 'speak' is not an output of demo (say, gaze, busy) "
     "('state' publishes the state)"),
    ("unknown message package",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "people_msgs/msg/Face"\nfield = "x"\n',
     "robot.toml:3: error: [inputs.faceYawAngle] unknown message type 'people_msgs/msg/Face': "
     "no message package 'people_msgs' (pip install ros-jazzy-people-msgs, or source the "
     "ROS 2 workspace that has it)"),
    ("unknown message in a package",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "std_msgs/msg/Double"\nfield = "data"\n',
     "robot.toml:3: error: [inputs.faceYawAngle] unknown message type 'std_msgs/msg/Double': "
     "std_msgs has no message Double"),
    ("not a type name (a path)",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "../../etc/passwd"\nfield = "data"\n',
     "robot.toml:3: error: [inputs.faceYawAngle] message type '../../etc/passwd' is not of "
     "the form pkg/msg/Name"),
    ("field not in the type",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "std_msgs/msg/Float64"\nfield = "value"\n',
     "robot.toml:4: error: [inputs.faceYawAngle] std_msgs/msg/Float64 has no field 'value' (data)"),
    ("nested field not in the type",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "geometry_msgs/msg/PoseStamped"\n'
     'field = "pose.position.w"\n',
     "robot.toml:4: error: [inputs.faceYawAngle] pose.position of "
     "geometry_msgs/msg/PoseStamped has no field 'w' (x, y, z)"),
    ("field that is a message",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "geometry_msgs/msg/PoseStamped"\n'
     'field = "pose.position"\n',
     "robot.toml:4: error: [inputs.faceYawAngle] field pose.position of "
     "geometry_msgs/msg/PoseStamped is a message, not a value"),
    ("array field",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "sensor_msgs/msg/JointState"\n'
     'field = "position"\n',
     "robot.toml:4: error: [inputs.faceYawAngle] field position of sensor_msgs/msg/JointState "
     "is an array (sequence<double>)"),
    ("string field for a number input",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "std_msgs/msg/String"\nfield = "data"\n',
     "robot.toml:4: error: [inputs.faceYawAngle] field data of std_msgs/msg/String is a "
     "string; a number input cannot read it"),
    ("number output into a string field",
     '[outputs.gaze]\ntopic = "/a"\ntype = "std_msgs/msg/String"\nfield = "data"\n',
     "robot.toml:4: error: [outputs.gaze] field data of std_msgs/msg/String is a string; "
     "a number output cannot be written to it"),
    ("number input without a field",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "std_msgs/msg/Float64"\n',
     "robot.toml:1: error: [inputs.faceYawAngle] a number input needs field = \"...\" "
     "(a field of std_msgs/msg/Float64)"),
    ("event input with a field",
     '[inputs.nextTapped]\ntopic = "/a"\ntype = "std_msgs/msg/Bool"\nfield = "data"\n',
     "robot.toml:4: error: [inputs.nextTapped] an event input takes no field: every message "
     "on /a is one event"),
    ("bad reliability",
     '[inputs.nextTapped]\ntopic = "/a"\ntype = "std_msgs/msg/Empty"\nreliability = "lossy"\n',
     "robot.toml:4: error: [inputs.nextTapped] reliability must be 'reliable' or "
     "'best_effort', got 'lossy'"),
    ("depth 0 in the defaults",
     '[qos]\ndepth = 0\n[inputs.nextTapped]\ntopic = "/a"\ntype = "std_msgs/msg/Empty"\n',
     "robot.toml:2: error: [qos] depth must be an integer from 1 to 1000, got 0"),
    ("bad durability",
     '[outputs.say]\ntopic = "/a"\ntype = "std_msgs/msg/String"\nfield = "data"\n'
     'durability = "latched"\n',
     "robot.toml:5: error: [outputs.say] durability must be 'volatile' or 'transient_local', "
     "got 'latched'"),
    ("stale_ms on an event",
     '[inputs.nextTapped]\ntopic = "/a"\ntype = "std_msgs/msg/Empty"\nstale_ms = 100\n',
     "robot.toml:4: error: [inputs.nextTapped] stale_ms applies to number and bool inputs only"),
    ("negative stale_ms",
     '[inputs.faceYawAngle]\ntopic = "/a"\ntype = "std_msgs/msg/Float64"\nfield = "data"\n'
     'stale_ms = -1\n',
     "robot.toml:5: error: [inputs.faceYawAngle] stale_ms must be a number of ms in "
     "(0, 3600000], got -1"),
    ("bad topic",
     '[inputs.nextTapped]\ntopic = "/a b"\ntype = "std_msgs/msg/Empty"\n',
     "robot.toml:2: error: [inputs.nextTapped] topic '/a b' is not a ROS topic name"),
    ("bad node name",
     '[node]\nname = "my-app"\n[inputs.nextTapped]\ntopic = "/a"\ntype = "std_msgs/msg/Empty"\n',
     "robot.toml:2: error: [node] name must be a ROS node name (letters, digits, _), "
     "got 'my-app'"),
    ("unknown key (a typo)",
     '[inputs.nextTapped]\ntopic = "/a"\ntpye = "std_msgs/msg/Empty"\n',
     "robot.toml:3: error: [inputs.nextTapped] has no key 'tpye' (depth, durability, field, "
     "reliability, stale_ms, topic, type)"),
    ("unknown table",
     '[taps]\nnextTapped = "/a"\n',
     "robot.toml:1: error: unknown table [taps] (node, qos, inputs, outputs)"),
    ("not TOML",
     '[inputs.nextTapped]\ntopic = /a\n',
     "robot.toml:2: error: not TOML: Invalid value"),
    ("nested too deeply", "x = " + "[" * 100_000 + "]" * 100_000 + "\n",
     "robot.toml: not TOML within the limits: nested too deeply"),
    ("nothing mapped", '[node]\nname = "app"\n',
     "robot.toml: maps no input and no output ([inputs.NAME], [outputs.NAME])"),
]


@pytest.mark.parametrize(("text", "message"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_a_mapping_the_driver_cannot_use_is_one_located_line(text: str, message: str) -> None:
    with pytest.raises(RosMappingError) as caught:
        mapping_of(text)
    assert str(caught.value) == message
    assert "\n" not in str(caught.value)


def test_a_mapping_file_is_read_within_the_limits_and_named_in_its_errors(tmp_path: Path) -> None:
    program = load("qa")
    with pytest.raises(SortsketchError, match=r"^.*missing.toml: no such file$"):
        load_mapping(str(tmp_path / "missing.toml"), program)
    with pytest.raises(SortsketchError, match="is a directory, not a ROS mapping$"):
        load_mapping(str(tmp_path), program)
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    with pytest.raises(SortsketchError, match=r"not a regular file \(a FIFO\), not a ROS mapping$"):
        load_mapping(str(fifo), program)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (2**20 + 1))
    with pytest.raises(SortsketchError, match=r"big.toml: file is 1048577 bytes; a ROS mapping "
                                              r"may have at most 1048576$"):
        load_mapping(str(big), program)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"[node]\n\xff\xfe\n")
    with pytest.raises(RosMappingError, match=r"bin.toml:2: error: not UTF-8 text$"):
        load_mapping(str(binary), program)


def test_the_example_mapping_fits_the_bundled_qa_sketch() -> None:
    mapping = load_mapping(str(DOCS / "ros2-qa.toml"), load("qa"))
    assert {s.name for s in mapping.inputs} == {
        "faceYawAngle", "voiceLevel", "sayFinished", "goBackTapped", "nextTapped"
    }
    assert {s.name for s in mapping.outputs} >= {"say", "show", "state"}


def test_a_field_path_reads_and_writes_nested_values() -> None:
    mapping = mapping_of(GOOD)
    face = mapping.inputs[0]
    pose = message_class("geometry_msgs/msg/PoseStamped")
    message = build_message(pose, face, 12.5)
    assert message.pose.orientation.z == 12.5
    assert read_field(message, face) == 12.5
    for unrecordable in (math.inf, -math.inf, math.nan):
        assert read_field(build_message(pose, face, unrecordable), face) is None
    present = mapping.inputs[1]
    assert read_field(build_message(message_class("std_msgs/msg/Bool"), present, True), present)
    say = mapping.outputs[0]
    assert build_message(message_class("std_msgs/msg/String"), say, "Hi").data == "Hi"


# --- the driver, against a publisher and a subscriber in another rclpy context -----------

DRIVER_MAP = """\
[node]
name = "driver_under_test"

[inputs.faceYawAngle]
topic = "/t/face"
type = "std_msgs/msg/Float64"
field = "data"
stale_ms = 300

[inputs.nextTapped]
topic = "/t/next"
type = "std_msgs/msg/Empty"

[outputs.say]
topic = "/t/say"
type = "std_msgs/msg/String"
field = "data"

[outputs.state]
topic = "/t/state"
type = "std_msgs/msg/String"
field = "data"
"""


class Peer:
    """The other end: a node in its own rclpy context with its own spin thread."""

    def __init__(self) -> None:
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("peer", context=self.context)
        spec = Qos()
        float64 = message_class("std_msgs/msg/Float64")
        string = message_class("std_msgs/msg/String")
        self.face = self.node.create_publisher(float64, "/t/face", qos_profile(spec))
        self.next = self.node.create_publisher(message_class("std_msgs/msg/Empty"), "/t/next",
                                               qos_profile(spec))
        self.heard: list[tuple[str, str]] = []
        for topic in ("/t/say", "/t/state"):
            self.node.create_subscription(
                string, topic, lambda m, t=topic: self.heard.append((t, m.data)), qos_profile(spec)
            )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def publish_face(self, value: float) -> None:
        from std_msgs.msg import Float64

        self.face.publish(Float64(data=value))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


async def until(condition: Any, what: str, timeout_s: float = WAIT_S) -> None:
    """Wait (on the loop) until ``condition()`` holds, at most ``timeout_s``."""
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.02)
    assert condition(), what


async def test_the_driver_delivers_messages_on_the_loop_publishes_outputs_and_goes_stale(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Face values and taps arrive on the loop's thread; the say output and the state
    (on change only) are published; 300 ms without a face reads None (NaN) once, warned
    once, and the next face value ends it."""
    import threading
    from types import SimpleNamespace

    mapping = mapping_of(DRIVER_MAP)
    loop = asyncio.get_running_loop()
    scheduler = AsyncIOScheduler(loop)
    sink: Subject[Any] = Subject()
    peer = Peer()
    source = make_ros_driver(mapping, scheduler, loop.call_soon_threadsafe)(sink)
    faces: list[Any] = []
    taps: list[Any] = []
    threads: set[int] = set()
    source.streams()["faceYawAngle"].subscribe(
        lambda v: (faces.append(v), threads.add(threading.get_ident()))
    )
    source.streams()["nextTapped"].subscribe(taps.append)
    caplog.set_level(logging.INFO, logger="sortsketch.drivers.ros2")
    try:
        await until(lambda: peer.face.get_subscription_count() > 0
                    and peer.next.get_subscription_count() > 0, "discovery")
        # a value every 50 ms until one is heard (the first can precede the match)
        async with asyncio.timeout(WAIT_S):
            while 7.0 not in faces:
                peer.publish_face(7.0)
                await asyncio.sleep(0.05)
        assert threads == {threading.get_ident()}
        from std_msgs.msg import Empty

        peer.next.publish(Empty())
        await until(lambda: taps == [True], "the tap")
        # silent from here: the input goes stale once
        await until(lambda: None in faces, "staleness")
        assert faces[-1] is None and source.stale == {"faceYawAngle"}
        warned = [r for r in caplog.records if "for 300 ms" in r.getMessage()]
        assert [r.getMessage() for r in warned] == [
            "ros2: input faceYawAngle: no message on /t/face for 300 ms; it reads NaN until "
            "one arrives"
        ]
        peer.publish_face(-3.0)
        await until(lambda: faces[-1] == -3.0, "recovery")
        assert source.stale == set()
        # outputs: say as given; the state once per change
        await until(lambda: source._publishers["say"].get_subscription_count() > 0, "say match")
        for state, outputs in (("idle", (("say", "Hi"),)), ("idle", ()), ("busy", ())):
            sink.on_next(SimpleNamespace(state=state, outputs=outputs))
        await until(lambda: len(peer.heard) >= 3, "outputs heard")
        assert sorted(peer.heard) == [("/t/say", "Hi"), ("/t/state", "busy"), ("/t/state", "idle")]
    finally:
        source.dispose()
        peer.close()
    assert source._node is None and source._thread is not None
    assert not source._thread.is_alive()
    source.dispose()  # twice is fine


async def test_a_message_that_cannot_be_published_is_logged_and_the_run_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from types import SimpleNamespace

    text = ('[outputs.gaze]\ntopic = "/t/gaze"\ntype = "std_msgs/msg/Int8"\nfield = "data"\n')
    mapping = mapping_of(text)
    loop = asyncio.get_running_loop()
    sink: Subject[Any] = Subject()
    source = make_ros_driver(mapping, AsyncIOScheduler(loop), loop.call_soon_threadsafe)(sink)
    try:
        sink.on_next(SimpleNamespace(state="s", outputs=(("gaze", 1000.0), ("gaze", math.nan))))
        sink.on_next(SimpleNamespace(state="s", outputs=(("gaze", 3.0),)))
    finally:
        source.dispose()
    messages = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(messages) == 2
    assert messages[0] == ("ros2: output gaze: cannot publish 1000.0 on /t/gaze: 1000 is outside "
                           "the range of int8 [-128, 127]")
    assert messages[1].startswith("ros2: output gaze: cannot publish nan on /t/gaze: ")


@pytest.mark.parametrize("domain", ["500", "233", "abc", "-1", "1e3"])
def test_a_domain_id_the_middleware_cannot_use_is_refused_before_it_sees_it(
    monkeypatch: pytest.MonkeyPatch, domain: str
) -> None:
    """(Fast DDS ends the process for a domain beyond 232; rcl refuses a non-number.)"""
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    with pytest.raises(SortsketchError) as caught:
        make_ros_driver(mapping_of(DRIVER_MAP), AsyncIOScheduler(asyncio.new_event_loop()),
                        lambda f: None)
    assert str(caught.value) == (f"ROS_DOMAIN_ID={domain!r}: must be an integer from 0 to 232 "
                                 "(0-101 are safe on Linux)")


def test_the_driver_refuses_a_mapping_whose_message_package_went_away() -> None:
    from dataclasses import replace

    mapping = mapping_of(DRIVER_MAP)
    gone = replace(mapping, inputs=(replace(mapping.inputs[0], msg_type="gone_msgs/msg/X"),))
    with pytest.raises(RosMappingError, match=r"^robot.toml: unknown message type"):
        make_ros_driver(gone, AsyncIOScheduler(asyncio.new_event_loop()), lambda f: None)


async def test_an_input_that_never_had_a_message_is_warned_about_once_and_reads_nan_already(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A topic nobody publishes (a typo in the mapping, a node not started): one warning
    after stale_ms, and no value is emitted (the sampler reads NaN before any value)."""
    text = ('[inputs.faceYawAngle]\ntopic = "/t/nobody"\ntype = "std_msgs/msg/Float64"\n'
            'field = "data"\nstale_ms = 100\n')
    loop = asyncio.get_running_loop()
    source = make_ros_driver(mapping_of(text), AsyncIOScheduler(loop),
                             loop.call_soon_threadsafe)(Subject())
    values: list[Any] = []
    source.streams()["faceYawAngle"].subscribe(values.append)

    def warnings() -> list[str]:
        return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]

    try:
        await until(lambda: warnings(), "the warning")
        await asyncio.sleep(0.3)  # a few more timeouts' worth: still one warning
    finally:
        source.dispose()
    assert warnings() == ["ros2: input faceYawAngle: no message on /t/nobody yet after 100 ms; "
                          "it reads NaN until one arrives"]
    assert values == [] and source.stale == set()


async def test_relative_topics_resolve_in_the_nodes_namespace() -> None:
    text = ('[node]\nname = "driver_ns"\nnamespace = "/t"\n'
            '[inputs.faceYawAngle]\ntopic = "face"\ntype = "std_msgs/msg/Float64"\n'
            'field = "data"\n')
    loop = asyncio.get_running_loop()
    peer = Peer()
    source = make_ros_driver(mapping_of(text), AsyncIOScheduler(loop),
                             loop.call_soon_threadsafe)(Subject())
    faces: list[Any] = []
    source.streams()["faceYawAngle"].subscribe(faces.append)
    try:
        assert source.node_name == "/t/driver_ns"
        async with asyncio.timeout(WAIT_S):
            while 5.0 not in faces:  # on /t/face, where the peer publishes
                peer.publish_face(5.0)
                await asyncio.sleep(0.05)
    finally:
        source.dispose()
        peer.close()
