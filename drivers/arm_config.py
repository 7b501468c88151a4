"""The arm driver's configuration, validated eagerly.

:func:`validate` checks every setting :func:`~sortsketch.drivers.arm.make_arm_driver`
takes and raises :class:`~sortsketch.errors.UsageError` with one line naming the
setting, before the driver is returned (Cycle's ``makeHTTPDriver`` habit);
:class:`ArmConfig` holds the result.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from reactivex import abc

from sortsketch.drivers.arm_bus import MAX_SERVO_VELOCITY, MECHANICAL_RANGE, ServoBus
from sortsketch.errors import UsageError

SUPPORTED_BAUDRATES = (57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
DEFAULT_IDS = (11, 12, 13, 14, 15)
DEFAULT_LIMIT = 0.6
"""Default joint limit, +- radians, far inside the mechanical range."""


@dataclass(frozen=True)
class ArmConfig:
    """Validated configuration of the arm driver (see :func:`make_arm_driver`)."""

    port: str
    ids: tuple[int, ...]
    baudrate: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_velocity: float
    control_hz: float
    read_hz: float
    scheduler: abc.SchedulerBase | None
    port_factory: Callable[[str, int], ServoBus]
    backoff_initial: float
    backoff_max: float



def validate(
    port: str,
    ids: Sequence[int],
    baudrate: int,
    joint_limits: Mapping[int, tuple[float, float]] | None,
    max_velocity: float,
    control_hz: float,
    read_hz: float,
    backoff: tuple[float, float],
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Check every setting; the (lower, upper) limits per joint.

    Raises:
        UsageError: a setting out of range, with the setting and its value.
    """
    if not isinstance(port, str) or not port:
        raise UsageError(f"arm: port must be a device path, got {port!r}")
    ids = tuple(ids)
    if len(ids) != 5 or len(set(ids)) != 5:
        raise UsageError(
            f"arm: need 5 distinct servo ids (yaw, shoulder, elbow, wrist, gripper), got {ids}"
        )
    for servo_id in ids:
        if not isinstance(servo_id, int) or isinstance(servo_id, bool) or not 0 <= servo_id <= 252:
            raise UsageError(f"arm: servo id {servo_id!r} is not an integer in 0..252")
    if baudrate not in SUPPORTED_BAUDRATES:
        raise UsageError(f"arm: baudrate {baudrate} is not one of {SUPPORTED_BAUDRATES}")
    if joint_limits is None:
        joint_limits = {servo_id: (-DEFAULT_LIMIT, DEFAULT_LIMIT) for servo_id in ids}
    if set(joint_limits) != set(ids):
        raise UsageError(
            f"arm: joint_limits must give limits for ids {sorted(ids)}, got {sorted(joint_limits)}"
        )
    low_mech, high_mech = MECHANICAL_RANGE
    for servo_id, (low, high) in joint_limits.items():
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise UsageError(
                f"arm: joint limits of servo {servo_id} ({low}, {high}) are not an interval"
            )
        if low < low_mech or high > high_mech:
            raise UsageError(
                f"arm: joint limits of servo {servo_id} ({low:g}, {high:g}) rad exceed the "
                f"mechanical range ({low_mech:.4f}, {high_mech:.4f})"
            )
    if not (math.isfinite(max_velocity) and 0 < max_velocity <= MAX_SERVO_VELOCITY):
        raise UsageError(
            f"arm: max_velocity {max_velocity} rad/s must be in (0, {MAX_SERVO_VELOCITY:.2f}]"
        )
    if not (math.isfinite(control_hz) and 1 <= control_hz <= 200):
        raise UsageError(f"arm: control_hz {control_hz} must be in 1..200")
    if not (math.isfinite(read_hz) and 0 < read_hz <= control_hz):
        raise UsageError(f"arm: read_hz {read_hz} must be in (0, control_hz]")
    initial, maximum = backoff
    if not (0 < initial <= maximum):
        raise UsageError(f"arm: reconnect backoff {backoff} must satisfy 0 < initial <= maximum")
    lower = tuple(float(joint_limits[i][0]) for i in ids)
    upper = tuple(float(joint_limits[i][1]) for i in ids)
    return lower, upper



def validate_latency(latency_ms: object) -> float:
    """The adapter latency in ms, checked to be a number in (0, 1000].

    Raises:
        UsageError: not a number, or out of range.
    """
    if isinstance(latency_ms, bool) or not (
        isinstance(latency_ms, int | float) and math.isfinite(latency_ms) and 0 < latency_ms <= 1000
    ):
        raise UsageError(f"arm: latency_ms {latency_ms!r} must be in (0, 1000]")
    return float(latency_ms)
