"""ROS 2 driver: a sketch's inputs read from topics and its outputs published to topics.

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

**Time.** rclpy delivers messages on the driver's own spin thread; each value is handed
to the run's scheduler thread with ``post`` (``loop.call_soon_threadsafe`` for the
asyncio scheduler of a live run), and emitted there, so the tick sampler stamps it on the
run's clock exactly as it stamps a camera frame or a tap, the record driver writes it,
and a replay reproduces the run. Staleness is a timer on the same scheduler, restarted
by every message: when it fires the input receives ``None`` (a number reads NaN, a bool
false), which is recorded too, and one warning says so (one per silence; an input that
never had a message reads NaN from the start, and is warned about once). Nothing here
reads a clock.

**Lifecycle.** :func:`make_ros_driver` checks that rclpy is importable and resolves the
message classes; calling the driver opens a private rclpy context, the node, its
subscriptions and publishers and the spin thread (rclpy's own SIGINT handler is not
installed: Ctrl-C stays the command's); :meth:`RosSource.dispose` stops the spin
thread, destroys the node and shuts the context down.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import math
import os
import re
import threading
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from reactivex import Observable, Subject
from reactivex.abc import DisposableBase, SchedulerBase
from reactivex.disposable import SerialDisposable

from sortsketch.errors import SortsketchError
from sortsketch.limits import read_input_bytes

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver

log = logging.getLogger(__name__)

__all__ = [
    "INSTALL_HINT",
    "Qos",
    "RosMapping",
    "RosMappingError",
    "RosSource",
    "RosUnavailableError",
    "TopicMap",
    "build_message",
    "load_mapping",
    "make_ros_driver",
    "message_class",
    "parse_mapping",
    "qos_profile",
    "rclpy_available",
    "read_field",
]

INSTALL_HINT = (
    "install the ROS extra (pip install -e '.[ros]'), or source a ROS 2 installation "
    "(e.g. source /opt/ros/jazzy/setup.bash) so that rclpy is importable"
)
STATE_OUTPUT = "state"
"""The pseudo-output that publishes the sketch's state (at start and on change)."""
MAX_DEPTH = 1000
MAX_MAPPING_BYTES = 2**20
"""Largest mapping file (a mapping of a hundred topics is a few kB)."""
DEFAULT_NODE = "sortsketch"
SPIN_TIMEOUT_S = 0.05
"""How long the spin thread waits for work before it checks whether to stop."""
JOIN_TIMEOUT_S = 5.0

_MSG_TYPE = re.compile(r"([a-z][a-z0-9_]*)/msg/([A-Z][A-Za-z0-9]*)")
_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_TOPIC = re.compile(rf"~?/?{_NAME}(/{_NAME})*|~")
_NODE = re.compile(_NAME)
_NAMESPACE = re.compile(rf"/({_NAME}(/{_NAME})*)?")
_FLOATS = {"float", "double"}
_INTS = {f"{s}int{n}" for s in ("", "u") for n in (8, 16, 32, 64)}
_STRINGS = re.compile(r"w?string(<=\d+)?")
_READABLE = {"number": _FLOATS | _INTS | {"boolean"}, "bool": _FLOATS | _INTS | {"boolean"}}
_SECTION_KEYS = {"node", "qos", "inputs", "outputs"}
_QOS_KEYS = {"reliability", "durability", "depth"}
_ENTRY_KEYS = {"topic", "type", "field", "stale_ms"} | _QOS_KEYS


class RosUnavailableError(SortsketchError):
    """``--ros`` on a machine where rclpy cannot be imported; says how to install it."""

    def __init__(self, reason: str) -> None:
        """``--ros needs rclpy (REASON): HOW TO INSTALL IT``."""
        self.reason = reason
        super().__init__(f"--ros needs rclpy ({reason}): {INSTALL_HINT}")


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


def rclpy_available() -> bool:
    """Whether ``rclpy`` can be imported here (the extra, or a sourced ROS 2)."""
    try:
        importlib.import_module("rclpy")
    except ImportError:
        return False
    return True


def _require_rclpy() -> Any:
    try:
        return importlib.import_module("rclpy")
    except ImportError as error:
        raise RosUnavailableError(str(error) or "no module named 'rclpy'") from None


