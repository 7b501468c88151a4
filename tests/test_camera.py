"""The camera driver: validation, failed-read bookkeeping on virtual time, a real video file,
a capture that disappears and comes back, and disposal.

Driver tests run the real worker thread and tick on a ``TestScheduler``: each tick is one
``advance_by(period)``, then ``read_settled`` lets the worker finish the read it was asked for,
so the order of events is the same on every run.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import reactivex
from face_testset import base_faces, render_pose
from reactivex.testing import ReactiveTest, TestScheduler

from sortsketch.drivers.camera import (
    CameraHealth,
    CameraOpenError,
    CameraSource,
    CameraStep,
    LiveCameraSource,
    _Worker,
    make_camera_driver,
    track_camera,
)
from sortsketch.drivers.face_pose import NO_FACE, FacePose, FacePoseEstimator
from sortsketch.errors import UsageError

on_next = ReactiveTest.on_next
PERIOD = 0.1  # seconds per tick at the default 10 fps


# --- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "kwargs", "message"),
    [
        (None, {}, "camera spec must be a device index or a path/URL, got None"),
        (1.5, {}, "camera spec must be a device index or a path/URL, got 1.5"),
        (True, {}, "camera spec must be a device index or a path/URL, got True"),
        (-1, {}, "camera device index must be >= 0, got -1"),
        ("  ", {}, "camera spec must not be an empty string"),
        (0, {"fps": 0}, "camera fps must be > 0, got 0"),
        (0, {"fps": -2.5}, "camera fps must be > 0, got -2.5"),
        (0, {"fps": math.nan}, "camera fps must be a finite number, got nan"),
        (0, {"failure_limit": 0}, "camera failure_limit must be an int >= 1, got 0"),
    ],
)
def test_bad_configuration_raises_before_the_driver_exists(
    spec: Any, kwargs: dict[str, Any], message: str
) -> None:
    with pytest.raises(UsageError) as raised:
        make_camera_driver(spec, **kwargs)
    assert str(raised.value) == message


def test_making_a_driver_opens_nothing() -> None:
    opened: list[int | str] = []

    def factory(spec: int | str) -> Any:
        opened.append(spec)
        raise AssertionError("must not open")

    make_camera_driver(3, capture_factory=factory)
    assert opened == []


# --- failed reads on virtual time ------------------------------------------------------------


POSE = FacePose(5.0, -2.0, True)


def test_failed_reads_give_nan_then_a_warning_and_a_reopen_and_recovery_is_reported() -> None:
    # tick (s)  read   failures  pose     warning        reopen
    #   1       pose   0         POSE     -              no
    #   2       fail   1         NO_FACE  -              no
    #   3       fail   2         NO_FACE  camera lost    yes
    #   4       fail   3         NO_FACE  -              no
    #   5       fail   4         NO_FACE  -              yes (again, no second warning)
    #   6       pose   0         POSE     camera is back no
    scheduler = TestScheduler()
    reads = scheduler.create_hot_observable(
        on_next(1_000_000 + 0, POSE),
        on_next(2_000_000 + 0, None),
        on_next(3_000_000 + 0, None),
        on_next(4_000_000 + 0, None),
        on_next(5_000_000 + 0, None),
        on_next(6_000_000 + 0, POSE),
    )
    results = scheduler.start(lambda: track_camera(reads, failure_limit=2), disposed=10_000_000)
    lost = "camera lost: 2 failed reads in a row; face inputs are NaN"
    assert [m.value.value for m in results.messages] == [  # type: ignore[union-attr]
        CameraStep(POSE),
        CameraStep(NO_FACE),
        CameraStep(NO_FACE, lost, reopen=True),
        CameraStep(NO_FACE),
        CameraStep(NO_FACE, None, reopen=True),
        CameraStep(POSE, "camera is back"),
    ]


def test_each_subscription_counts_failures_from_zero() -> None:
    reads = reactivex.of(None, None)
    first: list[CameraStep] = []
    second: list[CameraStep] = []
    stream = track_camera(reads, failure_limit=2)
    stream.subscribe(first.append)
    stream.subscribe(second.append)
    assert first == second
    assert first[-1].reopen


def test_health_with_limit_one_warns_on_the_first_failed_read() -> None:
    health = CameraHealth(1)
    step = health.step(None)
    assert step.reopen and step.warning is not None and step.pose == NO_FACE


# --- doubles ---------------------------------------------------------------------------------


class ScriptedCapture:
    """A capture double that plays a script of frames (None = a failed read), then fails."""

    def __init__(self, script: list[np.ndarray | None]) -> None:
        self.script = list(script)
        self.released = False
        self.reads = 0

    def read(self) -> tuple[bool, Any]:
        self.reads += 1
        if not self.script:
            return False, None
        frame = self.script.pop(0)
        return (frame is not None), frame

    def release(self) -> None:
        self.released = True


class Recorder:
    """Collects a source's streams with the scheduler clock of each value."""

    def __init__(self, source: CameraSource, scheduler: TestScheduler) -> None:
        self.values: dict[str, list[tuple[float, Any]]] = {}
        self.warnings: list[str] = []
        for name, stream in source.streams().items():
            got: list[tuple[float, Any]] = []
            self.values[name] = got
            stream.subscribe(lambda v, got=got: got.append((scheduler.clock, v)))
        source.warnings.subscribe(self.warnings.append)

    def series(self, name: str) -> list[Any]:
        return [v for _, v in self.values[name]]


