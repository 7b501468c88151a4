"""Rendered head poses with known yaw and roll, built from face photos shipped by PyPI packages.

The base portraits are ``skimage.data.astronaut()`` (scikit-image, a test dependency) and
``grace_hopper.jpg`` from matplotlib's ``mpl-data/sample_data`` (matplotlib is a runtime
dependency). Both are frontal faces, so the unmodified photo has yaw 0; their small own tilt
(-4.0° and +2.4°) is measured from pupil centres marked by hand on zoomed crops and added to
the rendered roll in the ground truth.

Yaw is rendered by a 3-D approximation: the head is an ellipsoid whose horizontal cross-sections
are circles (semi-axes ``radius``, ``half_height``, ``radius``) around a vertical axis through the
head centre. The photo is taken as the orthographic projection of the texture on its front half;
rotating the ellipsoid by ``yaw`` about its axis and projecting again moves a surface point at
azimuth ``phi`` from ``x = c + r sin(phi)`` to ``x = c + r sin(phi + turn)``, where ``r`` is the
cross-section radius at that height. The inverse mapping is applied per output pixel with
``cv2.remap``; texture that was hidden in the photo (``|phi| > 90 deg``) repeats the silhouette
edge. Roll is then an exact in-plane rotation about the head centre. The ground truth is the
pose of that model, whatever the real head shape was.

Sign conventions (the camera image as captured, not mirrored; the user faces the camera):
``yaw < 0`` is a turn to the user's left (the face moves towards the image's right) and
``roll < 0`` is a tilt to the user's left (the top of the head moves towards the image's
right, i.e. clockwise on screen), like the paper authors' ``faceAngle``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache

import cv2
import matplotlib
import numpy as np


@dataclass(frozen=True)
class HeadModel:
    """Ellipsoidal head of a base frame, in that frame's pixel coordinates."""

    center_x: float
    center_y: float
    radius: float
    half_height: float


@dataclass(frozen=True)
class BaseFace:
    """An upright frontal portrait, already cropped and scaled to a webcam-like frame."""

    name: str
    image: np.ndarray  # (height, width, 3) uint8 BGR
    head: HeadModel
    pupils: tuple[tuple[float, float], tuple[float, float]]  # image-left, image-right (x, y)

    @property
    def roll(self) -> float:
        """The photo's own head tilt (degrees), from the hand-marked pupils."""
        (lx, ly), (rx, ry) = self.pupils
        return -math.degrees(math.atan2(ry - ly, rx - lx))


@dataclass(frozen=True)
class PoseSample:
    """One rendered frame and its true pose (rendered roll plus the photo's own tilt)."""

    face: str
    yaw: float
    roll: float
    image: np.ndarray  # (height, width, 3) uint8 BGR


YAWS = (-40.0, -30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0, 40.0)
ROLLS = (-30.0, -15.0, 0.0, 15.0, 30.0)


@cache
def base_faces() -> tuple[BaseFace, ...]:
    """The two base portraits as 640x480 / 512x480 BGR frames with their head models.

    The head ellipsoids and pupils were placed by hand on the photos (head centre between the
    eyes and the chin, radius about half the head width including the ears).
    """
    from skimage import data

    astronaut = np.ascontiguousarray(data.astronaut()[:240, 65:385, ::-1])
    astronaut = cv2.resize(astronaut, (640, 480), interpolation=cv2.INTER_CUBIC)
    grace_path = os.path.join(matplotlib.get_data_path(), "sample_data", "grace_hopper.jpg")
    grace = cv2.imread(grace_path, cv2.IMREAD_COLOR)
    if grace is None:
        raise FileNotFoundError(grace_path)
    grace = np.ascontiguousarray(grace[:480])
    return (
        BaseFace(
            "astronaut",
            astronaut,
            HeadModel(2 * (225 - 65), 2 * 112, 2 * 62, 2 * 85),
            ((276.0, 201.0), (362.0, 207.0)),
        ),
        BaseFace(
            "grace_hopper",
            grace,
            HeadModel(266, 225, 110, 150),
            ((222.5, 190.5), (305.0, 187.0)),
        ),
    )


def render_yaw(image: np.ndarray, head: HeadModel, yaw: float) -> np.ndarray:
    """Turn the ellipsoidal head of ``image`` by ``yaw`` degrees about its vertical axis.

    Args:
        image: ``(height, width, 3)`` frame showing the head at yaw 0.
        head: the head ellipsoid in that frame.
        yaw: degrees, negative for a turn to the user's left (face towards image right).

    Returns:
        A frame of the same shape; pixels outside the head's silhouette are unchanged.
    """
    height, width = image.shape[:2]
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    # Radius of the circular cross-section at each row, (height, width); 0 outside the head.
    v = (ys - head.center_y) / head.half_height
    r = head.radius * np.sqrt(np.clip(1.0 - v * v, 0.0, None))
    inside = np.abs(xs - head.center_x) < r
    s_out = np.where(inside, (xs - head.center_x) / np.where(r > 0, r, 1.0), 0.0)
    turn = np.radians(-yaw)  # azimuth increase of every surface point, towards image right
    phi_src = np.clip(np.arcsin(np.clip(s_out, -1.0, 1.0)) - turn, -np.pi / 2, np.pi / 2)
    map_x = np.where(inside, head.center_x + r * np.sin(phi_src), xs).astype(np.float32)
    map_y = ys.astype(np.float32)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def render_roll(image: np.ndarray, head: HeadModel, roll: float) -> np.ndarray:
    """Rotate ``image`` in the plane about the head centre; ``roll < 0`` tilts to the user's left.

    OpenCV's positive angle is counter-clockwise on screen, which is a tilt to the user's right,
    so the angle is passed unchanged.
    """
    height, width = image.shape[:2]
    matrix = cv2.getRotationMatrix2D((head.center_x, head.center_y), roll, 1.0)
    return cv2.warpAffine(
        image, matrix, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def render_pose(face: BaseFace, yaw: float, roll: float) -> np.ndarray:
    """The base face turned by ``yaw`` and then tilted by ``roll`` (degrees)."""
    return render_roll(render_yaw(face.image, face.head, yaw), face.head, roll)


def pose_samples(
    yaws: tuple[float, ...] = YAWS, rolls: tuple[float, ...] = ROLLS
) -> Iterator[PoseSample]:
    """Every base face at every (yaw, roll) of the grid, in face, yaw, roll order."""
    for face in base_faces():
        for yaw in yaws:
            for roll in rolls:
                image = render_pose(face, yaw, roll)
                yield PoseSample(face.name, yaw, roll + face.roll, image)