def message_class(type_name: str) -> Any:
    """The Python class of message type ``pkg/msg/Name``.

    The name is checked against the ROS naming rules before a module is imported (a
    mapping names a message package, never a file).

    Raises:
        ValueError: not a message type name, no such package, or no such message in it.
    """
    match = _MSG_TYPE.fullmatch(type_name)
    if match is None:
        raise ValueError(f"message type {type_name!r} is not of the form pkg/msg/Name")
    package, name = match.groups()
    try:
        module = importlib.import_module(f"{package}.msg")
    except ImportError:
        hint = package.replace("_", "-")
        raise ValueError(
            f"unknown message type {type_name!r}: no message package {package!r} "
            f"(pip install ros-jazzy-{hint}, or source the ROS 2 workspace that has it)"
        ) from None
    cls = getattr(module, name, None)
    if cls is None or not hasattr(cls, "get_fields_and_field_types"):
        raise ValueError(f"unknown message type {type_name!r}: {package} has no message {name}")
    return cls


def _nested_class(ros_type: str) -> Any | None:
    """The class of a nested message type as ``get_fields_and_field_types`` spells it
    (``std_msgs/Header``), or None for a basic type."""
    if "/" not in ros_type or "<" in ros_type or "[" in ros_type:
        return None
    package, name = ros_type.split("/")[0], ros_type.split("/")[-1]
    return message_class(f"{package}/msg/{name}")


def field_type(cls: Any, path: tuple[str, ...], type_name: str) -> str:
    """The ROS type of the field at ``path`` in message class ``cls`` (``double``, ...).

    Raises:
        ValueError: a step of the path is not a field, goes through an array or a
            basic type, or ends on a message rather than a value.
    """
    current: Any = cls
    walked: list[str] = []
    for step in path:
        fields = current.get_fields_and_field_types()
        if step not in fields:
            where = f"{'.'.join(walked)} of " if walked else ""
            known = ", ".join(fields) or "no fields"
            raise ValueError(f"{where}{type_name} has no field {step!r} ({known})")
        walked.append(step)
        ros_type = fields[step]
        if "sequence<" in ros_type or "[" in ros_type:
            raise ValueError(f"field {'.'.join(walked)} of {type_name} is an array ({ros_type})")
        nested = _nested_class(ros_type)
        if nested is None:
            if len(walked) < len(path):
                raise ValueError(f"field {'.'.join(walked)} of {type_name} is a {ros_type}, "
                                 f"it has no field {path[len(walked)]!r}")
            return ros_type
        current = nested
    raise ValueError(f"field {'.'.join(path) or '(none)'} of {type_name} is a message, not a value")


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
            ok = (kind == "string" and bool(_STRINGS.fullmatch(ros_type))
                  or kind == "bool" and ros_type == "boolean"
                  or kind == "number" and ros_type in _FLOATS | _INTS)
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
    _require_rclpy()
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


# --- reading and writing messages -------------------------------------------------


def read_field(message: Any, spec: TopicMap) -> Any:
    """The input's value in ``message``: the field's value as the input's kind (a
    non-finite number is None, which reads NaN)."""
    if spec.kind == "event":
        return True
    value: Any = message
    for step in spec.field:
        value = getattr(value, step)
    if spec.kind == "bool":
        return bool(value)
    number = float(value)
    # NaN and the infinities read NaN: a recording holds no infinity, and the replay
    # must see what the run saw
    return number if math.isfinite(number) else None


def build_message(cls: Any, spec: TopicMap, value: Any) -> Any:
    """A message of ``cls`` with ``value`` at the output's field."""
    message = cls()
    if not spec.field:
        return message
    target = message
    for step in spec.field[:-1]:
        target = getattr(target, step)
    if spec.field_type in _INTS:
        value = int(round(float(value)))
        bits = int(spec.field_type.lstrip("uint"))
        low, high = (0, 2**bits - 1) if spec.field_type[0] == "u" else (-(2 ** (bits - 1)),
                                                                         2 ** (bits - 1) - 1)
        if not low <= value <= high:
            raise ValueError(f"{value} is outside the range of {spec.field_type} "
                             f"[{low}, {high}]")
    elif spec.field_type in _FLOATS:
        value = float(value)
    elif spec.field_type == "boolean":
        value = bool(value)
    else:
        value = str(value)
    setattr(target, spec.field[-1], value)
    return message


def qos_profile(qos: Qos) -> Any:
    """The rclpy ``QoSProfile`` of ``qos`` (keep-last history)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliability = (ReliabilityPolicy.RELIABLE if qos.reliability == "reliable"
                   else ReliabilityPolicy.BEST_EFFORT)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if qos.durability == "transient_local"
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth, reliability=reliability,
                      durability=durability)


Post = Callable[[Callable[[], None]], Any]
"""Hands a callable to the run's scheduler thread, from any thread (thread-safe)."""


