"""Emulated XM430-W350 servos: control table, motion model, and a bus answering packets.

:class:`EmulatedServo` keeps one servo's control table as a byte array laid out
as on the real servo, with a simple motion model: when torque is on, the present
position moves toward the goal position at the profile velocity, driven by an
injected clock. :class:`ServoBank` answers decoded packets
(:mod:`sortsketch.drivers.dynamixel_protocol`) for several servos: bytes in,
bytes out, no I/O, so the protocol behaviour can be tested by calling it directly.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from sortsketch.drivers.dynamixel_protocol import (
    BROADCAST_ID,
    ERR_ACCESS,
    ERR_ALERT,
    ERR_CRC,
    ERR_DATA_LENGTH,
    ERR_DATA_RANGE,
    ERR_INSTRUCTION,
    INST_BULK_READ,
    INST_BULK_WRITE,
    INST_PING,
    INST_READ,
    INST_SYNC_READ,
    INST_SYNC_WRITE,
    INST_WRITE,
    MAX_ID,
    Packet,
    encode_status,
)

log = logging.getLogger(__name__)


MODEL_XM430_W350 = 1020
FIRMWARE_VERSION = 46
TICKS_PER_REV = 4096
#: One unit of profile velocity / present velocity, in revolutions per minute.
RPM_PER_VELOCITY_UNIT = 0.229


@dataclass(frozen=True)
class Item:
    """One control-table entry of the XM430-W350."""

    name: str
    address: int
    size: int
    writable: bool
    eeprom: bool
    default: int
    signed: bool = False


XM430_ITEMS: tuple[Item, ...] = (
    Item("model_number", 0, 2, False, True, MODEL_XM430_W350),
    Item("model_information", 2, 4, False, True, 0),
    Item("firmware_version", 6, 1, False, True, FIRMWARE_VERSION),
    Item("id", 7, 1, True, True, 1),
    Item("baud_rate", 8, 1, True, True, 3),
    Item("return_delay_time", 9, 1, True, True, 250),
    Item("drive_mode", 10, 1, True, True, 0),
    Item("operating_mode", 11, 1, True, True, 3),
    Item("velocity_limit", 44, 4, True, True, 200),
    Item("max_position_limit", 48, 4, True, True, 4095),
    Item("min_position_limit", 52, 4, True, True, 0),
    Item("torque_enable", 64, 1, True, False, 0),
    Item("led", 65, 1, True, False, 0),
    Item("status_return_level", 68, 1, True, False, 2),
    Item("hardware_error_status", 70, 1, False, False, 0),
    Item("profile_acceleration", 108, 4, True, False, 0),
    Item("profile_velocity", 112, 4, True, False, 0),
    Item("goal_position", 116, 4, True, False, 2048, signed=True),
    Item("moving", 122, 1, False, False, 0),
    Item("present_velocity", 128, 4, False, False, 0, signed=True),
    Item("present_position", 132, 4, False, False, 2048, signed=True),
    Item("present_temperature", 146, 1, False, False, 36),
)
_ITEMS_BY_NAME = {item.name: item for item in XM430_ITEMS}
_ITEMS_BY_ADDRESS = {item.address: item for item in XM430_ITEMS}
TABLE_SIZE = 147


class ServoError(Exception):
    """A request a servo refuses; ``code`` is the Protocol 2.0 error number for the status."""

    def __init__(self, code: int):
        """A refusal with Protocol 2.0 error number ``code``."""
        super().__init__(f"servo error 0x{code:02x}")
        self.code = code


@dataclass
class EmulatedServo:
    """The state of one XM430-W350: its control table and its motion model.

    The control table is a byte array laid out as on the real servo; reads of
    unlisted (reserved) addresses return zeros, writes to them are access errors.
    ``position`` is kept as a float so that slow motion is not lost to rounding.
    """

    servo_id: int
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    position: float = 2048.0
    last_time: float | None = None
    muted: bool = False
    writes: list[tuple[int, bytes]] = field(default_factory=list)

    def __post_init__(self) -> None:
        """Fill the control table with the defaults, this servo's ID and its position."""
        for item in XM430_ITEMS:
            self._store(item, item.default)
        self._store(_ITEMS_BY_NAME["id"], self.servo_id)
        self._store(_ITEMS_BY_NAME["present_position"], round(self.position))
        self._store(_ITEMS_BY_NAME["goal_position"], round(self.position))

    def _store(self, item: Item, value: int) -> None:
        raw = value.to_bytes(item.size, "little", signed=item.signed and value < 0)
        self.table[item.address : item.address + item.size] = raw

    def get(self, name: str) -> int:
        """The current value of a control-table item, by name (e.g. ``"goal_position"``)."""
        item = _ITEMS_BY_NAME[name]
        raw = bytes(self.table[item.address : item.address + item.size])
        return int.from_bytes(raw, "little", signed=item.signed)

    def set(self, name: str, value: int) -> None:
        """Set an item directly (test set-up, bypassing access rules), e.g. a hardware error."""
        self._store(_ITEMS_BY_NAME[name], value)
        if name == "present_position":
            self.position = float(value)

    def read(self, address: int, length: int) -> bytes:
        """``length`` bytes of the control table from ``address``."""
        if length < 1 or address + length > TABLE_SIZE:
            raise ServoError(ERR_ACCESS)
        return bytes(self.table[address : address + length])

    def write(self, address: int, data: bytes) -> None:
        """Write ``data`` at ``address`` with the servo's checks, all or nothing.

        Raises:
            ServoError: access error (read-only item, reserved address, EEPROM
                while torque is on, partial item), data range error (goal
                position outside the min/max position limits).
        """
        items = []
        offset = 0
        while offset < len(data):
            item = _ITEMS_BY_ADDRESS.get(address + offset)
            if item is None or not item.writable or offset + item.size > len(data):
                raise ServoError(ERR_ACCESS)
            if item.eeprom and self.get("torque_enable"):
                raise ServoError(ERR_ACCESS)
            chunk = data[offset : offset + item.size]
            value = int.from_bytes(chunk, "little", signed=item.signed)
            items.append((item, value))
            offset += item.size
        for item, value in items:
            self._check_range(item, value)
        for item, value in items:
            self._store(item, value)
        self.writes.append((address, bytes(data)))

    def _check_range(self, item: Item, value: int) -> None:
        if item.name == "goal_position" and not (
            self.get("min_position_limit") <= value <= self.get("max_position_limit")
        ):
            raise ServoError(ERR_DATA_RANGE)
        if item.name in ("torque_enable", "led") and value not in (0, 1):
            raise ServoError(ERR_DATA_RANGE)
        if item.name == "id" and not 0 <= value <= MAX_ID:
            raise ServoError(ERR_DATA_RANGE)

    @property
    def status_error(self) -> int:
        """The error byte of a successful status: the alert bit if a hardware error is set."""
        return ERR_ALERT if self.get("hardware_error_status") else 0

    def advance(self, now: float) -> None:
        """Move the present position toward the goal for the time elapsed since the last call.

        With torque on, the position moves at the profile velocity (0 means "as
        fast as possible": it jumps); with torque off it stays where it is.
        Profile acceleration is stored but not modelled.
        """
        dt = 0.0 if self.last_time is None else max(0.0, now - self.last_time)
        self.last_time = now
        goal = float(self.get("goal_position"))
        velocity_units = self.get("profile_velocity")
        speed = 0.0
        if self.get("torque_enable") and self.position != goal:
            if velocity_units == 0:
                self.position = goal
            else:
                ticks_per_s = velocity_units * RPM_PER_VELOCITY_UNIT / 60.0 * TICKS_PER_REV
                step = min(abs(goal - self.position), ticks_per_s * dt)
                direction = 1.0 if goal > self.position else -1.0
                self.position += direction * step
                speed = direction * velocity_units if self.position != goal else 0.0
        self._store(_ITEMS_BY_NAME["present_position"], round(self.position))
        self._store(_ITEMS_BY_NAME["present_velocity"], round(speed))
        moving = 1 if abs(goal - self.position) > 0.5 and self.get("torque_enable") else 0
        self._store(_ITEMS_BY_NAME["moving"], moving)


