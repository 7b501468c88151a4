"""Camera driver: face yaw, head tilt and face presence from an OpenCV capture, per tick.

``make_camera_driver(spec)`` returns a driver (sink in, source out; the sink is unused). Every
``1/fps`` seconds of the injected scheduler the driver takes the pose of the last frame read
and asks for the next one. Reading blocks (a device waits for its next frame, a URL for the
network), so it happens at the edge, on one worker thread that owns the
``cv2.VideoCapture``-like object and also runs the pure estimator of
:mod:`sortsketch.drivers.face_pose` on the frame it read. The logic on the scheduler never
blocks and never reads a clock: a tick whose read has not come back counts as a failed read.

Calling the driver opens the capture, on the worker, and waits for it: a spec that cannot be
opened (a missing file, an index with no camera, a refused URL) raises :class:`CameraOpenError`
at start, naming the spec and the reason, rather than giving a run of NaN and a "camera lost"
warning. :meth:`LiveCameraSource.dispose` stops and joins the worker, which releases the
capture: a thread still inside OpenCV when the interpreter exits aborts the process
("terminate called without an active exception"), so the worker must end before the program
does.

Once running, a camera that disappears gives failed reads: each yields NaN angles and
``facePresent=False`` (the app goes on), ``failure_limit`` failed reads in a row put a warning
on the ``warnings`` stream and in the log, and from then on every ``failure_limit``-th failed
read asks the worker to reopen the capture (a device plugged back in, a stream URL that comes
back; while there is no capture, every read tries to open it); the first good frame after
that logs and emits a "camera is back" warning. A video file that has ended is not
reopened (it would start again).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import cv2
import numpy as np
import reactivex
from reactivex import Observable
from reactivex import operators as ops
from reactivex.abc import DisposableBase, SchedulerBase
from reactivex.scheduler import TimeoutScheduler
from reactivex.subject import Subject

from sortsketch.drivers.face_pose import NO_FACE, FacePose, FacePoseEstimator
from sortsketch.errors import SortsketchError, UsageError

if TYPE_CHECKING:
    from sortsketch.runtime.run import Driver

log = logging.getLogger(__name__)

STREAM_NAMES = ("faceYawAngle", "headTiltAngle", "facePresent")
#: Seconds the driver waits for the first open (a URL may take a while to answer).
OPEN_TIMEOUT_S = 30.0
#: Seconds ``dispose`` waits for a read in progress to return before giving up on the worker.
STOP_TIMEOUT_S = 10.0


class CameraOpenError(SortsketchError):
    """The camera spec cannot be opened at start: ``spec`` and ``reason`` say which and why."""

    def __init__(self, spec: int | str, reason: str) -> None:
        """``camera SPEC: REASON``."""
        self.spec = spec
        self.reason = reason
        super().__init__(f"camera {spec}: {reason}")


class Capture(Protocol):
    """What the driver needs of a ``cv2.VideoCapture``: blocking ``read`` and ``release``."""

    def read(self) -> tuple[bool, Any]:
        """The next frame as ``(ok, frame)``; ``ok`` is False when no frame could be read."""
        ...

    def release(self) -> None:
        """Close the device, file or stream."""
        ...


CaptureFactory = Callable[[int | str], Capture]


class CameraSource(Protocol):
    """The source of a camera driver, live or replayed."""

    warnings: Observable[str]

    def streams(self) -> dict[str, Observable[Any]]:
        """``faceYawAngle`` and ``headTiltAngle`` (float degrees, NaN without a face) and
        ``facePresent`` (bool), one value each per processed tick."""
        ...

    def frames_processed(self) -> int:
        """How many ticks have produced a pose so far (failed reads included)."""
        ...

    def dispose(self) -> None:
        """Stop the ticks and release the capture."""
        ...


@dataclass(frozen=True)
class CameraStep:
    """What one read means for the app: the pose to emit, a warning, whether to reopen."""

    pose: FacePose
    warning: str | None = None
    reopen: bool = False


class CameraHealth:
    """Counts failed reads in a row and decides warnings and reopen requests.

    Pure bookkeeping, one call per read in tick order; used by :func:`track_camera`.
    """

    def __init__(self, failure_limit: int) -> None:
        """Count from zero; ``failure_limit`` failed reads in a row lose the camera."""
        self.failure_limit = failure_limit
        self.failures = 0
        self.lost = False

    def step(self, read: FacePose | None) -> CameraStep:
        """The step for one read: a pose, or None for a failed or still pending read."""
        if read is not None:
            back = self.lost
            self.failures = 0
            self.lost = False
            return CameraStep(read, "camera is back" if back else None)
        self.failures += 1
        if self.failures % self.failure_limit != 0:
            return CameraStep(NO_FACE)
        warning = None
        if not self.lost:
            warning = f"camera lost: {self.failures} failed reads in a row; face inputs are NaN"
        self.lost = True
        return CameraStep(NO_FACE, warning, reopen=True)


def track_camera(reads: Observable[FacePose | None], failure_limit: int) -> Observable[CameraStep]:
    """The steps for a stream of reads (pose, or None for a failed read), in order."""

    def make() -> Observable[CameraStep]:
        health = CameraHealth(failure_limit)
        return reads.pipe(ops.map(health.step))

    return reactivex.defer(lambda _scheduler: make())


def pose_streams(poses: Observable[FacePose]) -> dict[str, Observable[Any]]:
    """The named input streams of a pose stream (see :class:`CameraSource`)."""

    def yaw(pose: FacePose) -> float:
        return pose.yaw

    def roll(pose: FacePose) -> float:
        return pose.roll

    def present(pose: FacePose) -> bool:
        return pose.present

    return {
        "faceYawAngle": poses.pipe(ops.map(yaw)),
        "headTiltAngle": poses.pipe(ops.map(roll)),
        "facePresent": poses.pipe(ops.map(present)),
    }


def _pose_of(step: CameraStep) -> FacePose:
    return step.pose


def _warning_of(step: CameraStep) -> str:
    return step.warning or ""


def _unopened_reason(spec: int | str) -> str:
    """Why OpenCV could not open ``spec``, as far as we can tell without OpenCV's log."""
    if isinstance(spec, int):
        return f"no camera at device index {spec}"
    if "://" not in spec and not os.path.exists(spec):
        return "no such file or device"
    return "OpenCV cannot open it (not a video it can decode, or the stream did not answer)"


