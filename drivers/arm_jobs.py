"""The arm's servo procedures, each one blocking job for the bus worker thread.

Connect (open the port and set every servo up), write goals, read present
positions, torque off and release: what :class:`~sortsketch.drivers.arm.ArmDriver`
submits to its :class:`~sortsketch.drivers.arm_worker.BusWorker`. They talk to a
:class:`~sortsketch.drivers.arm_bus.ServoBus` and return outcomes or raise its
faults; the driver collects them on its scheduler.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from sortsketch.drivers.arm_bus import (
    ADDR_GOAL_POSITION,
    ADDR_PRESENT_POSITION,
    ADDR_PROFILE_ACCELERATION,
    ADDR_PROFILE_VELOCITY,
    ADDR_TORQUE_ENABLE,
    PROFILE_ACCELERATION,
    PortLostError,
    ServoBus,
    ServoNoReplyError,
    ServoRefusedError,
    ticks_to_rad,
    velocity_units,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Connected:
    """Outcome of a (re)connect job: present positions and per-servo setup failures."""

    positions: dict[int, float]
    faults: dict[int, str]


class ArmJobs:
    """The servo procedures of one arm, run on the worker thread only.

    Args:
        bus: the servo bus (not yet open).
        ids: the servo IDs, base yaw to gripper.
        max_velocity: the largest commanded joint speed, rad/s (sets the profile velocity).
    """

    def __init__(self, bus: ServoBus, ids: Sequence[int], max_velocity: float):
        """Store the bus and the settings; nothing is sent until a job runs."""
        self.bus = bus
        self.ids = tuple(ids)
        self.max_velocity = max_velocity

    def connect(self) -> Connected:
        """Open the port, set up every servo, read where the answering ones are.

        Raises:
            ArmPortError: the port cannot be opened.
            PortLostError: the port fails during set-up.
        """
        self.bus.open()
        faults: dict[int, str] = {}
        for servo_id in self.ids:
            try:
                self.set_up(servo_id)
            except (ServoNoReplyError, ServoRefusedError) as error:
                faults[servo_id] = str(error)
        answering = [i for i in self.ids if i not in faults]
        replies = self.bus.sync_read(ADDR_PRESENT_POSITION, 4, answering) if answering else {}
        positions = {servo_id: ticks_to_rad(value) for servo_id, (value, _) in replies.items()}
        return Connected(positions, faults)

    def set_up(self, servo_id: int) -> None:
        """Ping one servo, write its motion profile, turn its torque on."""
        self.bus.ping(servo_id)
        self.bus.write(servo_id, ADDR_PROFILE_ACCELERATION, 4, PROFILE_ACCELERATION)
        profile_velocity = velocity_units(self.max_velocity * 1.2)
        self.bus.write(servo_id, ADDR_PROFILE_VELOCITY, 4, profile_velocity)
        self.bus.write(servo_id, ADDR_TORQUE_ENABLE, 1, 1)

    def write_goal(self, goal: dict[int, int]) -> None:
        """SYNC_WRITE goal positions ``{servo_id: ticks}``."""
        self.bus.sync_write(ADDR_GOAL_POSITION, 4, goal)

    def read_present(self) -> dict[int, tuple[int, int]]:
        """SYNC_READ present positions: ``{servo_id: (ticks, error byte)}`` of those answering."""
        return self.bus.sync_read(ADDR_PRESENT_POSITION, 4, self.ids)

    def torque_off(self) -> None:
        """Torque off every servo in one broadcast."""
        self.bus.sync_write(ADDR_TORQUE_ENABLE, 1, {servo_id: 0 for servo_id in self.ids})

    def release(self, answering: Iterable[int]) -> None:
        """Torque off (one broadcast, then confirmed per answering servo) and close."""
        try:
            if self.bus.is_open:
                self.torque_off()
                for servo_id in answering:
                    with contextlib.suppress(ServoNoReplyError, ServoRefusedError):
                        self.bus.write(servo_id, ADDR_TORQUE_ENABLE, 1, 0)
        except PortLostError as error:
            log.warning("arm: port lost during torque off: %s", error)
        finally:
            self.bus.close()

    def close(self) -> None:
        """Close the port (after a fault); never raises."""
        self.bus.close()