class RosSource:
    """The ROS node of a run: input streams from its subscriptions, outputs to its
    publishers.

    Attributes:
        mapping: the checked mapping.
        received: messages delivered so far, per input (for inspection and tests).
        stale: the inputs whose staleness timeout has passed since their last message.
    """

    def __init__(self, mapping: RosMapping, classes: Mapping[str, Any],
                 scheduler: SchedulerBase, post: Post) -> None:
        """Store the mapping, message ``classes``, ``scheduler`` and ``post``; no node yet."""
        self.mapping = mapping
        self.received: dict[str, int] = {spec.name: 0 for spec in mapping.inputs}
        self.stale: set[str] = set()
        self._classes = classes
        self._scheduler = scheduler
        self._post = post
        self._subjects: dict[str, Subject[Any]] = {s.name: Subject() for s in mapping.inputs}
        self._timers: dict[str, SerialDisposable] = {}
        self._publishers: dict[str, Any] = {}
        self._last_state: str | None = None
        self._subscription: DisposableBase | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._context: Any = None
        self._node: Any = None
        self._executor: Any = None
        self._disposed = False

    def streams(self) -> dict[str, Observable[Any]]:
        """Input name -> its values, emitted on the run's scheduler thread."""
        return dict(self._subjects)

    @property
    def spin_thread_id(self) -> int | None:
        """The spin thread's native id while it runs (for CPU accounting), else None."""
        thread = self._thread
        return thread.native_id if thread is not None and thread.is_alive() else None

    @property
    def node_name(self) -> str:
        """The node's fully qualified name, e.g. ``/robot/sortsketch``."""
        namespace = self.mapping.namespace.rstrip("/")
        return f"{namespace}/{self.mapping.node}"

    def setup(self, sink: Observable[Any]) -> None:
        """Open the node: context, subscriptions, publishers, spin thread; then listen
        to ``sink`` (the run's tick results) for the outputs to publish.

        Raises:
            SortsketchError: the node cannot be created (rclpy's reason in one line).
        """
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._context = rclpy.Context()
        try:
            rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
            self._node = rclpy.create_node(
                self.mapping.node, namespace=self.mapping.namespace, context=self._context
            )
            for spec in self.mapping.inputs:
                self._node.create_subscription(
                    self._classes[spec.name], spec.topic, self._callback(spec),
                    qos_profile(spec.qos),
                )
            for spec in self.mapping.outputs:
                self._publishers[spec.name] = self._node.create_publisher(
                    self._classes[spec.name], spec.topic, qos_profile(spec.qos)
                )
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException as error:  # rclpy raises its own types (RCLError, ...)
            self._close()
            if not isinstance(error, Exception):
                raise  # Ctrl-C while opening: closed, and on its way
            first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise SortsketchError(f"ros2: cannot open node {self.node_name}: {first}") from None
        for spec in self.mapping.inputs:
            if spec.stale_ms is not None:
                self._timers[spec.name] = SerialDisposable()
                self._arm(spec)
        self._thread = threading.Thread(target=self._spin, name="ros2-spin")
        self._thread.start()
        self._subscription = sink.subscribe(self._publish_tick)

    # --- inputs: spin thread -> run's scheduler ----------------------------------------

    def _spin(self) -> None:
        """The spin thread: run subscription callbacks until told to stop."""
        from rclpy.executors import ExternalShutdownException

        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except ExternalShutdownException:
                return
            except Exception as error:  # noqa: BLE001 (a bad message must not stop the node)
                if self._stop.is_set():
                    return
                log.warning("ros2: %s", error)

    def _callback(self, spec: TopicMap) -> Callable[[Any], None]:
        def on_message(message: Any) -> None:
            try:
                value = read_field(message, spec)
            except (TypeError, ValueError, AttributeError) as error:
                log.warning("ros2: input %s: unreadable message on %s: %s",
                            spec.name, spec.topic, error)
                return
            # RuntimeError: the run's loop is closed, the run is over
            with contextlib.suppress(RuntimeError):
                self._post(lambda: self._deliver(spec, value))

        return on_message

    def _deliver(self, spec: TopicMap, value: Any) -> None:
        """On the run's scheduler thread: emit the value and restart the staleness timer."""
        if self._disposed:
            return
        self.received[spec.name] += 1
        if spec.name in self.stale:
            self.stale.discard(spec.name)
            log.info("ros2: input %s: messages on %s again", spec.name, spec.topic)
        self._subjects[spec.name].on_next(value)
        if spec.stale_ms is not None:
            self._arm(spec)

    def _arm(self, spec: TopicMap) -> None:
        assert spec.stale_ms is not None
        self._timers[spec.name].disposable = self._scheduler.schedule_relative(
            spec.stale_ms / 1000, lambda _s, _st: self._go_stale(spec)
        )

    def _go_stale(self, spec: TopicMap) -> None:
        """The input's staleness timeout passed: warn (once per silence), and unless it
        never had a message (then it reads NaN already), make it read NaN."""
        if self._disposed:
            return
        reads = "NaN" if spec.kind == "number" else "false"
        if self.received[spec.name] == 0:
            log.warning("ros2: input %s: no message on %s yet after %g ms; it reads %s until "
                        "one arrives", spec.name, spec.topic, spec.stale_ms, reads)
            return
        self.stale.add(spec.name)
        log.warning("ros2: input %s: no message on %s for %g ms; it reads %s until one "
                    "arrives", spec.name, spec.topic, spec.stale_ms, reads)
        self._subjects[spec.name].on_next(None)

    # --- outputs: run's scheduler -> publishers ---------------------------------------

    def _publish_tick(self, result: Any) -> None:
        """Publish the mapped outputs of one tick result (and the state if it changed)."""
        for name, value in getattr(result, "outputs", ()):
            if name in self._publishers:
                self._publish(name, value)
        state = getattr(result, "state", None)
        if STATE_OUTPUT in self._publishers and state is not None and state != self._last_state:
            self._last_state = state
            self._publish(STATE_OUTPUT, state)

    def _publish(self, name: str, value: Any) -> None:
        spec = next(s for s in self.mapping.outputs if s.name == name)
        try:
            self._publishers[name].publish(build_message(self._classes[name], spec, value))
        except Exception as error:  # noqa: BLE001 (one bad value must not end the run)
            log.warning("ros2: output %s: cannot publish %r on %s: %s",
                        name, value, spec.topic, error)

    # --- release ------------------------------------------------------------------------

    def dispose(self) -> None:
        """Stop publishing and the timers, stop the spin thread, destroy the node and
        shut its rclpy context down. Safe to call twice."""
        if self._disposed:
            return
        self._disposed = True
        if self._subscription is not None:
            self._subscription.dispose()
        for timer in self._timers.values():
            timer.dispose()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(JOIN_TIMEOUT_S)
            if self._thread.is_alive():
                log.warning("ros2: the spin thread did not stop within %g s", JOIN_TIMEOUT_S)
        self._close()
        for subject in self._subjects.values():
            subject.on_completed()

    def _close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=1.0)
            self._executor = None
        if self._node is not None:
            self._node.destroy_node()
            self._node = None
        if self._context is not None and self._context.ok():
            self._context.try_shutdown()
        self._context = None