def open_video_capture(spec: int | str) -> Capture:
    """A ``cv2.VideoCapture`` for a device index, file or URL, with a one-frame buffer.

    The small buffer (honoured by V4L2 devices, ignored elsewhere) keeps a 10 Hz reader from
    getting frames that waited in the driver's queue. OpenCV's own warnings about the open
    (one per backend it tried) are silenced: a failure is reported once, by us.

    Raises:
        CameraOpenError: OpenCV cannot open ``spec``.
    """
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        capture = cv2.VideoCapture(spec)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not capture.isOpened():
        capture.release()
        raise CameraOpenError(spec, _unopened_reason(spec))
    capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return capture


_STOP = object()


class _Worker:
    """The edge: a thread that opens the capture, reads one frame per request, estimates it.

    The thread opens the capture first and reports the outcome in :attr:`opened` (None, or
    the exception); it then serves requests until told to stop. Requests and results go
    through queues; the thread blocks only in the capture and on its request queue. Results
    are ``FacePose`` or ``None`` for a failed read or reopen.
    """

    def __init__(
        self, spec: int | str, open_capture: CaptureFactory, estimator: FacePoseEstimator
    ) -> None:
        self.spec = spec
        self.open_capture = open_capture
        self.estimator = estimator
        self.requests: queue.SimpleQueue[object] = queue.SimpleQueue()
        self.results: queue.SimpleQueue[FacePose | None] = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._run, name=f"camera {spec!r}", daemon=True)
        self._lock = threading.Lock()
        self._pending = 0
        self.settled = threading.Event()
        self.settled.set()
        self.opened: Future[None] = Future()

    def start(self) -> None:
        self.thread.start()

    def request(self, reopen: bool) -> None:
        with self._lock:
            self._pending += 1
            self.settled.clear()
        self.requests.put(reopen)

    def _answer(self, result: FacePose | None) -> None:
        self.results.put(result)
        with self._lock:
            self._pending -= 1
            if self._pending == 0:
                self.settled.set()

    def stop(self, timeout: float) -> bool:
        """Ask the thread to release the capture and end; wait up to ``timeout`` seconds.

        Returns whether the thread has ended (or never started).
        """
        self.requests.put(_STOP)
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(timeout)
        return not self.thread.is_alive()

    def _run(self) -> None:
        capture: Capture | None = None
        try:
            try:
                capture = self.open_capture(self.spec)
            except BaseException as error:  # noqa: BLE001 (delivered to setup, which raises)
                self.opened.set_exception(error)
                return
            self.opened.set_result(None)
            while (request := self.requests.get()) is not _STOP:
                if request is True and capture is not None:
                    capture.release()
                    capture = None
                if capture is None:
                    capture = self._open()
                self._answer(self._read(capture))
        finally:
            if capture is not None:
                capture.release()

    def _open(self) -> Capture | None:
        """Reopen after a loss: a device still missing or a refused URL is a failed read."""
        try:
            return self.open_capture(self.spec)
        except Exception as error:  # noqa: BLE001 (a failed reopen is a failed read, not a crash)
            log.info("reopening camera %r failed: %s", self.spec, error)
            return None

    def _read(self, capture: Capture | None) -> FacePose | None:
        if capture is None:
            return None
        try:
            ok, frame = capture.read()
        except Exception:
            log.exception("reading camera %r failed", self.spec)
            return None
        if not ok or not isinstance(frame, np.ndarray) or frame.size == 0:
            return None
        return self.estimator.estimate(frame)


