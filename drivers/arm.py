"""The arm driver: an OpenMANIPULATOR-X used as a neck, over Dynamixel Protocol 2.0.

The sink is an Observable of gesture names (``"nod"``, ``"shake"``,
``"tilt_left"``, ``"tilt_right"``, ``"rest"``); the source reports present
joint positions, faults, and a status snapshot.

Structure, from the stream side to the wire:

* :func:`~sortsketch.drivers.arm_trajectory.gesture_commands` turns gestures
  into clamped, velocity-limited joint commands on the injected scheduler.
* :class:`ArmDriver` runs a control tick on the same scheduler. It hands write
  jobs (SYNC_WRITE of goal positions) and periodic read jobs (SYNC_READ of
  present positions) to a single worker thread, and on later ticks collects
  their outcomes: it emits positions and errors, tracks which servos answer,
  and after a lost port schedules reconnect attempts with exponential backoff
  on the scheduler. A servo that answers again after a silence (it missed its
  setup, or lost power and with it its torque) is set up again. Stream logic never blocks and never raises into the stream.
* :class:`_BusWorker` is the one thread that talks to the hardware: the SDK
  blocks and busy-waits, and its PortHandler is not thread-safe.
* :class:`ServoBus` is the small hardware interface the worker calls;
  :class:`DynamixelBus` implements it with the real ``dynamixel_sdk`` and
  :class:`ExclusivePortHandler`, a PortHandler that opens the port with
  pyserial's ``exclusive=True`` (an ``flock``), so a second driver on the same
  port fails with :class:`ArmPortError` instead of interleaving packets.

Torque off, always: :meth:`ArmDriver.dispose` (idempotent) sends torque-off to
every servo and closes the port. The app should call it in a ``finally``; as a
backstop the driver registers ``dispose`` with :mod:`atexit`, which also runs
when an uncaught ``KeyboardInterrupt`` (Ctrl-C) ends the program. That works
because the worker is a daemon thread of our own (not a ``concurrent.futures``
executor, which refuses new jobs once interpreter shutdown begins, before
``atexit`` handlers run). Ctrl-C interrupts only the main thread, so a job in
progress on the worker completes and the torque-off job runs after it.
SIGTERM bypasses atexit by default; an app that wants torque-off on SIGTERM
should turn it into ``SystemExit`` (``signal.signal(SIGTERM, lambda *_: sys.exit(1))``).
A driver does not install signal handlers itself.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import logging
import math
import os
import queue
import termios
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from functools import partial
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
from reactivex import Observable, abc
from reactivex.disposable import SerialDisposable
from reactivex.scheduler import EventLoopScheduler
from reactivex.subject import Subject

from sortsketch.drivers.arm_trajectory import GESTURES, TrajectoryPlanner, gesture_commands
from sortsketch.errors import SortsketchError, UsageError

log = logging.getLogger(__name__)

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
SUPPORTED_BAUDRATES = (57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
DEFAULT_IDS = (11, 12, 13, 14, 15)
DEFAULT_LIMIT = 0.6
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


class _BusWorker:
    """One daemon thread running bus jobs in order; jobs report through futures."""

    def __init__(self, name: str):
        self._name = name
        self._jobs: queue.SimpleQueue[tuple[Future[Any], Callable[[], Any]] | None] = (
            queue.SimpleQueue()
        )
        self._thread: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        """Whether the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start the thread."""
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], T]) -> Future[T]:
        """Queue ``job``; its result or exception arrives in the returned future."""
        future: Future[T] = Future()
        self._jobs.put((future, job))
        return future

    def stop(self, timeout: float) -> None:
        """Finish queued jobs, then end the thread (waits up to ``timeout`` seconds)."""
        if self._thread is None:
            return
        self._jobs.put(None)
        self._thread.join(timeout)
        self._thread = None

    def _run(self) -> None:
        while (item := self._jobs.get()) is not None:
            future, job = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(job())
            except BaseException as error:  # noqa: BLE001 (delivered to the future's reader)
                future.set_exception(error)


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


@dataclass(frozen=True)
class _Connected:
    """Outcome of a (re)connect job: present positions and per-servo setup failures."""

    positions: dict[int, float]
    faults: dict[int, str]


class ArmSource(Protocol):
    """What the arm driver returns: present positions, faults, a status snapshot."""

    @property
    def positions(self) -> Observable[dict[int, float]]:
        """Present joint positions ``{servo_id: radians}`` of the servos that answered."""

    @property
    def errors(self) -> Observable[str]:
        """One message per fault: a servo stops answering, the port is lost, a reconnect fails."""

    def status(self) -> dict[str, Any]:
        """A snapshot: connection state, per-servo health, commanded and present poses."""

    def streams(self) -> dict[str, Observable[Any]]:
        """``arm.positions`` and ``arm.errors``, for the record driver (no sketch input)."""

    def dispose(self) -> None:
        """Torque off, close the port, stop; idempotent."""


class ArmDriver:
    """The live arm source. Constructed by the closure of :func:`make_arm_driver`.

    The constructor only stores configuration; :meth:`setup` opens the port
    and starts the worker and the control tick; :meth:`dispose` releases them.
    """

    def __init__(self, config: ArmConfig, gestures: Observable[str]):
        self.config = config
        self._gestures = gestures
        self._planner = TrajectoryPlanner(
            config.lower, config.upper, config.max_velocity, config.control_hz
        )
        self._positions: Subject[dict[int, float]] = Subject()
        self._errors: Subject[str] = Subject()
        self._lock = threading.RLock()
        self._worker = _BusWorker(f"arm-bus {config.port}")
        self._bus: ServoBus = config.port_factory(config.port, config.baudrate)
        self._inflight: dict[str, Future[Any]] = {}
        self._state = "new"
        self._servos: dict[int, str] = {servo_id: "unknown" for servo_id in config.ids}
        self._commanded: dict[int, float] = {}
        self._present: dict[int, float] = {}
        self._goal_dirty = False
        self._ticks_since_read = 0
        self._attempts = 0
        self._reconnects = 0
        self._last_error: str | None = None
        self._scheduler: abc.SchedulerBase | None = None
        self._own_scheduler: EventLoopScheduler | None = None
        self._tick_subscription = SerialDisposable()
        self._command_subscription = SerialDisposable()
        self._reconnect_timer = SerialDisposable()

    @property
    def positions(self) -> Observable[dict[int, float]]:
        """Present joint positions in radians, at the read rate, on the scheduler's thread."""
        return self._positions

    @property
    def errors(self) -> Observable[str]:
        """Fault messages, on the scheduler's thread."""
        return self._errors

    def streams(self) -> dict[str, Observable[Any]]:
        """``arm.positions`` and ``arm.errors``: recorded by the runtime, read by no sketch."""
        return {"arm.positions": self._positions, "arm.errors": self._errors}

    def setup(self) -> None:
        """Open the port, set up the servos, start the control tick.

        Raises:
            ArmPortError: the port is missing or held by another process.
        """
        self._worker.start()
        connecting = self._worker.submit(self._connect)
        try:
            connected = connecting.result()
        except BaseException:
            self._worker.stop(timeout=1.0)
            raise
        # The outcome is reported by the first tick, once the app has subscribed.
        self._inflight["connect"] = connecting
        self._state = "connecting"
        initial = [connected.positions.get(servo_id, 0.0) for servo_id in self.config.ids]
        self._commanded = dict(zip(self.config.ids, initial, strict=True))
        if self.config.scheduler is None:
            self._own_scheduler = EventLoopScheduler()
        scheduler = self.config.scheduler or self._own_scheduler
        assert scheduler is not None
        self._scheduler = scheduler
        commands = gesture_commands(
            self._gestures,
            self._planner,
            initial,
            self.config.ids,
            scheduler=scheduler,
            on_unknown=self._on_unknown,
        )
        self._command_subscription.disposable = commands.subscribe(
            self._on_command, self._on_sink_error, scheduler=scheduler
        )
        self._schedule_tick(scheduler.to_seconds(scheduler.now), 1)
        atexit.register(self.dispose)

    def status(self) -> dict[str, Any]:
        """Connection state, per-servo health, last error, commanded and present poses."""
        with self._lock:
            return {
                "port": self.config.port,
                "state": self._state,
                "servos": dict(self._servos),
                "reconnects": self._reconnects,
                "reconnect_attempts": self._attempts,
                "last_error": self._last_error,
                "commanded": dict(self._commanded),
                "present": dict(self._present),
            }

    def drain(self, timeout: float = 5.0) -> None:
        """Wait until every bus job queued so far has run (for tests and demos)."""
        if self._worker.alive:
            self._worker.submit(lambda: None).result(timeout)

    def dispose(self) -> None:
        """Stop commanding, torque off every servo, close the port; safe to call twice."""
        with self._lock:
            if self._state in ("disposed", "new"):
                self._state = "disposed"
                return
            self._state = "disposed"
            self._tick_subscription.dispose()
            self._command_subscription.dispose()
            self._reconnect_timer.dispose()
        atexit.unregister(self.dispose)
        if self._worker.alive:
            try:
                self._worker.submit(self._release).result(timeout=5.0)
            except Exception as error:  # noqa: BLE001 (dispose must not raise)
                log.error("arm: torque off failed: %s", error)
            self._worker.stop(timeout=1.0)
        self._errors.on_completed()
        self._positions.on_completed()
        if self._own_scheduler is not None:
            self._own_scheduler.dispose()

    # Jobs: run on the worker thread, talk to the bus, return outcomes.

    def _connect(self) -> _Connected:
        bus = self._bus
        bus.open()
        faults: dict[int, str] = {}
        for servo_id in self.config.ids:
            try:
                self._set_up(servo_id)
            except (ServoNoReplyError, ServoRefusedError) as error:
                faults[servo_id] = str(error)
        answering = [i for i in self.config.ids if i not in faults]
        replies = bus.sync_read(ADDR_PRESENT_POSITION, 4, answering) if answering else {}
        positions = {servo_id: ticks_to_rad(value) for servo_id, (value, _) in replies.items()}
        return _Connected(positions, faults)

    def _set_up(self, servo_id: int) -> None:
        """Ping one servo, write its motion profile, turn its torque on."""
        self._bus.ping(servo_id)
        self._bus.write(servo_id, ADDR_PROFILE_ACCELERATION, 4, PROFILE_ACCELERATION)
        profile_velocity = velocity_units(self.config.max_velocity * 1.2)
        self._bus.write(servo_id, ADDR_PROFILE_VELOCITY, 4, profile_velocity)
        self._bus.write(servo_id, ADDR_TORQUE_ENABLE, 1, 1)

    def _write_goal(self, goal: dict[int, int]) -> None:
        self._bus.sync_write(ADDR_GOAL_POSITION, 4, goal)

    def _read_present(self) -> dict[int, tuple[int, int]]:
        return self._bus.sync_read(ADDR_PRESENT_POSITION, 4, self.config.ids)

    def _torque_off(self) -> None:
        self._bus.sync_write(ADDR_TORQUE_ENABLE, 1, {servo_id: 0 for servo_id in self.config.ids})

    def _release(self) -> None:
        """Torque off (one broadcast, then confirmed per answering servo) and close."""
        try:
            if self._bus.is_open:
                self._torque_off()
                for servo_id, health in self._servos.items():
                    if health == "ok":
                        with contextlib.suppress(ServoNoReplyError, ServoRefusedError):
                            self._bus.write(servo_id, ADDR_TORQUE_ENABLE, 1, 0)
        except PortLostError as error:
            log.warning("arm: port lost during torque off: %s", error)
        finally:
            self._bus.close()

    # Stream side: runs on the scheduler.

    def _report(self, message: str) -> None:
        log.warning("%s", message)
        self._last_error = message
        self._errors.on_next(message)

    def _on_unknown(self, name: str) -> None:
        log.info("arm: unknown gesture %r (known: %s)", name, ", ".join(sorted(GESTURES)))

    def _on_command(self, pose: dict[int, float]) -> None:
        with self._lock:
            if self._state == "disposed":
                return
            self._commanded = pose
            self._goal_dirty = True
            self._send_goal()

    def _on_sink_error(self, error: Exception) -> None:
        with self._lock:
            if self._state == "disposed":
                return
            self._report(f"arm: gesture stream failed ({error}); torque off")
            if self._state == "connected":
                self._inflight.setdefault("torque_off", self._worker.submit(self._torque_off))

    def _send_goal(self) -> None:
        if self._state != "connected" or not self._goal_dirty or "write" in self._inflight:
            return
        goal = {servo_id: rad_to_ticks(angle) for servo_id, angle in self._commanded.items()}
        self._goal_dirty = False
        self._inflight["write"] = self._worker.submit(lambda: self._write_goal(goal))

    def _schedule_tick(self, t0: float, k: int) -> None:
        """Tick ``k`` at ``t0 + k / control_hz``: absolute times, so no drift accumulates."""
        assert self._scheduler is not None

        def action(_: abc.SchedulerBase, __: Any = None) -> None:
            self._tick()
            if self._state != "disposed":
                self._schedule_tick(t0, k + 1)

        due = t0 + k / self.config.control_hz
        self._tick_subscription.disposable = self._scheduler.schedule_absolute(due, action)

    def _tick(self) -> None:
        with self._lock:
            if self._state == "disposed":
                return
            for kind, future in list(self._inflight.items()):
                if future.done():
                    del self._inflight[kind]
                    self._collect(kind, future)
            if self._state != "connected":
                return
            self._send_goal()
            self._ticks_since_read += 1
            if (
                self._ticks_since_read >= self.config.control_hz / self.config.read_hz
                and "read" not in self._inflight
            ):
                self._ticks_since_read = 0
                self._inflight["read"] = self._worker.submit(self._read_present)

    def _collect(self, kind: str, future: Future[Any]) -> None:
        error = future.exception()
        if kind == "connect":
            self._on_connected(future)
        elif isinstance(error, PortLostError):
            self._on_port_lost(error)
        elif error is not None:
            self._report(f"arm: {kind} failed: {error}")
        elif kind == "read":
            self._on_read(future.result())

    def _on_connected(self, future: Future[Any]) -> None:
        error = future.exception()
        if error is not None:
            self._worker.submit(self._bus.close)
            delay = min(self.config.backoff_initial * 2**self._attempts, self.config.backoff_max)
            self._report(
                f"arm: reconnect attempt {self._attempts} to {self.config.port} failed "
                f"({error}); next attempt in {delay:g} s"
            )
            self._schedule_reconnect(delay)
            return
        connected: _Connected = future.result()
        if self._state == "reconnecting":
            self._reconnects += 1
            log.info("arm: reconnected to %s after %d attempt(s)", self.config.port, self._attempts)
        self._state = "connected"
        self._attempts = 0
        self._goal_dirty = True
        for servo_id in self.config.ids:
            fault = connected.faults.get(servo_id)
            if fault is not None:
                self._servos[servo_id] = "no response"
                self._report(f"arm: setup of {fault}")
            else:
                self._servos[servo_id] = "ok"
        if connected.positions:
            self._present.update(connected.positions)
            self._positions.on_next(dict(connected.positions))

    def _on_port_lost(self, error: PortLostError) -> None:
        if self._state != "connected":
            return
        self._state = "reconnecting"
        self._report(f"arm: serial port lost ({error}); reconnecting")
        self._inflight.pop("read", None)
        self._inflight.pop("write", None)
        self._goal_dirty = True
        self._worker.submit(self._bus.close)
        self._schedule_reconnect(self.config.backoff_initial)

    def _schedule_reconnect(self, delay: float) -> None:
        assert self._scheduler is not None

        def attempt(_: abc.SchedulerBase, __: Any = None) -> None:
            with self._lock:
                if self._state != "reconnecting":
                    return
                self._attempts += 1
                self._inflight["connect"] = self._worker.submit(self._connect)

        self._reconnect_timer.disposable = self._scheduler.schedule_relative(delay, attempt)

    def _on_read(self, replies: dict[int, tuple[int, int]]) -> None:
        for servo_id in self.config.ids:
            reply = replies.get(servo_id)
            health = self._servos[servo_id]
            if reply is None:
                if health != "no response":
                    self._servos[servo_id] = "no response"
                    self._report(f"arm: servo {servo_id} stopped answering (no status packet)")
            elif reply[1] & 0x80:
                if health != "hardware error":
                    self._servos[servo_id] = "hardware error"
                    self._report(f"arm: servo {servo_id} reports a hardware error (alert bit)")
            elif health != "ok":
                log.info("arm: servo %d answers again", servo_id)
                self._servos[servo_id] = "ok"
                if health == "no response":
                    # it missed its setup, or lost power (and so its torque): set it up again
                    self._goal_dirty = True
                    kind = f"setup of servo {servo_id}"
                    if kind not in self._inflight:
                        self._inflight[kind] = self._worker.submit(partial(self._set_up, servo_id))
        positions = {servo_id: ticks_to_rad(value) for servo_id, (value, _) in replies.items()}
        if positions:
            self._present.update(positions)
            self._positions.on_next(positions)


