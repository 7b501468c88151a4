"""ROS 2 mapping files: which topic feeds each input and carries each output.

A **mapping file** (TOML) says which topic feeds which input of the sketch and which
topic each output is published on::

    [node]
    name = "sortsketch"            # the node's name (default "sortsketch")
    namespace = "/"                # default "/"

    [qos]                          # defaults for every topic below
    reliability = "reliable"       # or "best_effort"
    durability = "volatile"        # or "transient_local" (late subscribers get the last depth)
    depth = 10                     # history depth, 1..1000

    [inputs.faceYawAngle]          # a number input
    topic = "/people/face_yaw"
    type = "std_msgs/msg/Float64"
    field = "data"                 # a field path: "pose.orientation.z" in a PoseStamped
    stale_ms = 1000                # no message for 1 s: the input reads NaN (warned once)

    [inputs.sayFinished]           # an event input: any message on the topic is one event
    topic = "/tts/done"
    type = "std_msgs/msg/Empty"

    [outputs.say]                  # each value of the output is published on the topic
    topic = "/tts/say"
    type = "std_msgs/msg/String"
    field = "data"

    [outputs.state]                # "state": the state, published at start and on change
    topic = "/sortsketch/state"
    type = "std_msgs/msg/String"
    field = "data"

A number input reads a numeric or boolean field (true is 1.0; NaN and the infinities
read NaN, since a recording holds no infinity); a bool input a boolean
or numeric field (non-zero is true); an event input fires once per message in the tick,
whatever its fields (``field`` is then not given). A number output is written into a
``float``/``double`` field, or an integer field (rounded); a bool output into a boolean
field; a string output into a string field; an output mapped to a type without ``field``
publishes the type's default message (a ``std_msgs/msg/Empty`` "go" signal). Feedback
taps are event inputs like any other: map ``nextTapped`` to a topic, or leave it
unmapped and it comes from the touchscreen page as before.

:func:`load_mapping` reads and checks the file against the sketch before anything is
opened: an input or output the sketch does not have, an unknown message type, a field
path not in the type (or of the wrong kind), a bad topic, node name or QoS are each one
line, located at the table's line where a simple scan finds it::

    robot.toml:12: error: input 'faceYaw' is not an input of qa (faceYawAngle, voiceLevel, ...)
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sortsketch.drivers.ros2_messages import (
    FLOATS,
    INTS,
    STRINGS,
    field_type,
    message_class,
    require_rclpy,
)
from sortsketch.errors import SortsketchError
from sortsketch.limits import read_input_bytes

STATE_OUTPUT = "state"
"""The pseudo-output that publishes the sketch's state (at start and on change)."""
MAX_DEPTH = 1000
MAX_MAPPING_BYTES = 2**20
"""Largest mapping file (a mapping of a hundred topics is a few kB)."""
DEFAULT_NODE = "sortsketch"

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_TOPIC = re.compile(rf"~?/?{_NAME}(/{_NAME})*|~")
_NODE = re.compile(_NAME)
_NAMESPACE = re.compile(rf"/({_NAME}(/{_NAME})*)?")
_READABLE = {"number": FLOATS | INTS | {"boolean"}, "bool": FLOATS | INTS | {"boolean"}}
_SECTION_KEYS = {"node", "qos", "inputs", "outputs"}
_QOS_KEYS = {"reliability", "durability", "depth"}
_ENTRY_KEYS = {"topic", "type", "field", "stale_ms"} | _QOS_KEYS


class RosMappingError(SortsketchError):
    """A mapping file the driver cannot use: ``FILE:LINE: error: MESSAGE`` when the
    line is known, else ``FILE: MESSAGE``."""

    def __init__(self, filename: str, line: int | None, message: str) -> None:
        """The error ``message`` about ``filename``, at ``line`` when known."""
        self.filename = filename
        self.line = line
        self.message = message
        super().__init__(
            f"{filename}:{line}: error: {message}" if line is not None else f"{filename}: {message}"
        )