def run_ticks(source: LiveCameraSource, scheduler: TestScheduler, ticks: int) -> None:
    """Advance ``ticks`` periods, letting the worker answer before each tick."""
    for _ in range(ticks):
        assert source.read_settled(10.0)
        scheduler.advance_by(PERIOD)


# --- a real video file -----------------------------------------------------------------------


POSES = [(0.0, 0.0), (-30.0, 0.0), (30.0, 0.0), (0.0, 15.0), (0.0, -15.0)]


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    """An MJPG AVI of the astronaut at POSES, and the frames as OpenCV decodes them back."""
    path = tmp_path_factory.mktemp("camera") / "turns.avi"
    face = base_faces()[0]
    mjpg = cv2.VideoWriter_fourcc(*"MJPG")  # type: ignore[attr-defined]
    writer = cv2.VideoWriter(str(path), mjpg, 10.0, (640, 480))
    assert writer.isOpened()
    for yaw, roll in POSES:
        writer.write(render_pose(face, yaw, roll))
    writer.release()
    capture = cv2.VideoCapture(str(path))
    decoded = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        decoded.append(frame)
    capture.release()
    assert len(decoded) == len(POSES)
    return path, decoded


def test_a_video_file_gives_one_pose_per_frame_on_the_scheduler_then_nan_and_a_warning(
    video: tuple[Path, list[np.ndarray]],
) -> None:
    path, decoded = video
    opened: list[int | str] = []
    captures: list[Any] = []

    def factory(spec: int | str) -> Any:
        opened.append(spec)
        capture = cv2.VideoCapture(spec)
        captures.append(capture)
        return capture

    scheduler = TestScheduler()
    driver = make_camera_driver(
        str(path), scheduler=scheduler, capture_factory=factory, failure_limit=3
    )
    source = driver(reactivex.never())
    recorder = Recorder(source, scheduler)
    run_ticks(source, scheduler, len(POSES) + 4)
    source.dispose()

    estimator = FacePoseEstimator()
    expected = [estimator.estimate(frame) for frame in decoded]
    # tick 1..5: the five frames; 6..9: end of file (failed reads), warning at the third.
    yaws = recorder.series("faceYawAngle")
    tilts = recorder.series("headTiltAngle")
    present = recorder.series("facePresent")
    assert present == [True] * 5 + [False] * 4
    assert yaws[:5] == [p.yaw for p in expected]
    assert tilts[:5] == [p.roll for p in expected]
    assert all(math.isnan(v) for v in yaws[5:] + tilts[5:])
    assert [t for t, _ in recorder.values["facePresent"]] == pytest.approx(
        [PERIOD * k for k in range(1, 10)]
    )
    # Against the rendered truth (plus the photo's own tilt), loosely: this is one face.
    for (yaw, roll), pose in zip(POSES, expected, strict=True):
        assert abs(pose.yaw - yaw) < 15.0
        assert abs(pose.roll - (roll + base_faces()[0].roll)) < 4.0
    assert recorder.warnings == ["camera lost: 3 failed reads in a row; face inputs are NaN"]
    assert opened == [str(path)], "an ended file is not reopened"
    assert source.frames_processed() == 9


# --- a capture that disappears and comes back -------------------------------------------------


def test_a_camera_that_disappears_gives_nan_warns_reopens_and_resumes() -> None:
    frame = render_pose(base_faces()[0], 0.0, 0.0)
    first = ScriptedCapture([frame, frame, None, None, None, None])
    second = ScriptedCapture([frame, frame])
    captures = [first, second]
    opened: list[int | str] = []

    def factory(spec: int | str) -> ScriptedCapture:
        opened.append(spec)
        return captures[len(opened) - 1]

    scheduler = TestScheduler()
    source = make_camera_driver(
        "rtsp://camera.invalid/stream",
        scheduler=scheduler,
        capture_factory=factory,
        failure_limit=2,
    )(reactivex.never())
    recorder = Recorder(source, scheduler)
    # tick  capture  read    facePresent  event
    #  1    first    frame   True
    #  2    first    frame   True
    #  3    first    fail    False
    #  4    first    fail    False        warning "camera lost", reopen asked
    #  5    second   frame   True         warning "camera is back"
    #  6    second   frame   True
    run_ticks(source, scheduler, 6)
    source.dispose()
    assert recorder.series("facePresent") == [True, True, False, False, True, True]
    assert math.isnan(recorder.series("faceYawAngle")[2])
    assert recorder.warnings == [
        "camera lost: 2 failed reads in a row; face inputs are NaN",
        "camera is back",
    ]
    assert opened == ["rtsp://camera.invalid/stream"] * 2
    assert first.released and second.released


