"""A scripted fake robot on ROS 2, for tests, demos and the latency benchmark.

Run it as a second process::

    python -m sortsketch.drivers.ros2_fake_robot SCENARIO.json

It publishes the topics of a scenario from a script (a people detector's face angle, a
speech stack's voice level, touch-screen taps), records what the app publishes, and
prints one JSON object per line on stdout, so the process that started it can follow
along::

    {"event": "ready"}                                  node up, waiting for subscribers
    {"event": "start"}                                  every published topic is matched
    {"event": "published", "name": "face", "value": 3.0, "t_ms": 12.5}
    {"event": "heard", "name": "say", "value": "Hello!", "t_ms": 130.2}
    {"event": "end"}                                    the script is over

``t_ms`` is the fake robot's own time since ``start`` (its ROS clock: it is a test
double standing in for a robot, not part of sortsketch's logic), so publish-to-output
latency is ``heard.t_ms - published.t_ms`` within the one process.

A scenario (JSON)::

    {
      "node": "fake_robot",
      "publish": {"face": {"topic": "/people/face_yaw", "type": "std_msgs/msg/Float64",
                           "field": "data"},
                  "next": {"topic": "/touch/next", "type": "std_msgs/msg/Empty"}},
      "listen": {"say": {"topic": "/tts/say", "type": "std_msgs/msg/String",
                         "field": "data", "durability": "transient_local"}},
      "reply": {"say": {"publish": "done", "after_ms": 200}},
      "script": [{"at_ms": 0, "name": "face", "value": 0.0},
                 {"at_ms": 800, "name": "next"}],
      "repeat_ms": 50,
      "wait_for": ["face"],
      "end_ms": 3000
    }

``publish`` and ``listen`` entries are mapping entries (topic, type, optional field and
QoS) as in :mod:`sortsketch.drivers.ros2`. ``script`` publishes ``value`` (none for a
message without field) ``at_ms`` after start; with ``repeat_ms`` the last value of
every valued topic is published again at that period, as a sensor would. ``reply``
publishes a topic ``after_ms`` after each message heard on a listened one (a speech
node's "done"). ``wait_for`` names the published topics that must have a subscriber
before ``start`` (all of them by default); ``end_ms`` ends the script (``null``: run
until killed). Exit status: 0 at the end, 3 if no subscriber came within
``discovery_timeout_s`` (default 30), 2 for a bad scenario.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sortsketch.drivers.ros2 import (
    Qos,
    TopicMap,
    build_message,
    field_type,
    message_class,
    qos_profile,
    read_field,
)
from sortsketch.errors import SortsketchError
from sortsketch.limits import parse_json, read_input_bytes

POLL_S = 0.005
"""The script timer's period."""

_KINDS = {"double": "number", "float": "number", "boolean": "bool", "string": "string"}


@dataclass
class Scenario:
    """A parsed scenario (see the module docstring)."""

    node: str
    publish: dict[str, TopicMap]
    listen: dict[str, TopicMap]
    script: list[tuple[float, str, Any]]
    reply: dict[str, tuple[str, float]] = field(default_factory=dict)
    repeat_ms: float | None = None
    wait_for: list[str] = field(default_factory=list)
    end_ms: float | None = None
    discovery_timeout_s: float = 30.0


def _topic(name: str, entry: Mapping[str, Any]) -> TopicMap:
    type_name = entry["type"]
    cls = message_class(type_name)
    path = tuple(entry["field"].split(".")) if entry.get("field") else ()
    ros_type = field_type(cls, path, type_name) if path else ""
    kind = _KINDS.get(ros_type, "number") if path else "event"
    qos = Qos(entry.get("reliability", "reliable"), int(entry.get("depth", 10)),
              entry.get("durability", "volatile"))
    return TopicMap(name, entry["topic"], type_name, path, kind, ros_type, qos)