@dataclass(frozen=True)
class Qos:
    """A topic's quality of service: ``reliable`` or ``best_effort``, ``volatile`` or
    ``transient_local`` (a late subscriber still gets the last ``depth`` messages), and
    the history depth."""

    reliability: str = "reliable"
    depth: int = 10
    durability: str = "volatile"


@dataclass(frozen=True)
class TopicMap:
    """One input or output of the sketch and its topic.

    Attributes:
        name: the sketch's input or output (or ``"state"``).
        topic: the ROS topic name (relative names resolve in the node's namespace).
        msg_type: ``pkg/msg/Name``.
        field: the field path, ``()`` for the whole message (events, default messages).
        kind: an input's kind (``number``, ``bool``, ``event``) or an output's type
            (``number``, ``bool``, ``string``).
        field_type: the ROS type of the field (``double``, ``string``...), ``""`` if none.
        qos: its quality of service.
        stale_ms: after this long without a message the input reads NaN (inputs only).
    """

    name: str
    topic: str
    msg_type: str
    field: tuple[str, ...]
    kind: str
    field_type: str
    qos: Qos
    stale_ms: float | None = None


@dataclass(frozen=True)
class RosMapping:
    """A checked mapping file: the node, and the topic of every mapped input and output."""

    path: str
    node: str
    namespace: str
    inputs: tuple[TopicMap, ...]
    outputs: tuple[TopicMap, ...]


def _line_of(text: str, section: str, name: str | None = None, key: str | None = None) -> int | None:
    """The 1-based line of ``[section.name]`` (``[section]`` without a name), or of
    ``key = ...`` inside it; None when a simple scan does not find it."""
    quoted = "" if name is None else rf"\s*\.\s*(?:{re.escape(name)}|\"{re.escape(name)}\"|'{re.escape(name)}')"
    header = re.compile(rf"\s*\[\s*{re.escape(section)}{quoted}\s*\]\s*(#.*)?")
    lines = text.splitlines()
    for index, line in enumerate(lines):
        if header.fullmatch(line):
            if key is None:
                return index + 1
            for offset, inner in enumerate(lines[index + 1:], start=index + 2):
                if inner.lstrip().startswith("["):
                    break
                if re.match(rf"\s*{re.escape(key)}\s*=", inner):
                    return offset
            return index + 1
    return None