MAX_DOMAIN_ID = 232
"""The largest domain id DDS can map to ports (Fast DDS ends the process beyond it)."""


def check_domain_id(value: str | None) -> None:
    """``ROS_DOMAIN_ID`` as the environment gives it: unset, empty, or 0..232.

    Raises:
        SortsketchError: anything else, before the middleware sees it (for a domain
            beyond 232 Fast DDS ends the whole process without a word of ours).
    """
    if value is None or value.strip() == "":
        return
    text = value.strip()
    if not text.isdigit() or int(text) > MAX_DOMAIN_ID:
        shown = value if len(value) <= 20 else value[:17] + "..."
        raise SortsketchError(f"ROS_DOMAIN_ID={shown!r}: must be an integer from 0 to "
                              f"{MAX_DOMAIN_ID} (0-101 are safe on Linux)")


def make_ros_driver(mapping: RosMapping, scheduler: SchedulerBase, post: Post) -> Driver[Any, RosSource]:
    """The ROS 2 driver of ``mapping``: rclpy and the message classes are checked now;
    calling the driver opens the node (module docstring).

    Args:
        mapping: from :func:`load_mapping`.
        scheduler: the run's scheduler (staleness timers run on it).
        post: thread-safe hand-off to that scheduler's thread
            (``loop.call_soon_threadsafe`` for an asyncio scheduler).

    Raises:
        RosUnavailableError: rclpy cannot be imported.
        RosMappingError: a message type of the mapping cannot be imported (any more).
        SortsketchError: ``ROS_DOMAIN_ID`` is not a domain (:func:`check_domain_id`).
    """
    _require_rclpy()
    check_domain_id(os.environ.get("ROS_DOMAIN_ID"))
    classes: dict[str, Any] = {}
    for spec in (*mapping.inputs, *mapping.outputs):
        try:
            classes[spec.name] = message_class(spec.msg_type)
        except ValueError as error:
            raise RosMappingError(mapping.path, None, str(error)) from None

    def ros_driver(sink: Observable[Any]) -> RosSource:
        source = RosSource(mapping, classes, scheduler, post)
        source.setup(sink)
        return source

    return ros_driver
