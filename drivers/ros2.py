"""ROS 2 driver: a sketch's inputs read from topics and its outputs published to topics.

The mapping file (:mod:`sortsketch.drivers.ros2_mapping`) says which topic
feeds which input of the sketch and which topic each output is published on;
:mod:`sortsketch.drivers.ros2_messages` reads values from messages and builds
them. This module holds the node (:class:`RosSource`) and the driver factory
(:func:`make_ros_driver`), and re-exports the names of the other two.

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
import logging
import os
import threading
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from reactivex import Observable, Subject
from reactivex.abc import DisposableBase, SchedulerBase
from reactivex.disposable import SerialDisposable

from sortsketch.drivers.ros2_mapping import (
    STATE_OUTPUT,
    Qos,
    RosMapping,
    RosMappingError,
    TopicMap,
    load_mapping,
    parse_mapping,
)
from sortsketch.drivers.ros2_messages import (
    INSTALL_HINT,
    RosUnavailableError,
    build_message,
    field_type,
    message_class,
    qos_profile,
    rclpy_available,
    read_field,
    require_rclpy,
)
from sortsketch.errors import SortsketchError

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
    "check_domain_id",
    "field_type",
    "load_mapping",
    "make_ros_driver",
    "message_class",
    "parse_mapping",
    "qos_profile",
    "rclpy_available",
    "read_field",
]

SPIN_TIMEOUT_S = 0.05
"""How long the spin thread waits for work before it checks whether to stop."""
JOIN_TIMEOUT_S = 5.0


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
    require_rclpy()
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
