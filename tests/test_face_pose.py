"""Accuracy of the Haar-cascade face pose estimator on rendered head poses with known angles.

The set (``face_testset.py``): 2 portraits x yaw -40..40 step 10 x roll -30..30 step 15 = 90
frames. Thresholds sit a little above what was measured (drivers/CAMERA.md), so that a broken
detector, a flipped sign or a lost eye pair fails them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from face_testset import PoseSample, base_faces, pose_samples, render_pose

from sortsketch.drivers.face_pose import NO_FACE, FacePose, FacePoseEstimator


@pytest.fixture(scope="module")
def estimator() -> FacePoseEstimator:
    est = FacePoseEstimator()
    est.setup()
    return est


@pytest.fixture(scope="module")
def results(estimator: FacePoseEstimator) -> list[tuple[PoseSample, FacePose]]:
    return [(sample, estimator.estimate(sample.image)) for sample in pose_samples()]


def errors(
    results: list[tuple[PoseSample, FacePose]],
) -> tuple[np.ndarray, np.ndarray]:
    """Absolute yaw and roll errors (degrees) over the detected frames, ``(n_detected,)``."""
    detected = [(s, p) for s, p in results if p.present]
    yaw = np.array([abs(p.yaw - s.yaw) for s, p in detected])
    roll = np.array([abs(p.roll - s.roll) for s, p in detected])
    return yaw, roll


def test_the_test_set_has_every_pose_of_the_grid_for_both_faces(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    assert len(results) == 90
    assert {s.face for s, _ in results} == {"astronaut", "grace_hopper"}


def test_a_face_is_found_in_at_least_95_percent_of_the_frames(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    present = sum(p.present for _, p in results)
    assert present / len(results) >= 0.95


def test_detected_faces_have_finite_angles(results: list[tuple[PoseSample, FacePose]]) -> None:
    for sample, pose in results:
        if pose.present:
            assert math.isfinite(pose.roll), sample
            assert math.isfinite(pose.yaw), sample


def test_roll_mean_absolute_error_is_under_4_degrees(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    _, roll = errors(results)
    assert roll.mean() < 4.0


def test_roll_is_within_8_degrees_on_all_but_6_frames(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    _, roll = errors(results)
    assert (roll > 8.0).sum() <= 6  # measured: 4 (Grace Hopper at roll ±30 / yaw ±40)


def test_yaw_mean_absolute_error_is_under_11_degrees(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    yaw, _ = errors(results)
    assert yaw.mean() < 11.0


def test_yaw_has_the_right_sign_for_turns_of_20_degrees_or_more(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    turned = [(s, p) for s, p in results if p.present and abs(s.yaw) >= 20]
    right = sum(np.sign(p.yaw) == np.sign(s.yaw) for s, p in turned)
    assert right / len(turned) >= 0.9


def test_a_15_degree_threshold_separates_looking_at_the_robot_from_looking_away(
    results: list[tuple[PoseSample, FacePose]],
) -> None:
    # How the sketches use the yaw: abs(faceYawAngle) < threshold means "looks at the robot".
    near = [p for s, p in results if abs(s.yaw) <= 10 and p.present]
    away = [p for s, p in results if abs(s.yaw) >= 30 and p.present]
    looking = sum(abs(p.yaw) < 15 for p in near) / len(near)
    not_looking = sum(abs(p.yaw) >= 15 for p in away) / len(away)
    assert looking >= 0.9  # measured 0.97
    assert not_looking >= 0.7  # measured 0.75


def test_an_upright_frontal_face_reads_near_zero_yaw_and_its_own_tilt(
    estimator: FacePoseEstimator,
) -> None:
    face = base_faces()[0]
    pose = estimator.estimate(render_pose(face, 0.0, 0.0))
    assert pose.present
    assert abs(pose.yaw) < 5.0
    assert pose.roll == pytest.approx(face.roll, abs=2.0)


def test_a_grey_frame_gives_the_same_roll_as_its_colour_frame(
    estimator: FacePoseEstimator,
) -> None:
    import cv2

    image = render_pose(base_faces()[0], 0.0, 15.0)
    colour = estimator.estimate(image)
    grey = estimator.estimate(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    assert grey.present
    assert grey.roll == pytest.approx(colour.roll, abs=1e-9)


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((480, 640, 3), np.uint8),
        np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8),
        np.zeros((0, 0, 3), np.uint8),
        np.zeros((4, 4), np.uint8),
    ],
    ids=["black", "noise", "empty", "tiny"],
)
def test_a_frame_without_a_face_gives_nan_angles_and_no_presence(
    estimator: FacePoseEstimator, frame: np.ndarray
) -> None:
    pose = estimator.estimate(frame)
    assert pose == NO_FACE or (not pose.present and math.isnan(pose.yaw))
    assert not pose.present
    assert math.isnan(pose.yaw)
    assert math.isnan(pose.roll)


def test_the_constructor_loads_nothing_and_estimate_sets_up_on_first_use() -> None:
    est = FacePoseEstimator()
    assert est._face is None
    assert not est.estimate(np.zeros((120, 160, 3), np.uint8)).present
    assert est._face is not None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"detect_width": 10}, "detect_width must be at least 64 pixels, got 10"),
        ({"min_face_fraction": 0.0}, r"min_face_fraction must be in \(0, 1\), got 0.0"),
    ],
)
def test_bad_estimator_settings_are_refused(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        FacePoseEstimator(**kwargs)  # type: ignore[arg-type]