def test_a_capture_that_cannot_be_opened_at_start_raises_and_leaves_no_worker() -> None:
    def factory(spec: int | str) -> Any:
        raise OSError("no such device")

    driver = make_camera_driver(7, scheduler=TestScheduler(), capture_factory=factory)
    before = {t for t in threading.enumerate() if t.name.startswith("camera")}
    with pytest.raises(CameraOpenError) as raised:
        driver(reactivex.never())
    assert str(raised.value) == "camera 7: cannot open it (no such device)"
    assert {t for t in threading.enumerate() if t.name.startswith("camera")} == before


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("/no/such/video.mp4", "camera /no/such/video.mp4: no such file or device"),
        (63, "camera 63: no camera at device index 63"),
    ],
)
def test_the_default_capture_names_a_spec_opencv_cannot_open(
    spec: int | str, message: str, capfd: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(CameraOpenError) as raised:
        make_camera_driver(spec, scheduler=TestScheduler())(reactivex.never())
    assert str(raised.value) == message
    assert capfd.readouterr().err == "", "OpenCV's own warnings are not shown"


def test_a_file_that_is_not_a_video_is_refused_at_start(tmp_path: Path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a video\n")
    with pytest.raises(CameraOpenError, match="OpenCV cannot open it"):
        make_camera_driver(str(text), scheduler=TestScheduler())(reactivex.never())


def test_a_capture_that_does_not_open_in_time_is_refused_at_start() -> None:
    # the open answers after 1 s, long after the 0.2 s allowed; setup then waits for the
    # worker to end, so no thread is left inside the capture
    def factory(spec: int | str) -> Any:
        threading.Event().wait(1.0)
        raise OSError("gave up")

    worker = _Worker(0, factory, FacePoseEstimator())
    source = LiveCameraSource(worker, PERIOD, TestScheduler(), 5, True)
    with pytest.raises(CameraOpenError) as raised:
        source.setup(open_timeout=0.2)
    assert str(raised.value) == "camera 0: did not open within 0.2 s"
    assert not worker.thread.is_alive()


def test_a_reopen_that_fails_is_a_failed_read_not_a_crash() -> None:
    frame = render_pose(base_faces()[0], 0.0, 0.0)
    opened: list[int | str] = []

    def factory(spec: int | str) -> Any:
        opened.append(spec)
        if len(opened) == 1:
            return ScriptedCapture([frame])
        raise OSError("unplugged")

    scheduler = TestScheduler()
    source = make_camera_driver(7, scheduler=scheduler, capture_factory=factory, failure_limit=2)(
        reactivex.never()
    )
    recorder = Recorder(source, scheduler)
    # tick  read                      facePresent  event
    #  1    frame                     True
    #  2    fail (script empty)       False
    #  3    fail                      False        "camera lost", reopen asked
    #  4    reopen raised: fail       False        (no capture: the next read opens again)
    #  5    open raises: fail         False        reopen asked again (it raises)
    run_ticks(source, scheduler, 5)
    source.dispose()
    assert recorder.series("facePresent") == [True, False, False, False, False]
    assert recorder.warnings == ["camera lost: 2 failed reads in a row; face inputs are NaN"]
    assert opened == [7, 7, 7, 7]


def test_a_read_that_has_not_returned_by_the_tick_counts_as_failed() -> None:
    release_read = threading.Event()
    in_read = threading.Event()
    frame = render_pose(base_faces()[0], 0.0, 0.0)

    class BlockingCapture(ScriptedCapture):
        entered = 0

        def read(self) -> tuple[bool, Any]:
            self.entered += 1
            in_read.set()
            release_read.wait(10.0)
            return super().read()

    capture = BlockingCapture([frame])
    scheduler = TestScheduler()
    source = make_camera_driver(0, scheduler=scheduler, capture_factory=lambda _: capture)(
        reactivex.never()
    )
    recorder = Recorder(source, scheduler)
    assert in_read.wait(10.0)
    scheduler.advance_by(PERIOD)  # tick 1: the worker is blocked in read(), a miss
    scheduler.advance_by(PERIOD)  # tick 2: still blocked, and no second read is asked
    assert capture.entered == 1
    release_read.set()
    run_ticks(source, scheduler, 1)  # tick 3: the read has come back
    source.dispose()
    assert recorder.series("facePresent") == [False, False, True]


def test_dispose_stops_the_ticks_releases_the_capture_and_completes_the_streams() -> None:
    capture = ScriptedCapture([])
    scheduler = TestScheduler()
    source = make_camera_driver(0, scheduler=scheduler, capture_factory=lambda _: capture)(
        reactivex.never()
    )
    completed: list[str] = []
    for name, stream in source.streams().items():
        stream.subscribe(on_completed=lambda name=name: completed.append(name))
    run_ticks(source, scheduler, 2)
    source.dispose()
    processed = source.frames_processed()
    scheduler.advance_by(10 * PERIOD)
    assert source.frames_processed() == processed == 2
    assert capture.released
    assert sorted(completed) == ["facePresent", "faceYawAngle", "headTiltAngle"]
