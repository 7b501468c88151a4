"""Head pose (yaw, roll, presence) from one camera frame, with the Haar cascades inside OpenCV.

Pure frame → pose: no clock, no capture, no threads; the camera driver calls it per frame.
The only models used are the Haar cascades that ship in the ``opencv-python-headless`` 4.x
wheel (``cv2.data.haarcascades``); nothing is downloaded. ``drivers/CAMERA.md`` gives the
measurements behind the choices.

Steps for a frame:

1. **Face and coarse roll.** The frontal-face cascade runs on a grey copy scaled down to
   ``detect_width`` pixels, rotated by each angle of ``search_rolls`` (the cascade itself
   tolerates about ±15° of roll). Of the three most confident detections over all angles,
   the first in which step 2 finds two eyes gives the face and the coarse roll (else the
   most confident one).
2. **Fine roll from the eyes.** In the upper part of the face box, at full resolution, the eye
   cascades look for one eye in each half; the angle of the line between their centres
   corrects the coarse roll. Without two eyes the coarse roll is reported.
3. **Yaw from where the face sits on the head.** The face box and the eyes move across the head
   as it turns, while the head's outline (hair, ears) stays nearly in place. GrabCut, seeded
   with the face box as foreground, segments the head in the rows around the eyes; with the
   head's centre ``c`` and half width ``r`` there, and the eyes at ``x_left``, ``x_right``, a
   cylinder model of the head gives ``m = (x_left + x_right)/2 - c = r cos(a) sin(t)`` and
   ``h = (x_right - x_left)/2 = r sin(a) cos(t)``, which is solved for the turn ``t`` and the
   eyes' azimuth ``a``. Without two eyes, the face box centre stands in for ``m`` with the
   typical ``a`` of :data:`EYE_AZIMUTH_DEG`.

Angles are degrees, for the frame as captured (not mirrored) of a user facing the camera:
``yaw < 0`` is a turn to the user's left (the face moves to the image's right), ``roll < 0`` a
tilt to the user's left (clockwise on screen), like the paper authors' ``faceAngle``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

#: Typical azimuth of the eyes on a head taken as a cylinder (half the interpupillary distance,
#: ~32 mm, over half the head width, ~75 mm, gives asin(0.42) ≈ 25°).
EYE_AZIMUTH_DEG = 25.0

_FACE_CASCADE = "haarcascade_frontalface_default.xml"
_EYE_CASCADES = ("haarcascade_eye.xml", "haarcascade_eye_tree_eyeglasses.xml")


@dataclass(frozen=True)
class FacePose:
    """The pose of the most prominent face of a frame; NaN angles when ``present`` is False."""

    yaw: float
    roll: float
    present: bool


NO_FACE = FacePose(math.nan, math.nan, False)


@dataclass(frozen=True)
class _Box:
    """An axis-aligned box ``(x, y, w, h)`` in the pixels of an (upright-rotated) full frame."""

    x: float
    y: float
    w: float
    h: float


class FacePoseEstimator:
    """Estimates :class:`FacePose` from BGR or grey frames with OpenCV's Haar cascades.

    The constructor only stores configuration; :meth:`setup` loads the cascades (it is called
    by the first :meth:`estimate` if not before). One instance is not thread-safe: give each
    thread its own.

    Args:
        detect_width: width in pixels of the scaled copy the face cascade runs on; smaller is
            faster and misses smaller faces.
        search_rolls: coarse roll angles (degrees) the face cascade runs at.
        min_face_fraction: smallest face width, as a fraction of the frame width, to look for.
    """

    def __init__(
        self,
        *,
        detect_width: int = 320,
        search_rolls: Sequence[float] = (0.0, -25.0, 25.0),
        min_face_fraction: float = 0.12,
    ) -> None:
        """Check and store the configuration (see the class docstring).

        Raises:
            ValueError: ``detect_width`` below 64 or ``min_face_fraction`` not in (0, 1).
        """
        if detect_width < 64:
            raise ValueError(f"detect_width must be at least 64 pixels, got {detect_width}")
        if not 0.0 < min_face_fraction < 1.0:
            raise ValueError(f"min_face_fraction must be in (0, 1), got {min_face_fraction}")
        self.detect_width = detect_width
        self.search_rolls = tuple(float(a) for a in search_rolls)
        self.min_face_fraction = min_face_fraction
        self._face: cv2.CascadeClassifier | None = None
        self._eyes: list[cv2.CascadeClassifier] = []

    def setup(self) -> None:
        """Load the cascades from the OpenCV wheel; raises ``FileNotFoundError`` if absent."""
        self._face = _load_cascade(_FACE_CASCADE)
        self._eyes = [_load_cascade(name) for name in _EYE_CASCADES]

    def estimate(self, frame: np.ndarray) -> FacePose:
        """The pose of the largest face in ``frame`` (``(h, w, 3)`` BGR or ``(h, w)`` grey).

        Returns :data:`NO_FACE` when no face is found or the frame is empty.
        """
        if self._face is None:
            self.setup()
        if frame.size == 0 or frame.ndim not in (2, 3):
            return NO_FACE
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        candidates = self._find_faces(gray)
        if not candidates:
            return NO_FACE
        # The most confident detection whose eyes are found; else the most confident one.
        coarse_roll, box = candidates[0]
        eyes = None
        for angle, candidate in candidates[:3]:
            found = self._find_eyes(_rotate(gray, angle), candidate)
            if found is not None:
                coarse_roll, box, eyes = angle, candidate, found
                break
        upright = _rotate(gray, coarse_roll)
        roll = coarse_roll
        if eyes is not None:
            (lx, ly), (rx, ry) = eyes
            roll += -math.degrees(math.atan2(ry - ly, rx - lx))
        head = _head_extent(_rotate(frame, coarse_roll) if frame.ndim == 3 else upright, box)
        yaw = _yaw_from_geometry(box, eyes, head)
        return FacePose(yaw, _wrap_degrees(roll), True)

    def _find_faces(self, gray: np.ndarray) -> list[tuple[float, _Box]]:
        """Face boxes found at each coarse roll, most confident first.

        Each box is in the pixels of the full grey frame turned upright by its roll.
        """
        assert self._face is not None
        scale = min(1.0, self.detect_width / gray.shape[1])
        small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        min_side = max(24, int(self.min_face_fraction * small.shape[1]))
        scored: list[tuple[float, float, _Box]] = []
        for angle in self.search_rolls:
            faces, _, weights = self._face.detectMultiScale3(
                _rotate(small, angle),
                scaleFactor=1.1,
                minNeighbors=3,
                minSize=(min_side, min_side),
                outputRejectLevels=True,
            )
            for (x, y, w, h), weight in zip(faces, np.ravel(weights), strict=True):
                box = _Box(x / scale, y / scale, w / scale, h / scale)
                scored.append((float(weight), angle, box))
        scored.sort(key=lambda item: -item[0])
        return [(angle, box) for _, angle, box in scored]

    def _find_eyes(
        self, upright: np.ndarray, box: _Box
    ) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """Centres of the image-left and image-right eye in ``upright``, or None."""
        top = int(box.y + 0.15 * box.h)
        bottom = int(box.y + 0.6 * box.h)
        left = int(box.x)
        right = int(box.x + box.w)
        roi = upright[max(0, top) : max(0, bottom), max(0, left) : max(0, right)]
        if roi.size == 0:
            return None
        side = max(12, int(box.w / 8))
        for cascade in self._eyes:
            found = cascade.detectMultiScale(
                roi, scaleFactor=1.1, minNeighbors=3, minSize=(side, side)
            )
            pair = _eye_pair(found, box.w, roi.shape[0])
            if pair is not None:
                (lx, ly), (rx, ry) = pair
                return (lx + left, ly + top), (rx + left, ry + top)
        return None


def _eye_pair(
    found: np.ndarray | Sequence[Sequence[int]], face_width: float, roi_height: int
) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The best (left, right) pair of eye centres among cascade boxes in the eye region.

    A pair has one centre in each half of the face, at most a third of the face width apart
    vertically, and between 0.25 and 0.7 face widths apart horizontally; among those the pair
    closest to the typical positions (0.3 and 0.7 of the width, 45 % of the region's height)
    wins.
    """
    centres = [(x + w / 2.0, y + h / 2.0) for x, y, w, h in found]
    lefts = [c for c in centres if c[0] < face_width / 2]
    rights = [c for c in centres if c[0] >= face_width / 2]
    best: tuple[float, tuple[tuple[float, float], tuple[float, float]]] | None = None
    for lc in lefts:
        for rc in rights:
            dx, dy = rc[0] - lc[0], rc[1] - lc[1]
            if abs(dy) > face_width / 3 or not 0.25 * face_width <= dx <= 0.7 * face_width:
                continue
            cost = (
                abs(lc[0] - 0.3 * face_width)
                + abs(rc[0] - 0.7 * face_width)
                + abs(lc[1] - 0.45 * roi_height)
                + abs(rc[1] - 0.45 * roi_height)
            )
            if best is None or cost < best[0]:
                best = (cost, (lc, rc))
    return None if best is None else best[1]