def parse_scenario(data: Mapping[str, Any]) -> Scenario:
    """A :class:`Scenario` from its JSON object.

    Raises:
        ValueError, KeyError, TypeError: a malformed scenario.
    """
    publish = {n: _topic(n, e) for n, e in data.get("publish", {}).items()}
    listen = {n: _topic(n, e) for n, e in data.get("listen", {}).items()}
    script = sorted(((float(s["at_ms"]), s["name"], s.get("value")) for s in data.get("script", [])),
                    key=lambda step: step[0])
    for _, name, _value in script:
        if name not in publish:
            raise ValueError(f"script step publishes {name!r}, which is not in 'publish'")
    reply = {heard: (r["publish"], float(r.get("after_ms", 0)))
             for heard, r in data.get("reply", {}).items()}
    for heard, (name, _) in reply.items():
        if heard not in listen or name not in publish:
            raise ValueError(f"reply {heard!r} -> {name!r}: listen to the first, publish the second")
    return Scenario(
        data.get("node", "fake_robot"), publish, listen, script, reply,
        data.get("repeat_ms"), list(data.get("wait_for", publish)), data.get("end_ms"),
        float(data.get("discovery_timeout_s", 30.0)),
    )


def _emit(**fields: Any) -> None:
    value = fields.get("value")
    if isinstance(value, float) and not math.isfinite(value):
        fields["value"] = None
    sys.stdout.write(json.dumps(fields) + "\n")
    sys.stdout.flush()


