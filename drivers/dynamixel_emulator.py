"""A Dynamixel Protocol 2.0 servo emulator speaking real bytes over a pseudo-terminal.

The emulator is the scripted double of the arm's servo bus: it opens a pty pair
(``os.openpty()``), serves the master side on its own thread and lets a client
(the real ``dynamixel_sdk`` through pyserial, or the arm driver) open the slave
side as if it were a U2D2 adapter. It implements the packet layer of the
ROBOTIS Protocol 2.0 specification (header ``FF FF FD 00``, ID, LENGTH,
INSTRUCTION, PARAMS, CRC-16 with polynomial 0x8005, byte stuffing) and a subset
of the XM430-W350 control table with a simple motion model: when torque is on,
the present position moves toward the goal position at the profile velocity.

Physics is driven by an injected ``clock`` (seconds as a float) that is read
once per request, so tests can make motion deterministic by passing a manual
clock. Faults can be injected: :meth:`DynamixelEmulator.mute` (a servo stops
answering) and :meth:`DynamixelEmulator.unplug` (the pty is closed, as if the
USB adapter was pulled); :meth:`DynamixelEmulator.replug` brings a fresh pty
back under the same stable symlink, as udev's ``/dev/serial/by-id`` does.

Pyserial accepts the pty slave path and ``baudrate=1_000_000`` on Linux (the
baud rate is stored in the termios settings of the pty and otherwise ignored),
and ``exclusive=True`` (an ``flock``) works on it, so no special handling is
needed. The slave is put in raw mode by the emulator before any client opens it
so that no line discipline (echo, CR/LF mapping) touches the bytes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_STATUS = 0x55

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80

MODEL_XM430_W350 = 1020
FIRMWARE_VERSION = 46
TICKS_PER_REV = 4096
#: One unit of profile velocity / present velocity, in revolutions per minute.
RPM_PER_VELOCITY_UNIT = 0.229


def _make_crc_table() -> tuple[int, ...]:
    """The 256-entry table of the Dynamixel CRC-16 (CRC-16/BUYPASS: poly 0x8005, MSB first).

    Entry ``i`` is the CRC register after shifting byte ``i`` through a zero
    register, computed bit by bit from the polynomial.
    """
    table = []
    for byte in range(256):
        register = byte << 8
        for _ in range(8):
            register = ((register << 1) ^ 0x8005) if register & 0x8000 else register << 1
        table.append(register & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """The Dynamixel CRC-16 of ``data`` (initial value 0, no reflection, no final xor)."""
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in an instruction+parameters body."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the ``FD`` that :func:`stuff` inserted after every ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and out[-3:-1] == b"\xff\xff" and body[i + 1 : i + 2] == b"\xfd":
            i += 1
        i += 1
    return bytes(out)


def encode_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet: header, ID, LENGTH, stuffed body and CRC."""
    body = stuff(bytes([instruction]) + params)
    head = HEADER + bytes([servo_id]) + (len(body) + 2).to_bytes(2, "little")
    crc = crc16(head + body)
    return head + body + crc.to_bytes(2, "little")


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) carrying an error byte and parameters."""
    return encode_packet(servo_id, INST_STATUS, bytes([error]) + params)


@dataclass(frozen=True)
class Packet:
    """A decoded packet: unstuffed instruction and parameters, and whether its CRC matched."""

    servo_id: int
    instruction: int
    params: bytes
    crc_ok: bool = True


class PacketParser:
    """Incremental decoder: feed it bytes as they arrive, get complete packets back.

    Bytes before a header are skipped; a packet whose CRC does not match is still
    returned (``crc_ok=False``) so that the servo it addresses can answer with a
    CRC error, as real servos do.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        """Append ``data`` and return every packet completed by it, in order."""
        self._buffer += data
        packets: list[Packet] = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:
                # Keep a possible partial header at the end.
                del self._buffer[: max(0, len(self._buffer) - 3)]
                return packets
            del self._buffer[:start]
            if len(self._buffer) < 7:
                return packets
            length = int.from_bytes(self._buffer[5:7], "little")
            if length < 3:
                del self._buffer[:4]
                continue
            total = 7 + length
            if len(self._buffer) < total:
                return packets
            raw = bytes(self._buffer[:total])
            del self._buffer[:total]
            crc_ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
            body = unstuff(raw[7:-2])
            packets.append(Packet(raw[4], body[0], body[1:], crc_ok))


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


