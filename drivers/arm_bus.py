"""The arm's hardware edge: Dynamixel Protocol 2.0 through the real ``dynamixel_sdk``.

* the XM430's control-table addresses and unit conversions (ticks, radians,
  velocity units);
* the faults a bus operation raises (:class:`PortLostError`, :class:`ServoNoReplyError`,
  :class:`ServoRefusedError`; :class:`ArmPortError` when the port cannot be opened);
* :class:`ServoBus`, the small blocking interface the arm's worker thread calls,
  and :class:`DynamixelBus`, its implementation over the SDK with
  :class:`ExclusivePortHandler`, a PortHandler that opens the port with
  pyserial's ``exclusive=True`` (an ``flock``), so a second driver on the same
  port fails with :class:`ArmPortError` instead of interleaving packets.

The SDK's ``(data, result, error)`` tuples are turned into these exceptions here,
once, at the edge.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import termios
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, TypeVar

import serial
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from sortsketch.errors import SortsketchError

T = TypeVar("T")

# XM430 control table (Protocol 2.0).
ADDR_TORQUE_ENABLE = 64
ADDR_PROFILE_ACCELERATION = 108
ADDR_PROFILE_VELOCITY = 112
ADDR_GOAL_POSITION = 116
ADDR_PRESENT_POSITION = 132

TICKS_PER_REV = 4096
CENTER_TICKS = 2048
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV
RPM_PER_VELOCITY_UNIT = 0.229
#: The XM430's position-mode range: ticks 0..4095 around 2048 = 0 rad.
MECHANICAL_RANGE = ((0 - CENTER_TICKS) * RAD_PER_TICK, (4095 - CENTER_TICKS) * RAD_PER_TICK)
#: XM430-W350 no-load speed at 12 V (46 rpm), the fastest a joint can be asked to move.
MAX_SERVO_VELOCITY = 46 * 2 * math.pi / 60
#: Profile acceleration written at setup, in units of 214.577 rev/min^2 (20: about 7.5 rad/s^2).
PROFILE_ACCELERATION = 20
#: The U2D2's default USB latency timer, which the SDK assumes too.
DEFAULT_LATENCY_MS = 16.0


def rad_to_ticks(angle: float) -> int:
    """Goal position ticks for a joint angle in radians (2048 = 0 rad)."""
    return CENTER_TICKS + round(angle / RAD_PER_TICK)


def ticks_to_rad(ticks: int) -> float:
    """Joint angle in radians for a position in ticks."""
    return (ticks - CENTER_TICKS) * RAD_PER_TICK


def velocity_units(rad_per_s: float) -> int:
    """Profile velocity units (0.229 rev/min each) for a speed in rad/s, rounded up."""
    return math.ceil(rad_per_s * 60 / (2 * math.pi) / RPM_PER_VELOCITY_UNIT)


class ArmPortError(SortsketchError):
    """The arm's serial port cannot be opened (missing, or held by another process).

    ``port`` and ``reason`` say which and why, so a command can name its own flag.
    """

    def __init__(self, port: str, reason: str) -> None:
        """An error for ``port``, failing for ``reason``."""
        self.port = port
        self.reason = reason
        super().__init__(f"arm {port}: {reason}")


def _open_failure(error: BaseException) -> str:
    """A short reason for a failed ``serial.Serial`` open (pyserial's text repeats the path)."""
    text = str(error)
    code = getattr(error, "errno", None)
    if "exclusively lock" in text or code in (errno.EAGAIN, errno.EWOULDBLOCK):
        return "the port is held by another process (it could not be locked)"
    if "Could not configure port" in text or isinstance(error, termios.error):
        return "not a serial port (it cannot be configured as one)"
    if isinstance(code, int):
        return f"cannot open the port ({os.strerror(code)})"
    return f"cannot open the port ({text})"


class PortLostError(Exception):
    """The serial port failed during I/O (adapter unplugged, device gone)."""


class ServoNoReplyError(Exception):
    """A servo sent no (valid) status packet before the timeout."""


class ServoRefusedError(Exception):
    """A servo answered with an error in its status packet."""

    def __init__(self, servo_id: int, error: int, text: str):
        """Servo ``servo_id`` answered with status ``error``, which the SDK words as ``text``."""
        super().__init__(f"servo {servo_id} refused (error 0x{error:02x}): {text}")
        self.servo_id = servo_id
        self.error = error


class ExclusivePortHandler(PortHandler):
    """The SDK's PortHandler, opening the port exclusively and with a configurable latency.

    The SDK opens the port itself in ``setupPort``; this override is the same
    open with ``exclusive=True`` so the kernel refuses a second opener. The SDK
    also hard-codes a 16 ms USB latency in its status timeout; adapters set to
    1 ms (and the emulator) can use a shorter timeout, which matters because a
    servo that does not answer costs one full timeout per request.
    """

    def __init__(self, port_name: str, latency_ms: float = 16.0):
        """A handler for ``port_name``, not yet open; ``latency_ms`` as in the class doc."""
        super().__init__(port_name)
        self.latency_ms = latency_ms

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 (SDK override)
        """Open the port exclusively (SDK hook called by ``openPort`` / ``setBaudRate``)."""
        if self.is_open:
            self.closePort()
        self.ser = serial.Serial(
            port=self.port_name,
            baudrate=self.baudrate,
            bytesize=serial.EIGHTBITS,
            timeout=0,
            exclusive=True,
        )
        self.is_open: bool = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 (SDK override)
        """Status timeout for ``packet_length`` bytes: transfer time plus twice the latency."""
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_ms * 2.0 + 2.0


class ServoBus(Protocol):
    """The hardware edge: blocking servo-bus operations, called from one thread only.

    Raises :class:`PortLostError` when the port fails, :class:`ServoNoReplyError` /
    :class:`ServoRefusedError` for a single servo, :class:`ArmPortError` from ``open``.
    """

    @property
    def is_open(self) -> bool:
        """Whether the port is open."""

    def open(self) -> None:
        """Open the port (exclusively)."""

    def close(self) -> None:
        """Close the port if open; never raises."""

    def ping(self, servo_id: int) -> int:
        """The model number of a servo."""

    def write(self, servo_id: int, address: int, size: int, value: int) -> None:
        """Write one item of ``size`` bytes and wait for the servo's status."""

    def sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        """SYNC_WRITE one item to several servos (broadcast, no status)."""

    def sync_read(self, address: int, size: int, ids: Sequence[int]) -> dict[int, tuple[int, int]]:
        """SYNC_READ one item: ``{servo_id: (signed value, error byte)}`` of those answering."""


_IO_ERRORS = (serial.SerialException, OSError, termios.error)


class DynamixelBus:
    """:class:`ServoBus` over the real ``dynamixel_sdk`` (Protocol 2.0).

    Args:
        port: serial device path.
        baudrate: bus speed.
        latency_ms: USB latency assumed in status timeouts (see :class:`ExclusivePortHandler`).
    """

    def __init__(self, port: str, baudrate: int, *, latency_ms: float = DEFAULT_LATENCY_MS):
        """Store the settings; the port is opened by :meth:`open`."""
        self.port = port
        self.baudrate = baudrate
        self.latency_ms = latency_ms
        self._handler: ExclusivePortHandler | None = None
        self._packets = PacketHandler(2.0)

    @property
    def is_open(self) -> bool:
        """Whether the port is open."""
        return self._handler is not None

    def open(self) -> None:
        """Open the port exclusively; :class:`ArmPortError` if missing or busy."""
        self.close()
        handler = ExclusivePortHandler(self.port, self.latency_ms)
        try:
            opened = handler.setBaudRate(self.baudrate)
        except _IO_ERRORS as error:
            raise ArmPortError(self.port, _open_failure(error)) from error
        if not opened:
            raise ArmPortError(self.port, f"unsupported baud rate {self.baudrate}")
        self._handler = handler

    def close(self) -> None:
        """Close the port; errors of an already-dead device are ignored."""
        handler, self._handler = self._handler, None
        if handler is not None and handler.ser is not None:
            with contextlib.suppress(*_IO_ERRORS):
                handler.closePort()

    def _port(self) -> ExclusivePortHandler:
        if self._handler is None:
            raise PortLostError(f"arm port {self.port} is not open")
        return self._handler

    def _call(self, function: Callable[..., T], *args: Any) -> T:
        try:
            return function(*args)
        except _IO_ERRORS as error:
            raise PortLostError(f"{self.port}: {error}") from error

    def _check(self, servo_id: int, result: int, error: int) -> None:
        if result == COMM_RX_TIMEOUT:
            raise ServoNoReplyError(f"servo {servo_id}: no status packet")
        if result != COMM_SUCCESS:
            text = self._packets.getTxRxResult(result)
            if result in (-1001, -2000):  # COMM_TX_FAIL, COMM_TX_ERROR: the port itself failed.
                raise PortLostError(f"{self.port}: {text}")
            raise ServoNoReplyError(f"servo {servo_id}: {text}")
        if error & 0x7F:
            raise ServoRefusedError(servo_id, error, self._packets.getRxPacketError(error))

    def ping(self, servo_id: int) -> int:
        """PING one servo; its model number."""
        model, result, error = self._call(self._packets.ping, self._port(), servo_id)
        self._check(servo_id, result, error)
        return int(model)

    def write(self, servo_id: int, address: int, size: int, value: int) -> None:
        """WRITE one item and check the status packet."""
        function = {
            1: self._packets.write1ByteTxRx,
            2: self._packets.write2ByteTxRx,
            4: self._packets.write4ByteTxRx,
        }[size]
        unsigned = value & ((1 << (8 * size)) - 1)
        result, error = self._call(function, self._port(), servo_id, address, unsigned)
        self._check(servo_id, result, error)

    def sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        """SYNC_WRITE ``values`` (broadcast: no status packets to check)."""
        group = GroupSyncWrite(self._port(), self._packets, address, size)
        for servo_id, value in values.items():
            group.addParam(servo_id, list(value.to_bytes(size, "little", signed=value < 0)))
        result = self._call(group.txPacket)
        if result != COMM_SUCCESS:
            raise PortLostError(f"{self.port}: {self._packets.getTxRxResult(result)}")

    def sync_read(self, address: int, size: int, ids: Sequence[int]) -> dict[int, tuple[int, int]]:
        """SYNC_READ, collecting every status packet that arrives before the timeout.

        The SDK's ``GroupSyncRead.rxPacket`` stops at the first servo that does
        not answer and discards the packets after it; collecting by ID instead
        keeps the other servos' data when one is mute.
        """
        port = self._port()
        group = GroupSyncRead(port, self._packets, address, size)
        for servo_id in ids:
            group.addParam(servo_id)
        result = self._call(group.txPacket)
        if result != COMM_SUCCESS:
            raise PortLostError(f"{self.port}: {self._packets.getTxRxResult(result)}")
        replies: dict[int, tuple[int, int]] = {}
        wanted = set(ids)
        while len(replies) < len(wanted):
            packet, result = self._call(self._packets.rxPacket, port, False)
            if result != COMM_SUCCESS:
                break
            servo_id = packet[4]
            if servo_id in wanted:
                value = int.from_bytes(bytes(packet[9 : 9 + size]), "little", signed=True)
                replies[servo_id] = (value, packet[8])
        return replies