def _validate(
    port: str,
    ids: Sequence[int],
    baudrate: int,
    joint_limits: Mapping[int, tuple[float, float]] | None,
    max_velocity: float,
    control_hz: float,
    read_hz: float,
    backoff: tuple[float, float],
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Check every setting; the (lower, upper) limits per joint. Raises UsageError."""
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


def make_arm_driver(
    port: str,
    *,
    ids: Sequence[int] = DEFAULT_IDS,
    baudrate: int = 1_000_000,
    joint_limits: Mapping[int, tuple[float, float]] | None = None,
    max_velocity: float = 1.0,
    control_hz: float = 50,
    read_hz: float = 10,
    scheduler: abc.SchedulerBase | None = None,
    port_factory: Callable[[str, int], ServoBus] | None = None,
    backoff: tuple[float, float] = (0.5, 8.0),
    latency_ms: float = DEFAULT_LATENCY_MS,
) -> Callable[[Observable[str]], ArmSource]:
    """A driver for the neck arm: gesture names in, an :class:`ArmSource` out.

    Validates the configuration now and raises :class:`UsageError` for bad
    values; the port is opened only when the returned driver is called.

    Args:
        port: serial device of the U2D2 adapter (e.g. ``/dev/ttyUSB0``).
        ids: servo IDs of base yaw, shoulder, elbow, wrist pitch and gripper.
        baudrate: bus speed.
        joint_limits: ``{servo_id: (lower, upper)}`` radians; defaults to
            +-0.6 rad for every joint, far inside the mechanical range.
        max_velocity: largest commanded joint speed, rad/s.
        control_hz: goal-position command rate.
        read_hz: present-position read rate.
        scheduler: where the trajectory, the control tick and reconnect
            backoff run; defaults to a private :class:`EventLoopScheduler`.
        port_factory: ``(port, baudrate) -> ServoBus``; defaults to
            :class:`DynamixelBus`.
        backoff: (first, largest) reconnect delay in seconds, doubling per attempt.
        latency_ms: the adapter's USB latency assumed by the default bus: a servo's
            status timeout is twice this plus 2 ms and the packet's transfer time
            (16 ms, the U2D2's default latency timer, gives 34 ms). Raise it for a
            slow link or an emulator on a busy machine; a mute servo costs one
            timeout per request.
    """
    lower, upper = _validate(
        port, ids, baudrate, joint_limits, max_velocity, control_hz, read_hz, backoff
    )
    if isinstance(latency_ms, bool) or not (
        isinstance(latency_ms, int | float) and math.isfinite(latency_ms) and 0 < latency_ms <= 1000
    ):
        raise UsageError(f"arm: latency_ms {latency_ms!r} must be in (0, 1000]")
    latency = float(latency_ms)
    config = ArmConfig(
        port=port,
        ids=tuple(ids),
        baudrate=baudrate,
        lower=lower,
        upper=upper,
        max_velocity=float(max_velocity),
        control_hz=float(control_hz),
        read_hz=float(read_hz),
        scheduler=scheduler,
        port_factory=port_factory
        or (lambda name, baud: DynamixelBus(name, baud, latency_ms=latency)),
        backoff_initial=float(backoff[0]),
        backoff_max=float(backoff[1]),
    )

    def arm_driver(gestures: Observable[str]) -> ArmSource:
        driver = ArmDriver(config, gestures)
        driver.setup()
        return driver

    return arm_driver


__all__ = [
    "ArmDriver",
    "ArmPortError",
    "ArmSource",
    "DynamixelBus",
    "ExclusivePortHandler",
    "ServoBus",
    "make_arm_driver",
]
