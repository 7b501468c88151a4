"""ROS 2 messages: classes by type name, field types, and values read and written.

A mapping names message types (``pkg/msg/Name``) and field paths; this module
imports the class of a type (after checking the name, so that a mapping names
a message package, never a file), finds the ROS type of a field, reads an
input's value from a received message and builds the message of an output's
value. rclpy and the message packages are imported only here and in the node
(:mod:`sortsketch.drivers.ros2`).
"""

from __future__ import annotations

import importlib
import math
import re
from typing import TYPE_CHECKING, Any

from sortsketch.errors import SortsketchError

if TYPE_CHECKING:
    from sortsketch.drivers.ros2_mapping import Qos, TopicMap

INSTALL_HINT = (
    "install the ROS extra (pip install -e '.[ros]'), or source a ROS 2 installation "
    "(e.g. source /opt/ros/jazzy/setup.bash) so that rclpy is importable"
)

_MSG_TYPE = re.compile(r"([a-z][a-z0-9_]*)/msg/([A-Z][A-Za-z0-9]*)")
FLOATS = {"float", "double"}
"""The ROS types of floating-point fields."""
INTS = {f"{s}int{n}" for s in ("", "u") for n in (8, 16, 32, 64)}
"""The ROS types of integer fields."""
STRINGS = re.compile(r"w?string(<=\d+)?")
"""The ROS types of string fields (bounded or not)."""


class RosUnavailableError(SortsketchError):
    """``--ros`` on a machine where rclpy cannot be imported; says how to install it."""

    def __init__(self, reason: str) -> None:
        """``--ros needs rclpy (REASON): HOW TO INSTALL IT``."""
        self.reason = reason
        super().__init__(f"--ros needs rclpy ({reason}): {INSTALL_HINT}")


def rclpy_available() -> bool:
    """Whether ``rclpy`` can be imported here (the extra, or a sourced ROS 2)."""
    try:
        importlib.import_module("rclpy")
    except ImportError:
        return False
    return True


def require_rclpy() -> Any:
    """The ``rclpy`` module; :class:`RosUnavailableError` when it cannot be imported."""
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
    if spec.field_type in INTS:
        value = int(round(float(value)))
        bits = int(spec.field_type.lstrip("uint"))
        low, high = (0, 2**bits - 1) if spec.field_type[0] == "u" else (-(2 ** (bits - 1)),
                                                                         2 ** (bits - 1) - 1)
        if not low <= value <= high:
            raise ValueError(f"{value} is outside the range of {spec.field_type} "
                             f"[{low}, {high}]")
    elif spec.field_type in FLOATS:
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