class LiveCameraSource:
    """The source of :func:`make_camera_driver`: ticks on the scheduler, reads on a worker."""

    def __init__(
        self,
        worker: _Worker,
        period: float,
        scheduler: SchedulerBase,
        failure_limit: int,
        reopen_allowed: bool,
    ) -> None:
        """Store the worker and settings; :meth:`setup` opens the camera, no I/O here."""
        self._worker = worker
        self._period = period
        self._scheduler = scheduler
        self._failure_limit = failure_limit
        self._reopen_allowed = reopen_allowed
        self._steps: Subject[CameraStep] = Subject()
        self._poses: Observable[FacePose] = self._steps.pipe(ops.map(_pose_of), ops.share())
        self.warnings: Observable[str] = self._steps.pipe(
            ops.map(_warning_of), ops.filter(lambda warning: warning != "")
        )
        self._processed = 0
        self._outstanding = False
        self._subscription: DisposableBase | None = None

    def setup(self, open_timeout: float = OPEN_TIMEOUT_S) -> None:
        """Open the capture on the worker, then start the ticks; the first read is asked for
        at once.

        Raises:
            CameraOpenError: the capture cannot be opened, or did not open within
                ``open_timeout`` seconds; the worker has been stopped.
        """
        self._worker.start()
        try:
            self._worker.opened.result(open_timeout)
        except BaseException as error:
            self._worker.stop(STOP_TIMEOUT_S)
            if isinstance(error, CameraOpenError):
                raise
            if isinstance(error, FutureTimeout):
                raise CameraOpenError(
                    self._worker.spec, f"did not open within {open_timeout:g} s"
                ) from None
            if isinstance(error, Exception):
                raise CameraOpenError(self._worker.spec, f"cannot open it ({error})") from None
            raise
        self._worker.request(False)
        self._outstanding = True
        reads = reactivex.interval(self._period, scheduler=self._scheduler).pipe(
            ops.map(lambda _: self._poll())
        )
        self._subscription = track_camera(reads, self._failure_limit).subscribe(
            self._on_step, scheduler=self._scheduler
        )

    def _poll(self) -> FacePose | None:
        """The result of the outstanding read if it has come back, else None (a miss)."""
        try:
            result = self._worker.results.get_nowait()
        except queue.Empty:
            return None
        self._outstanding = False
        return result

    def _on_step(self, step: CameraStep) -> None:
        if step.warning is not None:
            log.warning("camera %r: %s", self._worker.spec, step.warning)
        if not self._outstanding:
            self._worker.request(step.reopen and self._reopen_allowed)
            self._outstanding = True
        self._processed += 1
        self._steps.on_next(step)

    def streams(self) -> dict[str, Observable[Any]]:
        """See :class:`CameraSource`."""
        return pose_streams(self._poses)

    def frames_processed(self) -> int:
        """See :class:`CameraSource`."""
        return self._processed

    def read_settled(self, timeout: float) -> bool:
        """Wait until the worker has answered every read asked of it (False on timeout).

        For tests on virtual time: advance the scheduler one tick, let the real worker thread
        finish its read, advance again; the ticks' logic itself never waits.
        """
        return self._worker.settled.wait(timeout)

    def dispose(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop the ticks, complete the streams, release the capture and end the worker
        (waits up to ``timeout`` seconds for a blocked read to return; logs if it did not)."""
        if self._subscription is not None:
            self._subscription.dispose()
            self._subscription = None
        if not self._worker.stop(timeout):
            log.warning("camera %r: a read did not return within %g s", self._worker.spec, timeout)
        self._steps.on_completed()


def make_camera_driver(
    spec: int | str,
    *,
    scheduler: SchedulerBase | None = None,
    capture_factory: CaptureFactory | None = None,
    fps: float = 10.0,
    failure_limit: int = 5,
    estimator: FacePoseEstimator | None = None,
) -> Driver[object, LiveCameraSource]:
    """A camera driver reading ``spec`` (device index, video file or URL) at ``fps``.

    Args:
        spec: passed to ``capture_factory`` (``cv2.VideoCapture`` by default).
        scheduler: where ticks run and values are emitted; RxPY's timeout scheduler if None.
        capture_factory: opens a :class:`Capture` for ``spec``, raising if it cannot (tests
            pass doubles); :func:`open_video_capture` by default.
        fps: ticks per second.
        failure_limit: failed reads in a row before a warning and a reopen.
        estimator: the frame → pose estimator; a default :class:`FacePoseEstimator` if None.

    Raises:
        UsageError: for a spec that is not an int or a non-empty str, a bool, a negative
            device index, ``fps <= 0`` or ``failure_limit < 1``.

    The returned driver opens the capture when called and raises :class:`CameraOpenError` if
    it cannot (see :meth:`LiveCameraSource.setup`).
    """
    if isinstance(spec, bool) or not isinstance(spec, int | str):
        raise UsageError(f"camera spec must be a device index or a path/URL, got {spec!r}")
    if isinstance(spec, int) and spec < 0:
        raise UsageError(f"camera device index must be >= 0, got {spec}")
    if isinstance(spec, str) and not spec.strip():
        raise UsageError("camera spec must not be an empty string")
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps):
        raise UsageError(f"camera fps must be a finite number, got {fps!r}")
    if fps <= 0:
        raise UsageError(f"camera fps must be > 0, got {fps}")
    if isinstance(failure_limit, bool) or not isinstance(failure_limit, int) or failure_limit < 1:
        raise UsageError(f"camera failure_limit must be an int >= 1, got {failure_limit!r}")
    open_capture = capture_factory or open_video_capture

    def camera_driver(sink: Observable[Any]) -> LiveCameraSource:
        reopen_allowed = not (isinstance(spec, str) and os.path.isfile(spec))
        worker = _Worker(spec, open_capture, estimator or FacePoseEstimator())
        source = LiveCameraSource(
            worker,
            1.0 / fps,
            scheduler or TimeoutScheduler.singleton(),
            failure_limit,
            reopen_allowed,
        )
        source.setup()
        return source

    return camera_driver
