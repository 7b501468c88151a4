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
* :class:`~sortsketch.drivers.arm_worker.BusWorker` is the one thread that talks
  to the hardware: the SDK blocks and busy-waits, and its PortHandler is not
  thread-safe.
* :class:`~sortsketch.drivers.arm_bus.ServoBus` (:mod:`sortsketch.drivers.arm_bus`) is
  the small hardware interface the worker calls; ``DynamixelBus`` implements it with
  the real ``dynamixel_sdk`` and a PortHandler that opens the port exclusively, so
  a second driver on the same port fails with ``ArmPortError``.
* :mod:`sortsketch.drivers.arm_jobs` holds the servo procedures the worker runs
  (connect and set up, goals, reads, torque off, release).
* :mod:`sortsketch.drivers.arm_config` validates the settings eagerly.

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
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from functools import partial
from typing import TYPE_CHECKING, Any, Protocol

from reactivex import Observable, abc
from reactivex.disposable import SerialDisposable
from reactivex.scheduler import EventLoopScheduler
from reactivex.subject import Subject

from sortsketch.drivers.arm_bus import (
    ADDR_GOAL_POSITION,
    ADDR_PRESENT_POSITION,
    ADDR_PROFILE_ACCELERATION,
    ADDR_PROFILE_VELOCITY,
    ADDR_TORQUE_ENABLE,
    CENTER_TICKS,
    DEFAULT_LATENCY_MS,
    MAX_SERVO_VELOCITY,
    MECHANICAL_RANGE,
    RAD_PER_TICK,
    ArmPortError,
    DynamixelBus,
    ExclusivePortHandler,
    PortLostError,
    ServoBus,
    ServoNoReplyError,
    ServoRefusedError,
    rad_to_ticks,
    ticks_to_rad,
    velocity_units,
)
from sortsketch.drivers.arm_config import (
    DEFAULT_IDS,
    DEFAULT_LIMIT,
    SUPPORTED_BAUDRATES,
    ArmConfig,
    validate,
    validate_latency,
)
from sortsketch.drivers.arm_jobs import ArmJobs, Connected
from sortsketch.drivers.arm_trajectory import GESTURES, TrajectoryPlanner, gesture_commands
from sortsketch.drivers.arm_worker import BusWorker

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver

log = logging.getLogger(__name__)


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
        """Store the configuration and the gesture stream; nothing runs until :meth:`setup`."""
        self.config = config
        self._gestures = gestures
        self._planner = TrajectoryPlanner(
            config.lower, config.upper, config.max_velocity, config.control_hz
        )
        self._positions: Subject[dict[int, float]] = Subject()
        self._errors: Subject[str] = Subject()
        self._lock = threading.RLock()
        self._worker = BusWorker(f"arm-bus {config.port}")
        self._jobs = ArmJobs(config.port_factory(config.port, config.baudrate), config.ids,
                             config.max_velocity)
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
        connecting = self._worker.submit(self._jobs.connect)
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
                answering = [i for i, health in self._servos.items() if health == "ok"]
                self._worker.submit(partial(self._jobs.release, answering)).result(timeout=5.0)
            except Exception as error:  # noqa: BLE001 (dispose must not raise)
                log.error("arm: torque off failed: %s", error)
            self._worker.stop(timeout=1.0)
        self._errors.on_completed()
        self._positions.on_completed()
        if self._own_scheduler is not None:
            self._own_scheduler.dispose()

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
                self._inflight.setdefault("torque_off", self._worker.submit(self._jobs.torque_off))

    def _send_goal(self) -> None:
        if self._state != "connected" or not self._goal_dirty or "write" in self._inflight:
            return
        goal = {servo_id: rad_to_ticks(angle) for servo_id, angle in self._commanded.items()}
        self._goal_dirty = False
        self._inflight["write"] = self._worker.submit(partial(self._jobs.write_goal, goal))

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
                self._inflight["read"] = self._worker.submit(self._jobs.read_present)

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
            self._worker.submit(self._jobs.close)
            delay = min(self.config.backoff_initial * 2**self._attempts, self.config.backoff_max)
            self._report(
                f"arm: reconnect attempt {self._attempts} to {self.config.port} failed "
                f"({error}); next attempt in {delay:g} s"
            )
            self._schedule_reconnect(delay)
            return
        connected: Connected = future.result()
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
        self._worker.submit(self._jobs.close)
        self._schedule_reconnect(self.config.backoff_initial)

    def _schedule_reconnect(self, delay: float) -> None:
        assert self._scheduler is not None

        def attempt(_: abc.SchedulerBase, __: Any = None) -> None:
            with self._lock:
                if self._state != "reconnecting":
                    return
                self._attempts += 1
                self._inflight["connect"] = self._worker.submit(self._jobs.connect)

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
                        self._inflight[kind] = self._worker.submit(partial(self._jobs.set_up, servo_id))
        positions = {servo_id: ticks_to_rad(value) for servo_id, (value, _) in replies.items()}
        if positions:
            self._present.update(positions)
            self._positions.on_next(positions)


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
) -> Driver[str, ArmSource]:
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
    lower, upper = validate(
        port, ids, baudrate, joint_limits, max_velocity, control_hz, read_hz, backoff
    )
    latency = validate_latency(latency_ms)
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
    "ADDR_GOAL_POSITION",
    "ADDR_PRESENT_POSITION",
    "ADDR_PROFILE_ACCELERATION",
    "ADDR_PROFILE_VELOCITY",
    "ADDR_TORQUE_ENABLE",
    "CENTER_TICKS",
    "DEFAULT_IDS",
    "DEFAULT_LATENCY_MS",
    "DEFAULT_LIMIT",
    "MAX_SERVO_VELOCITY",
    "MECHANICAL_RANGE",
    "RAD_PER_TICK",
    "SUPPORTED_BAUDRATES",
    "ArmConfig",
    "ArmDriver",
    "ArmPortError",
    "ArmSource",
    "DynamixelBus",
    "ExclusivePortHandler",
    "PortLostError",
    "ServoBus",
    "ServoNoReplyError",
    "ServoRefusedError",
    "make_arm_driver",
    "rad_to_ticks",
    "ticks_to_rad",
    "velocity_units",
]
