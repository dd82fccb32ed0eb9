"""The pose of a spacecraft from its 2D keypoints: EPnP inside RANSAC, then Levenberg-Marquardt.

A keypoint model predicts where K known body-frame points (``keypoints_3d``, metres) appear in the
image; the pose that projects them there is found with OpenCV (https://docs.opencv.org/4.x/d5/d1f/calib3d_solvePnP.html):

1. the keypoints the network is unsure of (confidence below ``min_confidence``) are left out;
2. a frame with fewer than ``min_keypoints`` left gets no pose: it is *reported* (``found`` False,
   the position and quaternion NaN, ``reason`` saying why), never guessed;
3. ``cv2.solvePnPRansac(..., flags=cv2.SOLVEPNP_EPNP)`` (Lepetit, Moreno-Noguer and Fua 2009, EPnP,
   in OpenCV's RANSAC) gives a first pose and the inliers within ``reprojection_px`` pixels; where it
   keeps fewer than ``min_keypoints`` inliers and ``fallback_reprojection_px`` is set, RANSAC runs once
   more at that wider threshold (a tight threshold gives the better poses on average, a wider one poses
   the frames whose keypoints are all roughly right but few exactly: ``PnPResult.reprojection_px`` says
   which threshold posed a frame);
4. ``cv2.solvePnPRefineLM`` refines it on the inliers, with the camera's intrinsics and distortion.

OpenCV's pose (``rvec``, ``tvec``) maps a body point ``p`` to the camera frame as
``R(rvec) @ p + tvec`` with OpenCV's camera axes (x right, y down, z forward) and pixel centres at
integers: exactly the package's convention (``p_cam = R(q) @ p_body + position``). So ``position``
is ``tvec`` and the quaternion (x, y, z, w; scalar last, ``w >= 0``) is the axis-angle ``rvec``
written as a quaternion. RANSAC draws its samples from OpenCV's own fixed-seed generator, so the
same inputs give the same pose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

__all__ = [
    "PnPResult",
    "PnPSettings",
    "is_fallback_threshold",
    "rotation_vector_to_quaternion",
    "solve_pnp",
    "solve_pnp_batch",
]

#: EPnP inside OpenCV's RANSAC needs at least 4 correspondences.
MIN_PNP_POINTS = 4


def is_fallback_threshold(fallback: Any, first_px: float) -> bool:
    """Whether ``fallback`` can be the fallback RANSAC threshold beside a first one of ``first_px``
    pixels: None (no fallback), or a finite number of pixels wider than ``first_px``.

    >>> [is_fallback_threshold(v, 3.0) for v in (None, 8, 3.0, float("inf"), True)]
    [True, True, False, False, False]
    """
    if fallback is None:
        return True
    return (
        isinstance(fallback, int | float)
        and not isinstance(fallback, bool)
        and math.isfinite(fallback)
        and fallback > first_px
    )


@dataclass(frozen=True)
class PnPSettings:
    """How a pose is solved from keypoints (the module docstring).

    Args:
        min_confidence: keypoints whose confidence is below this are left out.
        min_keypoints: a frame with fewer confident keypoints (or RANSAC inliers) gets no pose;
            at least 4 (EPnP's minimum).
        reprojection_px: RANSAC's inlier threshold, pixels of the image the keypoints are in.
        iterations: RANSAC iterations.
        refine_iterations: Levenberg-Marquardt iterations at most.
        fallback_reprojection_px: None, or a wider threshold (pixels, > ``reprojection_px``) RANSAC
            tries a frame at once more when fewer than ``min_keypoints`` inliers fall within
            ``reprojection_px``.

    >>> PnPSettings(min_keypoints=3)
    Traceback (most recent call last):
    ...
    ValueError: min_keypoints must be an integer >= 4 (EPnP needs 4 points), got 3
    >>> PnPSettings(reprojection_px=3.0, fallback_reprojection_px=2.0)
    Traceback (most recent call last):
    ...
    ValueError: fallback_reprojection_px must be None or a number of pixels > reprojection_px = 3, got 2.0
    """

    min_confidence: float = 0.1
    min_keypoints: int = 6
    reprojection_px: float = 8.0
    iterations: int = 100
    refine_iterations: int = 100
    fallback_reprojection_px: float | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.min_confidence):
            raise ValueError(f"min_confidence must be a finite number, got {self.min_confidence!r}")
        if isinstance(self.min_keypoints, bool) or not isinstance(self.min_keypoints, int) or self.min_keypoints < 4:
            raise ValueError(f"min_keypoints must be an integer >= 4 (EPnP needs 4 points), got {self.min_keypoints!r}")
        if not (math.isfinite(self.reprojection_px) and self.reprojection_px > 0):
            raise ValueError(f"reprojection_px must be a positive number of pixels, got {self.reprojection_px!r}")
        fallback = self.fallback_reprojection_px
        if not is_fallback_threshold(fallback, self.reprojection_px):
            raise ValueError(
                f"fallback_reprojection_px must be None or a number of pixels > reprojection_px = "
                f"{self.reprojection_px:g}, got {fallback!r}"
            )
        for name in ("iterations", "refine_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


@dataclass(frozen=True)
class PnPResult:
    """One frame's pose, or why it has none.

    ``position`` [3] metres and ``quaternion`` [4] (x, y, z, w; ``w >= 0``) in the package's
    convention, NaN when ``found`` is False; ``used`` the keypoints kept (confident and RANSAC
    inliers); ``reason`` empty when found, else what was missing; ``reprojection_px`` the RANSAC
    threshold whose inliers posed the frame (``PnPSettings.reprojection_px``, or its
    ``fallback_reprojection_px``), NaN when ``found`` is False.
    """

    position: np.ndarray
    quaternion: np.ndarray
    found: bool
    used: int
    reason: str = ""
    reprojection_px: float = math.nan


def rotation_vector_to_quaternion(rvec: np.ndarray) -> np.ndarray:
    """The unit quaternion (x, y, z, w; ``w >= 0``) of an axis-angle vector (OpenCV's ``rvec``).

    ``|rvec|`` is the angle, ``rvec / |rvec|`` the axis: ``q = (axis sin(angle/2), cos(angle/2))``.

    >>> rotation_vector_to_quaternion(np.array([0.0, 0.0, math.pi / 2])).round(6).tolist()
    [0.0, 0.0, 0.707107, 0.707107]
    """
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(r))
    if angle < 1e-300:
        return np.array([0.0, 0.0, 0.0, 1.0])
    q = np.concatenate([r / angle * math.sin(angle / 2.0), [math.cos(angle / 2.0)]])
    return -q if q[3] < 0 else q


def _not_found(used: int, reason: str) -> PnPResult:
    nan = np.full(3, np.nan)
    return PnPResult(nan, np.full(4, np.nan), False, used, reason)


def _check_points(points_2d: np.ndarray, points_3d: np.ndarray, confidence: np.ndarray | None) -> np.ndarray:
    """The confidences [K] (ones when None) after checking that the shapes agree."""
    if points_2d.ndim != 2 or points_2d.shape[1] != 2 or points_3d.shape != (len(points_2d), 3):
        raise ValueError(
            f"keypoints must be [K, 2] pixels and keypoints_3d [K, 3] metres of the same K, got "
            f"{points_2d.shape} and {points_3d.shape}"
        )
    if confidence is None:
        return np.ones(len(points_2d))
    confidence = np.asarray(confidence, dtype=np.float64).reshape(-1)
    if confidence.shape != (len(points_2d),):
        raise ValueError(f"confidence must be [K] = [{len(points_2d)}], got {confidence.shape}")
    return confidence


def solve_pnp(
    points_2d: np.ndarray,
    points_3d: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    settings: PnPSettings = PnPSettings(),
) -> PnPResult:
    """The pose that projects ``points_3d`` [K, 3] (body frame, metres) to ``points_2d`` [K, 2] (pixels).

    ``confidence`` [K] (None: all kept) leaves out keypoints below ``settings.min_confidence``; a
    non-finite keypoint is left out too. ``dist_coeffs``: OpenCV's ``(k1, k2, p1, p2[, k3])``.

    >>> k = np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]])
    >>> cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    >>> uv = (cube[:, :2] / (cube[:, 2:] + 10.0)) * 100 + [32, 24]  # identity rotation, 10 m ahead
    >>> result = solve_pnp(uv, cube, k)
    >>> result.found, (result.position.round(6) + 0.0).tolist(), (result.quaternion.round(6) + 0.0).tolist()
    (True, [0.0, 0.0, 10.0], [0.0, 0.0, 0.0, 1.0])
    """
    points_2d = np.asarray(points_2d, dtype=np.float64)
    points_3d = np.asarray(points_3d, dtype=np.float64)
    confidence = _check_points(points_2d, points_3d, confidence)
    keep = (confidence >= settings.min_confidence) & np.isfinite(points_2d).all(axis=1)
    kept = int(keep.sum())
    if kept < settings.min_keypoints:
        return _not_found(
            kept,
            f"{kept} of {len(keep)} keypoints confident (>= {settings.min_confidence:g}); "
            f"needs {settings.min_keypoints}",
        )
    k = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
    dist = None if dist_coeffs is None else np.asarray(dist_coeffs, dtype=np.float64).reshape(-1)
    return _ransac_and_refine(points_3d[keep], points_2d[keep], k, dist, settings)


def _ransac_and_refine(
    object_points: np.ndarray, image_points: np.ndarray, k: np.ndarray, dist: np.ndarray | None, settings: PnPSettings
) -> PnPResult:
    """EPnP in RANSAC (at the fallback threshold too when set), then Levenberg-Marquardt on the inliers
    (steps 3-4 of the module docstring)."""
    thresholds = [settings.reprojection_px]
    if settings.fallback_reprojection_px is not None:
        thresholds.append(float(settings.fallback_reprojection_px))
    for threshold in thresholds:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            object_points,
            image_points,
            k,
            dist,
            iterationsCount=settings.iterations,
            reprojectionError=threshold,
            confidence=0.99,
            flags=cv2.SOLVEPNP_EPNP,
        )
        if ok and inliers is not None and len(inliers) >= settings.min_keypoints:
            break
    tried = " or ".join(f"{t:g}" for t in thresholds)
    if not ok or inliers is None:
        return _not_found(
            len(image_points), f"RANSAC (EPnP) found no pose from {len(image_points)} keypoints within {tried} px"
        )
    inliers = np.asarray(inliers, dtype=np.intp).reshape(-1)  # OpenCV's int32 column as an index array
    if len(inliers) < settings.min_keypoints:
        return _not_found(
            len(inliers),
            f"{len(inliers)} RANSAC inliers within {tried} px; needs {settings.min_keypoints}",
        )
    # Stop on the iteration count or a step of machine precision: a looser epsilon (1e-12) stops
    # Levenberg-Marquardt around 1e-6 deg from the exact pose on noise-free keypoints.
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, settings.refine_iterations, float(np.finfo(float).eps))
    rvec, tvec = cv2.solvePnPRefineLM(object_points[inliers], image_points[inliers], k, dist, rvec, tvec, criteria)
    position = np.asarray(tvec, dtype=np.float64).reshape(3)
    if not np.isfinite(position).all() or position[2] <= 0:
        return _not_found(
            len(inliers), f"the pose found puts the spacecraft behind the camera (z = {position[2]:.3g} m)"
        )
    return PnPResult(position, rotation_vector_to_quaternion(rvec), True, len(inliers), "", threshold)


def solve_pnp_batch(
    points_2d: np.ndarray,
    points_3d: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    settings: PnPSettings = PnPSettings(),
) -> list[PnPResult]:
    """:func:`solve_pnp` of each frame: ``points_2d`` [B, K, 2], ``points_3d`` [B, K, 3] or [K, 3],
    ``camera_matrix`` [B, 3, 3] or [3, 3], ``dist_coeffs`` [B, D] or [D] or None, ``confidence`` [B, K]."""
    points_2d = np.asarray(points_2d, dtype=np.float64)
    if points_2d.ndim != 3:
        raise ValueError(f"keypoints must be [B, K, 2], got {points_2d.shape}")
    batch = len(points_2d)

    def per_frame(value: np.ndarray | None, frame_ndim: int) -> Sequence[np.ndarray | None]:
        if value is None:
            return [None] * batch
        value = np.asarray(value, dtype=np.float64)
        return [value] * batch if value.ndim == frame_ndim else list(value)

    frames = zip(
        points_2d,
        per_frame(points_3d, 2),
        per_frame(camera_matrix, 2),
        per_frame(dist_coeffs, 1),
        per_frame(confidence, 1),
        strict=True,
    )
    return [solve_pnp(uv, xyz, k, d, c, settings) for uv, xyz, k, d, c in frames]  # type: ignore[arg-type]