def _head_extent(upright: np.ndarray, box: _Box) -> tuple[float, float] | None:
    """Centre ``c`` and half width ``r`` of the head in the rows around the eyes, or None.

    GrabCut runs on a copy of the region around the face (the face box widened by 0.7 of its
    width on each side) scaled to about 96 pixels wide: the middle of the face box is sure
    foreground, the region's outer margins sure background. In each row of the eye band the
    foreground run through the face centre gives an extent; the medians are returned.
    """
    height, width = upright.shape[:2]
    x0 = int(max(0, box.x - 1.0 * box.w))
    x1 = int(min(width, box.x + 2.0 * box.w))
    y0 = int(max(0, box.y - 0.2 * box.h))
    y1 = int(min(height, box.y + 0.9 * box.h))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    scale = min(1.0, 96.0 / (x1 - x0))
    roi = cv2.resize(upright[y0:y1, x0:x1], None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    rh, rw = roi.shape[:2]
    mask = np.full((rh, rw), cv2.GC_PR_BGD, np.uint8)
    fx0, fx1 = int((box.x - x0) * scale), int((box.x + box.w - x0) * scale)
    fy0, fy1 = int((box.y - y0) * scale), int((box.y + box.h - y0) * scale)
    spread = (fx1 - fx0) // 2
    mask[:fy1, max(0, fx0 - spread) : fx1 + spread] = cv2.GC_PR_FGD
    # Sure foreground: the middle of the face; sure background: the outer 8 % on each side.
    cw, ch = (fx1 - fx0) // 4, (fy1 - fy0) // 4
    mask[fy0 + ch : fy1 - ch, fx0 + cw : fx1 - cw] = cv2.GC_FGD
    margin = max(1, rw // 12)
    mask[:, :margin] = cv2.GC_BGD
    mask[:, rw - margin :] = cv2.GC_BGD
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    colour = roi if roi.ndim == 3 else cv2.cvtColor(roi, cv2.COLOR_GRAY2BGR)
    no_rect = (0, 0, 0, 0)  # ignored with GC_INIT_WITH_MASK
    cv2.grabCut(colour, mask, no_rect, bgd, fgd, 2, cv2.GC_INIT_WITH_MASK)
    foreground = (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)
    centre_col = (fx0 + fx1) // 2
    band = range(int(fy0 + 0.2 * (fy1 - fy0)), int(fy0 + 0.55 * (fy1 - fy0)))
    lefts, rights = [], []
    for row in band:
        line = foreground[row]
        if not line[centre_col]:
            continue
        background = np.flatnonzero(~line)
        before = background[background < centre_col]
        after = background[background > centre_col]
        lefts.append((before[-1] + 1) if before.size else 0)
        rights.append(after[0] if after.size else rw)
    if not lefts:
        return None
    left = float(np.median(lefts)) / scale + x0
    right = float(np.median(rights)) / scale + x0
    return (left + right) / 2.0, (right - left) / 2.0


def _yaw_from_geometry(
    box: _Box,
    eyes: tuple[tuple[float, float], tuple[float, float]] | None,
    head: tuple[float, float] | None,
) -> float:
    """Yaw in degrees from the cylinder model (see the module docstring); NaN without a head."""
    if head is None:
        return math.nan
    centre, radius = head
    if radius <= 0:
        return math.nan
    if eyes is None:
        u = (box.x + box.w / 2.0 - centre) / radius
        cos_a = math.cos(math.radians(EYE_AZIMUTH_DEG))
        turn = math.asin(max(-1.0, min(1.0, u / cos_a)))
    else:
        (lx, _), (rx, _) = eyes
        u = ((lx + rx) / 2.0 - centre) / radius
        w = (rx - lx) / 2.0 / radius
        b = 1.0 + u * u - w * w
        c2 = (b + math.sqrt(max(0.0, b * b - 4.0 * u * u))) / 2.0  # cos^2 of the eye azimuth
        c2 = min(max(c2, 1e-6), 1.0 - 1e-6)
        turn = math.atan2(u / math.sqrt(c2), w / math.sqrt(1.0 - c2))
    return -math.degrees(turn)


def _rotate(image: np.ndarray, angle: float) -> np.ndarray:
    """``image`` turned clockwise on screen by ``angle`` degrees about its centre (same size).

    A head tilted by roll ``angle`` (counter-clockwise positive) becomes upright.
    """
    if angle == 0.0:
        return image
    height, width = image.shape[:2]
    matrix = cv2.getRotationMatrix2D((width / 2.0, height / 2.0), -angle, 1.0)
    return cv2.warpAffine(image, matrix, (width, height), borderMode=cv2.BORDER_REPLICATE)


def _wrap_degrees(angle: float) -> float:
    """``angle`` wrapped into [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def _load_cascade(name: str) -> cv2.CascadeClassifier:
    """A cascade from the OpenCV wheel's data folder."""
    path = os.path.join(cv2.data.haarcascades, name)  # type: ignore[attr-defined]
    cascade = cv2.CascadeClassifier(path)
    if cascade.empty():
        raise FileNotFoundError(f"OpenCV Haar cascade not found or unreadable: {path}")
    return cascade