class FakeRobot:
    """The node of a scenario: call :meth:`spin` to run it to its end."""

    def __init__(self, scenario: Scenario) -> None:
        """Store ``scenario``; :meth:`spin` makes the node."""
        self.scenario = scenario
        self.exit_status = 0
        self._started_ns: int | None = None
        self._ready_ns: int | None = None
        self._next_step = 0
        self._last: dict[str, Any] = {}
        self._last_repeat_ms = 0.0
        self._replies: list[tuple[float, str]] = []
        self._done = False

    def spin(self) -> int:
        """Create the node, run the script, return the exit status."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        rclpy.init()
        try:
            self._node = rclpy.create_node(self.scenario.node)
            self._classes = {n: message_class(t.msg_type)
                             for n, t in {**self.scenario.publish, **self.scenario.listen}.items()}
            self._publishers = {
                n: self._node.create_publisher(self._classes[n], t.topic, qos_profile(t.qos))
                for n, t in self.scenario.publish.items()
            }
            for n, t in self.scenario.listen.items():
                self._node.create_subscription(self._classes[n], t.topic, self._heard(t),
                                               qos_profile(t.qos))
            self._node.create_timer(POLL_S, self._tick)
            executor = SingleThreadedExecutor()
            executor.add_node(self._node)
            self._ready_ns = self._now_ns()
            _emit(event="ready")
            while not self._done:
                executor.spin_once(timeout_sec=0.1)
            self._node.destroy_node()
        except KeyboardInterrupt:
            self.exit_status = 130
        finally:
            rclpy.try_shutdown()
        return self.exit_status

    def _now_ns(self) -> int:
        return int(self._node.get_clock().now().nanoseconds)

    def _t_ms(self) -> float:
        assert self._started_ns is not None
        return round((self._now_ns() - self._started_ns) / 1e6, 3)

    def _tick(self) -> None:
        if self._started_ns is None:
            self._wait_for_subscribers()
            return
        t = self._t_ms()
        script = self.scenario.script
        while self._next_step < len(script) and script[self._next_step][0] <= t:
            _, name, value = script[self._next_step]
            self._next_step += 1
            self._publish(name, value)
        due = [r for r in self._replies if r[0] <= t]
        for reply in due:
            self._replies.remove(reply)
            self._publish(reply[1], None)
        repeat = self.scenario.repeat_ms
        if repeat and t - self._last_repeat_ms >= repeat:
            self._last_repeat_ms = t
            for name, value in list(self._last.items()):
                self._publish(name, value)
        end = self.scenario.end_ms
        if end is not None and t >= end:
            _emit(event="end")
            self._done = True

    def _wait_for_subscribers(self) -> None:
        matched = all(self._publishers[n].get_subscription_count() > 0
                      for n in self.scenario.wait_for)
        if matched:
            self._started_ns = self._now_ns()
            _emit(event="start")
            return
        assert self._ready_ns is not None
        if self._now_ns() - self._ready_ns > self.scenario.discovery_timeout_s * 1e9:
            _emit(event="no-subscribers", waited_s=self.scenario.discovery_timeout_s)
            self.exit_status = 3
            self._done = True

    def _publish(self, name: str, value: Any) -> None:
        spec = self.scenario.publish[name]
        self._publishers[name].publish(build_message(self._classes[name], spec, value))
        if spec.field:
            self._last[name] = value
        _emit(event="published", name=name, value=value, t_ms=self._t_ms())

    def _heard(self, spec: TopicMap) -> Any:
        def on_message(message: Any) -> None:
            value = _listened_value(message, spec)
            t = self._t_ms() if self._started_ns is not None else None
            _emit(event="heard", name=spec.name, value=value, t_ms=t)
            if spec.name in self.scenario.reply and t is not None:
                name, after_ms = self.scenario.reply[spec.name]
                self._replies.append((t + after_ms, name))

        return on_message


def _listened_value(message: Any, spec: TopicMap) -> Any:
    if not spec.field:
        return None
    if spec.kind == "string":
        value: Any = message
        for step in spec.field:
            value = getattr(value, step)
        return str(value)
    return read_field(message, spec)


class FakeRobotProcess:
    """The fake robot as a child process on the running asyncio loop (tests, benchmark).

    ``await start()`` launches ``python -m sortsketch.drivers.ros2_fake_robot SCENARIO``
    with this process's environment (``ROS_DOMAIN_ID``, the discovery range) and reads
    its events as they come; :meth:`until` waits, bounded, for one.

    Attributes:
        events: every event printed so far, in order.
    """

    def __init__(self, scenario: Mapping[str, Any] | Path, folder: Path | None = None) -> None:
        """Run ``scenario`` (a file, or a mapping :meth:`start` writes into ``folder``)."""
        self.scenario = scenario
        self.folder = folder
        self.events: list[dict[str, Any]] = []
        self._process: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task[None] | None = None
        self._changed = asyncio.Event()

    async def start(self) -> None:
        """Write the scenario (when given as a mapping) and launch the process."""
        path = self.scenario
        if not isinstance(path, Path):
            from sortsketch.atomic import write_text_atomic

            if self.folder is None:
                raise ValueError("a scenario given as a mapping needs a folder to write it in")
            path = self.folder / f"fake-robot-{os.getpid()}-{id(self)}.json"
            write_text_atomic(path, json.dumps(self.scenario))
        self._process = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sortsketch.drivers.ros2_fake_robot", str(path),
            stdout=asyncio.subprocess.PIPE,
        )
        self._reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        assert self._process is not None and self._process.stdout is not None
        async for line in self._process.stdout:
            try:
                self.events.append(json.loads(line))
            except ValueError:
                continue
            self._changed.set()
        self._changed.set()

    def heard(self, name: str) -> list[Any]:
        """The values heard on the listened topic ``name``, in order."""
        return [e["value"] for e in self.events if e["event"] == "heard" and e["name"] == name]

    def has(self, event: str) -> bool:
        """Whether an event named ``event`` was printed so far."""
        return any(e["event"] == event for e in self.events)

    async def until(self, event: str, timeout_s: float) -> dict[str, Any]:
        """The first event named ``event``, waiting for it at most ``timeout_s``.

        Raises:
            TimeoutError: it did not come in time (or the process ended without it).
        """
        async with asyncio.timeout(timeout_s):
            while True:
                found = next((e for e in self.events if e["event"] == event), None)
                if found is not None:
                    return found
                if self._reader is not None and self._reader.done():
                    raise TimeoutError(f"the fake robot ended without {event!r}")
                self._changed.clear()
                await self._changed.wait()

    async def kill(self) -> None:
        """Kill the process at once (a robot that dies), and reap it."""
        if self._process is not None and self._process.returncode is None:
            self._process.kill()
        await self.wait(10.0)

    async def wait(self, timeout_s: float) -> int | None:
        """Wait for the process to end (at most ``timeout_s``); its exit status."""
        if self._process is None:
            return None
        async with asyncio.timeout(timeout_s):
            status = await self._process.wait()
            if self._reader is not None:
                await self._reader
        return status


def main(argv: list[str] | None = None) -> int:
    """``python -m sortsketch.drivers.ros2_fake_robot SCENARIO.json``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        sys.stderr.write("usage: python -m sortsketch.drivers.ros2_fake_robot SCENARIO.json\n")
        return 2
    try:
        data = parse_json(read_input_bytes(args[0], "scenario").decode("utf-8"))
        scenario = parse_scenario(data)
    except (SortsketchError, ValueError, KeyError, TypeError, AttributeError) as error:
        sys.stderr.write(f"ros2_fake_robot: error: {args[0]}: {error}\n")
        return 2
    return FakeRobot(scenario).spin()


if __name__ == "__main__":
    sys.exit(main())
