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

The pieces: :mod:`sortsketch.drivers.dynamixel_protocol` (the packet codec),
:mod:`sortsketch.drivers.dynamixel_servo` (servo model and the bus answering
packets, no I/O) and, here, :class:`DynamixelEmulator`, the pty transport.

Pyserial accepts the pty slave path and ``baudrate=1_000_000`` on Linux (the
baud rate is stored in the termios settings of the pty and otherwise ignored),
and ``exclusive=True`` (an ``flock``) works on it, so no special handling is
needed. The slave is put in raw mode by the emulator before any client opens it
so that no line discipline (echo, CR/LF mapping) touches the bytes.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from sortsketch.drivers.dynamixel_protocol import (
    BROADCAST_ID,
    ERR_ACCESS,
    ERR_ALERT,
    ERR_CRC,
    ERR_DATA_LENGTH,
    ERR_DATA_LIMIT,
    ERR_DATA_RANGE,
    ERR_INSTRUCTION,
    ERR_RESULT_FAIL,
    HEADER,
    INST_BULK_READ,
    INST_BULK_WRITE,
    INST_PING,
    INST_READ,
    INST_STATUS,
    INST_SYNC_READ,
    INST_SYNC_WRITE,
    INST_WRITE,
    MAX_ID,
    Packet,
    PacketParser,
    crc16,
    encode_packet,
    encode_status,
    stuff,
    unstuff,
)
from sortsketch.drivers.dynamixel_servo import (
    FIRMWARE_VERSION,
    MODEL_XM430_W350,
    RPM_PER_VELOCITY_UNIT,
    TABLE_SIZE,
    TICKS_PER_REV,
    XM430_ITEMS,
    EmulatedServo,
    Item,
    ServoBank,
    ServoError,
)

__all__ = [
    "BROADCAST_ID", "ERR_ACCESS", "ERR_ALERT", "ERR_CRC", "ERR_DATA_LENGTH", "ERR_DATA_LIMIT",
    "ERR_DATA_RANGE", "ERR_INSTRUCTION", "ERR_RESULT_FAIL", "FIRMWARE_VERSION", "HEADER",
    "INST_BULK_READ", "INST_BULK_WRITE", "INST_PING", "INST_READ", "INST_STATUS",
    "INST_SYNC_READ", "INST_SYNC_WRITE", "INST_WRITE", "MAX_ID", "MODEL_XM430_W350",
    "RPM_PER_VELOCITY_UNIT", "TABLE_SIZE", "TICKS_PER_REV", "XM430_ITEMS", "DynamixelEmulator",
    "EmulatedServo", "Item", "Packet", "PacketParser", "ServoBank", "ServoError", "crc16",
    "encode_packet", "encode_status", "stuff", "unstuff",
]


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
        """Store the configuration; the pty is opened by :meth:`start`."""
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
        """Start serving (see :meth:`start`)."""
        return self.start()

    def __exit__(self, *exc: object) -> None:
        """Stop serving (see :meth:`stop`)."""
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