class _Checker:
    """Builds a :class:`RosMapping` from parsed TOML, raising located errors."""

    def __init__(self, path: str, text: str, inputs: Mapping[str, str],
                 outputs: Mapping[str, str], program_name: str) -> None:
        self.path = path
        self.text = text
        self.inputs = inputs
        self.outputs = outputs
        self.program_name = program_name

    def fail(self, message: str, section: str, name: str | None = None,
             key: str | None = None) -> RosMappingError:
        return RosMappingError(self.path, _line_of(self.text, section, name, key), message)

    def table(self, data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(f"'{key}' must be a table ([{key}])", key)
        return value

    def qos(self, entry: Mapping[str, Any], default: Qos, section: str,
            name: str | None) -> Qos:
        where = f"[{section}.{name}]" if name else f"[{section}]"
        reliability = entry.get("reliability", default.reliability)
        if reliability not in ("reliable", "best_effort"):
            raise self.fail(f"{where} reliability must be 'reliable' or 'best_effort', "
                            f"got {reliability!r}", section, name, "reliability")
        durability = entry.get("durability", default.durability)
        if durability not in ("volatile", "transient_local"):
            raise self.fail(f"{where} durability must be 'volatile' or 'transient_local', "
                            f"got {durability!r}", section, name, "durability")
        depth = entry.get("depth", default.depth)
        if isinstance(depth, bool) or not isinstance(depth, int) or not 1 <= depth <= MAX_DEPTH:
            raise self.fail(f"{where} depth must be an integer from 1 to {MAX_DEPTH}, "
                            f"got {depth!r}", section, name, "depth")
        return Qos(reliability, depth, durability)

    def node(self, data: Mapping[str, Any]) -> tuple[str, str]:
        node = self.table(data, "node")
        unknown = sorted(set(node) - {"name", "namespace"})
        if unknown:
            raise self.fail(f"[node] has no key {unknown[0]!r} (name, namespace)",
                            "node", None, unknown[0])
        name = node.get("name", DEFAULT_NODE)
        if not isinstance(name, str) or not _NODE.fullmatch(name):
            raise self.fail(f"[node] name must be a ROS node name (letters, digits, _), "
                            f"got {name!r}", "node", None, "name")
        namespace = node.get("namespace", "/")
        if not isinstance(namespace, str) or not _NAMESPACE.fullmatch(namespace):
            raise self.fail(f"[node] namespace must be absolute, like '/robot', got "
                            f"{namespace!r}", "node", None, "namespace")
        return name, namespace

    def entry(self, section: str, name: str, entry: Any, kinds: Mapping[str, str],
              qos: Qos) -> TopicMap:
        what = "input" if section == "inputs" else "output"
        where = f"[{section}.{name}]"
        if name not in kinds:
            known = ", ".join(k for k in kinds if k != STATE_OUTPUT) or "none"
            extra = " ('state' publishes the state)" if section == "outputs" else ""
            raise self.fail(f"{what} {name!r} is not an {what} of {self.program_name} "
                            f"({known}){extra}", section, name)
        if not isinstance(entry, dict):
            raise self.fail(f"{where} must be a table with topic and type", section, name)
        unknown = sorted(set(entry) - _ENTRY_KEYS)
        if unknown:
            raise self.fail(f"{where} has no key {unknown[0]!r} ({', '.join(sorted(_ENTRY_KEYS))})",
                            section, name, unknown[0])
        for key in ("topic", "type"):
            if not isinstance(entry.get(key), str):
                raise self.fail(f"{where} needs {key} = \"...\"", section, name, key)
        topic, type_name, kind = entry["topic"], entry["type"], kinds[name]
        if not _TOPIC.fullmatch(topic):
            raise self.fail(f"{where} topic {topic!r} is not a ROS topic name", section, name,
                            "topic")
        try:
            cls = message_class(type_name)
        except ValueError as error:
            raise self.fail(f"{where} {error}", section, name, "type") from None
        field_path, ros_type = self.field(section, name, entry, cls, type_name, kind)
        stale = self.stale(section, name, entry, kind)
        return TopicMap(name, topic, type_name, field_path, kind, ros_type,
                        self.qos(entry, qos, section, name), stale)

    def field(self, section: str, name: str, entry: Mapping[str, Any], cls: Any,
              type_name: str, kind: str) -> tuple[tuple[str, ...], str]:
        where = f"[{section}.{name}]"
        raw = entry.get("field")
        if raw is None:
            if section == "inputs" and kind != "event":
                raise self.fail(f"{where} a {kind} input needs field = \"...\" (a field of "
                                f"{type_name})", section, name)
            return (), ""
        if section == "inputs" and kind == "event":
            raise self.fail(f"{where} an event input takes no field: every message on "
                            f"{entry['topic']} is one event", section, name, "field")
        if not isinstance(raw, str) or not raw:
            raise self.fail(f"{where} field must be a dotted path like \"pose.position.x\"",
                            section, name, "field")
        path = tuple(raw.split("."))
        try:
            ros_type = field_type(cls, path, type_name)
        except ValueError as error:
            raise self.fail(f"{where} {error}", section, name, "field") from None
        if section == "inputs":
            ok = ros_type in _READABLE[kind]
        else:
            ok = (kind == "string" and bool(STRINGS.fullmatch(ros_type))
                  or kind == "bool" and ros_type == "boolean"
                  or kind == "number" and ros_type in FLOATS | INTS)
        if not ok:
            raise self.fail(f"{where} field {raw} of {type_name} is a {ros_type}; "
                            f"a {kind} {'input' if section == 'inputs' else 'output'} "
                            f"cannot {'read' if section == 'inputs' else 'be written to'} it",
                            section, name, "field")
        return path, ros_type

    def stale(self, section: str, name: str, entry: Mapping[str, Any], kind: str) -> float | None:
        where = f"[{section}.{name}]"
        stale = entry.get("stale_ms")
        if stale is None:
            return None
        if section == "outputs" or kind == "event":
            raise self.fail(f"{where} stale_ms applies to number and bool inputs only",
                            section, name, "stale_ms")
        if isinstance(stale, bool) or not isinstance(stale, int | float) \
                or not math.isfinite(stale) or not 0 < stale <= 3_600_000:
            raise self.fail(f"{where} stale_ms must be a number of ms in (0, 3600000], "
                            f"got {stale!r}", section, name, "stale_ms")
        return float(stale)


def parse_mapping(text: str, path: str, inputs: Mapping[str, str], outputs: Mapping[str, str],
                  program_name: str = "the sketch") -> RosMapping:
    """Check mapping ``text`` (read from ``path``) against a sketch's inputs and outputs.

    Args:
        text: the TOML text.
        path: the file's name, for messages.
        inputs: input name -> kind (``number``, ``bool``, ``event``).
        outputs: output name -> type (``number``, ``bool``, ``string``).
        program_name: the sketch's name, for messages.

    Raises:
        RosMappingError: anything the driver could not use (module docstring).
        RosUnavailableError: rclpy (and so the message packages) cannot be imported.
    """
    require_rclpy()
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise RosMappingError(path, None, "not TOML within the limits: nested too deeply") from None
    except tomllib.TOMLDecodeError as error:
        message = str(error)
        found = re.search(r"\(at line (\d+), column \d+\)$", message)
        line = int(found.group(1)) if found else None
        message = message[: found.start()].strip() if found else message
        raise RosMappingError(path, line, f"not TOML: {message}") from None
    check = _Checker(path, text, inputs, outputs, program_name)
    unknown = sorted(set(data) - _SECTION_KEYS)
    if unknown:
        raise RosMappingError(path, _line_of(text, unknown[0]),
                              f"unknown table [{unknown[0]}] (node, qos, inputs, outputs)")
    node, namespace = check.node(data)
    qos_table = check.table(data, "qos")
    extra = sorted(set(qos_table) - _QOS_KEYS)
    if extra:
        raise check.fail(f"[qos] has no key {extra[0]!r} ({', '.join(sorted(_QOS_KEYS))})",
                         "qos", None, extra[0])
    qos = check.qos(qos_table, Qos(), "qos", None)
    mapped_in = tuple(check.entry("inputs", name, entry, inputs, qos)
                      for name, entry in check.table(data, "inputs").items())
    output_kinds = {**outputs, STATE_OUTPUT: "string"}
    mapped_out = tuple(check.entry("outputs", name, entry, output_kinds, qos)
                       for name, entry in check.table(data, "outputs").items())
    if not mapped_in and not mapped_out:
        raise RosMappingError(path, None, "maps no input and no output ([inputs.NAME], "
                              "[outputs.NAME])")
    return RosMapping(path, node, namespace, mapped_in, mapped_out)


def load_mapping(path: str, program: Any) -> RosMapping:
    """Read and check the mapping file ``path`` against ``program`` (a
    :class:`~sortsketch.language.Program`), within the input size limits.

    Raises:
        RosMappingError, RosUnavailableError, SortsketchError: see :func:`parse_mapping`;
            an unreadable, oversized or non-UTF-8 file.
    """
    data = read_input_bytes(path, "ROS mapping", MAX_MAPPING_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise RosMappingError(path, text_line(data, error.start), "not UTF-8 text") from None
    return parse_mapping(text, path, dict(program.inputs), dict(program.outputs), program.name)


def text_line(data: bytes, offset: int) -> int:
    """The 1-based line of byte ``offset``."""
    return data.count(b"\n", 0, offset) + 1