class DynamixelEmulator:
    """Several XM430-W350 servos on one emulated bus, reachable as a serial port.

    Lifecycle: the constructor stores configuration; :meth:`start` opens the pty
    and the serving thread; :meth:`stop` closes both. Use as a context manager
    in tests. :attr:`port` is the path to open (a stable symlink if ``link`` was
    given, otherwise the pty slave's ``/dev/pts/N``).

    Args:
        ids: servo IDs on the bus.
        clock: the time source of the motion model, in seconds; defaults to
            ``time.monotonic``. Pass a manual clock for deterministic motion.
        link: optional path of a symlink to the current pty slave, kept across
            :meth:`unplug` / :meth:`replug` so a client can reconnect by name.
    """

    def __init__(
        self,
        ids: Iterable[int] = (11, 12, 13, 14, 15),
        *,
        clock: Callable[[], float] | None = None,
        link: str | os.PathLike[str] | None = None,
    ):
        self.bank = ServoBank(ids, clock or time.monotonic)
        self._link = Path(link) if link is not None else None
        self._slave_name: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def port(self) -> str:
        """The path a client opens to reach the bus."""
        if self._link is not None:
            return str(self._link)
        if self._slave_name is None:
            raise RuntimeError("emulator not started")
        return self._slave_name

    @property
    def plugged(self) -> bool:
        """Whether the pty is currently open and served."""
        return self._thread is not None

    def servo(self, servo_id: int) -> EmulatedServo:
        """The emulated servo with this ID (for assertions and fault injection)."""
        return self.bank.servo(servo_id)

    def mute(self, servo_id: int, muted: bool = True) -> None:
        """Make a servo stop answering (no status packets, instructions ignored)."""
        self.bank.servo(servo_id).muted = muted

    def start(self) -> DynamixelEmulator:
        """Open a pty pair and serve it on a background thread."""
        if self._thread is not None:
            return self
        master, slave = os.openpty()
        tty.setraw(slave)
        self._slave_name = os.ttyname(slave)
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()
            self._link.symlink_to(self._slave_name)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._serve, args=(master, slave, self._stop), name="dxl-emulator", daemon=True
        )
        self._thread.start()
        return self

    def unplug(self) -> None:
        """Close the pty (the adapter is gone): the client's next I/O fails with EIO."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()
        self._thread = None
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()

    def replug(self) -> None:
        """Bring the bus back on a fresh pty (same symlink, servos keep their state)."""
        self.start()

    def stop(self) -> None:
        """Stop serving and release the pty."""
        self.unplug()

    def __enter__(self) -> DynamixelEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self, master: int, slave: int, stop: threading.Event) -> None:
        """Read instruction bytes from the master side and write status packets back."""
        parser = PacketParser()
        try:
            while not stop.is_set():
                readable, _, _ = select.select([master], [], [], 0.01)
                if not readable:
                    continue
                try:
                    data = os.read(master, 4096)
                except OSError:
                    continue
                for packet in parser.feed(data):
                    reply = self.bank.handle(packet)
                    if reply:
                        os.write(master, reply)
        finally:
            os.close(master)
            os.close(slave)

    def received(self, instruction: int | None = None) -> Iterator[Packet]:
        """The instruction packets received so far, optionally of one instruction."""
        for packet in list(self.bank.log):
            if instruction is None or packet.instruction == instruction:
                yield packet