class ServoBank:
    """A bus of emulated servos answering decoded packets (no I/O: bytes in, bytes out).

    Separated from the pty plumbing so that the protocol behaviour can be tested
    by calling :meth:`handle` directly.
    """

    def __init__(self, ids: Iterable[int], clock: Callable[[], float]):
        """Servos with ``ids`` in their default state; ``clock`` drives their motion."""
        self.servos = {servo_id: EmulatedServo(servo_id) for servo_id in ids}
        self.clock = clock
        self.log: list[Packet] = []
        self._lock = threading.Lock()

    def servo(self, servo_id: int) -> EmulatedServo:
        """The servo currently answering to ``servo_id``."""
        for servo in self.servos.values():
            if servo.get("id") == servo_id:
                return servo
        raise KeyError(servo_id)

    def _find(self, servo_id: int) -> EmulatedServo | None:
        for servo in self.servos.values():
            if servo.get("id") == servo_id:
                return servo
        return None

    def _answering(self, servo_id: int) -> EmulatedServo | None:
        servo = self._find(servo_id)
        return None if servo is None or servo.muted else servo

    def handle(self, packet: Packet) -> bytes:
        """The bytes the bus sends back for one instruction packet (possibly none)."""
        with self._lock:
            self.log.append(packet)
            now = self.clock()
            for servo in self.servos.values():
                servo.advance(now)
            return self._dispatch(packet)

    def _dispatch(self, packet: Packet) -> bytes:
        target = packet.servo_id
        if not packet.crc_ok:
            servo = self._answering(target)
            return encode_status(target, ERR_CRC) if servo is not None else b""
        handler = {
            INST_PING: self._ping,
            INST_READ: self._read,
            INST_WRITE: self._write,
            INST_SYNC_READ: self._sync_read,
            INST_SYNC_WRITE: self._sync_write,
            INST_BULK_READ: self._bulk_read,
            INST_BULK_WRITE: self._bulk_write,
        }.get(packet.instruction)
        if handler is None:
            servo = self._answering(target)
            return encode_status(target, ERR_INSTRUCTION) if servo is not None else b""
        return handler(packet)

    def _ping(self, packet: Packet) -> bytes:
        if packet.servo_id == BROADCAST_ID:
            targets = sorted(self.servos.values(), key=lambda s: s.get("id"))
        else:
            found = self._find(packet.servo_id)
            targets = [found] if found is not None else []
        out = b""
        for servo in targets:
            if not servo.muted:
                params = servo.read(0, 2) + servo.read(6, 1)
                out += encode_status(servo.get("id"), servo.status_error, params)
        return out

    def _read(self, packet: Packet) -> bytes:
        servo = self._answering(packet.servo_id)
        if servo is None:
            return b""
        if len(packet.params) != 4:
            return encode_status(packet.servo_id, ERR_DATA_LENGTH)
        address = int.from_bytes(packet.params[0:2], "little")
        length = int.from_bytes(packet.params[2:4], "little")
        try:
            data = servo.read(address, length)
        except ServoError as error:
            return encode_status(packet.servo_id, error.code)
        return encode_status(packet.servo_id, servo.status_error, data)

    def _write(self, packet: Packet) -> bytes:
        servo = self._answering(packet.servo_id)
        if servo is None:
            return b""
        if len(packet.params) < 3:
            return encode_status(packet.servo_id, ERR_DATA_LENGTH)
        address = int.from_bytes(packet.params[0:2], "little")
        try:
            servo.write(address, packet.params[2:])
        except ServoError as error:
            return encode_status(packet.servo_id, error.code)
        return encode_status(packet.servo_id, servo.status_error)

    def _sync_read(self, packet: Packet) -> bytes:
        address = int.from_bytes(packet.params[0:2], "little")
        length = int.from_bytes(packet.params[2:4], "little")
        return b"".join(self._read_one(i, address, length) for i in packet.params[4:])

    def _bulk_read(self, packet: Packet) -> bytes:
        out = b""
        for offset in range(0, len(packet.params) - 4, 5):
            entry = packet.params[offset : offset + 5]
            address = int.from_bytes(entry[1:3], "little")
            out += self._read_one(entry[0], address, int.from_bytes(entry[3:5], "little"))
        return out

    def _read_one(self, servo_id: int, address: int, length: int) -> bytes:
        servo = self._answering(servo_id)
        if servo is None:
            return b""
        try:
            return encode_status(servo_id, servo.status_error, servo.read(address, length))
        except ServoError as error:
            return encode_status(servo_id, error.code)

    def _sync_write(self, packet: Packet) -> bytes:
        address = int.from_bytes(packet.params[0:2], "little")
        length = int.from_bytes(packet.params[2:4], "little")
        data = packet.params[4:]
        for offset in range(0, len(data) - length, length + 1):
            self._write_quietly(data[offset], address, data[offset + 1 : offset + 1 + length])
        return b""

    def _bulk_write(self, packet: Packet) -> bytes:
        data = packet.params
        offset = 0
        while offset + 5 <= len(data):
            address = int.from_bytes(data[offset + 1 : offset + 3], "little")
            length = int.from_bytes(data[offset + 3 : offset + 5], "little")
            self._write_quietly(data[offset], address, data[offset + 5 : offset + 5 + length])
            offset += 5 + length
        return b""

    def _write_quietly(self, servo_id: int, address: int, data: bytes) -> None:
        """A write from a broadcast instruction: no status packet, errors only logged."""
        servo = self._answering(servo_id)
        if servo is None:
            return
        try:
            servo.write(address, data)
        except ServoError as error:
            log.debug(
                "servo %d refused broadcast write at %d: 0x%02x", servo_id, address, error.code
            )
