"""PnP (pose/pnp.py) against poses and projections written out here, independently of the package.

The projection is the pinhole camera of the package's convention (data/conventions.py, and the
keypoint contract's worked example below): ``p_cam = R p_body + t``, ``u = fx x/z + cx``,
``v = fy y/z + cy``. The rotation is built from a random axis ``a`` and angle ``theta`` by
Rodrigues' formula ``R = I + sin(theta) [a]x + (1 - cos(theta)) [a]x^2``, whose quaternion (x, y, z, w)
is ``(a sin(theta/2), cos(theta/2))`` (https://en.wikipedia.org/wiki/Rodrigues%27_rotation_formula,
https://en.wikipedia.org/wiki/Quaternions_and_spatial_rotation). Lens distortion is OpenCV's model
as its documentation writes it (https://docs.opencv.org/4.x/d9/d0c/group__calib3d.html, "Detailed
Description"): ``x'' = x' (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x' y' + p2 (r^2 + 2 x'^2)``,
``y'' = y' (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y'^2) + 2 p2 x' y'``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pepso_lightning.pose.pnp import PnPSettings, rotation_vector_to_quaternion, solve_pnp, solve_pnp_batch

#: 12 body points of a spacecraft-sized object, metres, not coplanar.
BODY = np.array(
    [
        [3.65, 0.0, 0.0],
        [-2.3, 5.27, 0.03],
        [-2.3, -5.27, 0.03],
        [-3.2, 0.0, 1.1],
        [-3.2, 0.0, -1.1],
        [1.0, 1.2, 1.2],
        [1.0, -1.2, -1.2],
        [0.5, 1.3, -0.9],
        [-1.0, -1.1, 1.3],
        [2.2, 0.4, -0.6],
        [-0.4, 2.0, 0.8],
        [0.0, -0.5, -1.4],
    ]
)
K = np.array([[640.0, 0.0, 319.5], [0.0, 640.46, 239.5], [0.0, 0.0, 1.0]])
#: SPEED+-like coefficients (k1, k2, p1, p2, k3).
DIST = np.array([-0.2238, 0.5141, -0.0007, -0.0002, -0.1312])


def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, quaternion x y z w, t) with the spacecraft 15-40 m in front of the camera."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0.0, math.pi)
    a = skew(axis)
    rotation = np.eye(3) + math.sin(theta) * a + (1.0 - math.cos(theta)) * a @ a
    quaternion = np.array([*(axis * math.sin(theta / 2)), math.cos(theta / 2)])
    t = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(15, 40)])
    return rotation, quaternion, t


def project(points: np.ndarray, rotation: np.ndarray, t: np.ndarray, k: np.ndarray, dist=None) -> np.ndarray:
    cam = points @ rotation.T + t
    x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    if dist is not None:
        k1, k2, p1, p2, k3 = dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        x, y = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([k[0, 0] * x + k[0, 2], k[1, 1] * y + k[1, 2]], axis=1)


def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a * b, scalar last."""
    av, aw, bv, bw = a[:3], a[3], b[:3], b[3]
    return np.array([*(aw * bv + bw * av + np.cross(av, bv)), aw * bw - av @ bv])


def angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """The rotation angle between two orientations, by atan2 (accurate near 0, unlike arccos)."""
    relative = hamilton(q_a * np.array([-1, -1, -1, 1]), q_b)
    return math.degrees(2 * math.atan2(np.linalg.norm(relative[:3]), abs(relative[3])))


def test_the_projection_here_gives_the_contract_worked_example():
    # keypoint_contract.md: URSO's camera at 320x240, q = 90 deg about z, t = (1, 2, 20).
    k = np.array([[160.0, 0, 159.625], [0, 160.11581344, 119.625], [0, 0, 1]])
    rotation = np.eye(3) + skew(np.array([0.0, 0, 1])) + skew(np.array([0.0, 0, 1])) @ skew(np.array([0.0, 0, 1]))
    uv = project(np.array([[3.65, 0, 0], [-2.3, 5.27, 0.03]]), rotation, np.array([1.0, 2, 20]), k)
    np.testing.assert_allclose(uv, [[167.625, 164.8577173], [125.51616326, 117.22686001]], atol=1e-6)


@pytest.mark.parametrize("distorted", [False, True])
def test_noise_free_keypoints_give_the_pose_back(distorted):
    rng = np.random.default_rng(24)
    dist = DIST if distorted else None
    for _ in range(20):
        rotation, quaternion, t = random_pose(rng)
        result = solve_pnp(project(BODY, rotation, t, K, dist), BODY, K, dist)
        assert result.found and result.reason == "" and result.used == len(BODY)
        assert np.abs(result.position - t).max() < 1e-6  # metres
        assert angle_deg(result.quaternion, quaternion) < 1e-6  # degrees
        assert result.quaternion[3] >= 0 and abs(np.linalg.norm(result.quaternion) - 1) < 1e-12


def test_unconfident_keypoints_are_left_out_and_outliers_rejected():
    rng = np.random.default_rng(7)
    rotation, quaternion, t = random_pose(rng)
    uv = project(BODY, rotation, t, K)
    wrong = uv.copy()
    wrong[:3] += 80.0  # three keypoints far off, but marked unsure
    confidence = np.ones(len(BODY))
    confidence[:3] = 0.05
    result = solve_pnp(wrong, BODY, K, confidence=confidence, settings=PnPSettings(min_confidence=0.1))
    assert result.found and result.used == len(BODY) - 3
    assert np.abs(result.position - t).max() < 1e-6 and angle_deg(result.quaternion, quaternion) < 1e-6
    # The same two wrong keypoints at full confidence: RANSAC leaves them out, the refinement uses the inliers.
    wrong = uv.copy()
    wrong[[4, 9]] += [[60.0, -45.0], [-70.0, 30.0]]
    result = solve_pnp(wrong, BODY, K)
    assert result.found and result.used == len(BODY) - 2
    assert np.abs(result.position - t).max() < 1e-6 and angle_deg(result.quaternion, quaternion) < 1e-6


def test_a_frame_with_too_few_keypoints_is_reported_not_guessed():
    rng = np.random.default_rng(3)
    rotation, _, t = random_pose(rng)
    uv = project(BODY, rotation, t, K)
    confidence = np.zeros(len(BODY))
    confidence[:5] = 0.9  # five of twelve confident, six needed
    result = solve_pnp(uv, BODY, K, confidence=confidence, settings=PnPSettings(min_keypoints=6))
    assert not result.found and result.used == 5
    assert np.isnan(result.position).all() and np.isnan(result.quaternion).all()
    assert "5 of 12 keypoints confident" in result.reason and "needs 6" in result.reason
    # Exactly the minimum is enough.
    confidence[5] = 0.9
    assert solve_pnp(uv, BODY, K, confidence=confidence, settings=PnPSettings(min_keypoints=6)).found
    # A confidence exactly at the threshold is confident.
    at_threshold = np.where(confidence > 0, 0.25, 0.0)
    assert solve_pnp(uv, BODY, K, confidence=at_threshold, settings=PnPSettings(min_confidence=0.25)).found
    # A NaN keypoint (e.g. behind the camera) counts as missing; the others still give the pose.
    nan_uv = uv.copy()
    nan_uv[6:] = np.nan
    missing = solve_pnp(nan_uv, BODY, K, settings=PnPSettings(min_keypoints=7))
    assert not missing.found and "6 of 12 keypoints" in missing.reason
    enough = solve_pnp(nan_uv, BODY, K, settings=PnPSettings(min_keypoints=6))
    assert enough.found and enough.used == 6 and np.abs(enough.position - t).max() < 1e-6


def test_too_few_inliers_is_reported():
    rng = np.random.default_rng(5)
    rotation, _, t = random_pose(rng)
    uv = project(BODY, rotation, t, K)
    uv[:6] += rng.normal(scale=150.0, size=(6, 2))  # half the keypoints wrong
    result = solve_pnp(uv, BODY, K, settings=PnPSettings(min_keypoints=8, reprojection_px=2.0))
    assert not result.found and "RANSAC" in result.reason and np.isnan(result.position).all()


def test_a_pose_behind_the_camera_is_reported_not_returned(monkeypatch):
    # A solver can converge to the mirrored pose, the craft at -z: no image of it exists, so it is no
    # pose. OpenCV's refinement is made to return that mirror (its tvec negated) for an honest frame.
    refine = cv2.solvePnPRefineLM

    def mirrored(*args, **kwargs):
        rvec, tvec = refine(*args, **kwargs)
        return rvec, -tvec

    monkeypatch.setattr(cv2, "solvePnPRefineLM", mirrored)
    rotation, _, t = random_pose(np.random.default_rng(8))
    result = solve_pnp(project(BODY, rotation, t, K), BODY, K)
    assert not result.found and "behind the camera" in result.reason
    assert f"z = {-t[2]:.3g} m" in result.reason and np.isnan(result.position).all()


def test_noisy_keypoints_get_the_least_squares_pose():
    # With noise, Levenberg-Marquardt's pose has a smaller reprojection error than EPnP's alone,
    # and no small step away from it lowers the error (a minimum of the squared reprojection error).
    rng = np.random.default_rng(13)
    rotation, _, t = random_pose(rng)
    uv = project(BODY, rotation, t, K) + rng.normal(scale=0.7, size=(len(BODY), 2))
    result = solve_pnp(uv, BODY, K)
    assert result.found and result.used == len(BODY)

    def squared_error(rotation_: np.ndarray, t_: np.ndarray) -> float:
        return float(((project(BODY, rotation_, t_, K) - uv) ** 2).sum())

    q = result.quaternion
    angle = 2 * math.atan2(np.linalg.norm(q[:3]), q[3])
    best = squared_error(rodrigues_matrix(q[:3] / np.linalg.norm(q[:3]), angle), result.position)
    _, rvec, tvec = cv2.solvePnP(BODY, uv, K, None, flags=cv2.SOLVEPNP_EPNP)
    epnp_angle = float(np.linalg.norm(rvec))
    assert best < squared_error(rodrigues_matrix(rvec.ravel() / epnp_angle, epnp_angle), tvec.ravel()) - 1e-6
    for _ in range(20):
        step = rng.normal(size=6) * 1e-4
        axis = q[:3] / np.linalg.norm(q[:3])
        moved = rodrigues_matrix(axis, angle + step[0]) @ rodrigues_matrix(step[1:4] / np.linalg.norm(step[1:4]), 1e-4)
        assert squared_error(moved, result.position + step[3:] * 10) >= best - 1e-9


def rodrigues_matrix(axis: np.ndarray, theta: float) -> np.ndarray:
    a = skew(axis)
    return np.eye(3) + math.sin(theta) * a + (1.0 - math.cos(theta)) * a @ a


def test_the_batch_solves_each_frame():
    rng = np.random.default_rng(11)
    poses = [random_pose(rng) for _ in range(3)]
    uv = np.stack([project(BODY, r, t, K) for r, _, t in poses])
    confidence = np.ones((3, len(BODY)))
    confidence[1] = 0.0  # the middle frame has no confident keypoint
    results = solve_pnp_batch(uv, BODY, K, None, confidence)
    assert [r.found for r in results] == [True, False, True]
    for result, (_, quaternion, t) in zip([results[0], results[2]], [poses[0], poses[2]], strict=True):
        assert np.abs(result.position - t).max() < 1e-6 and angle_deg(result.quaternion, quaternion) < 1e-6
    per_frame = solve_pnp_batch(uv, np.stack([BODY] * 3), np.stack([K] * 3), np.zeros((3, 5)), confidence)
    assert [r.found for r in per_frame] == [True, False, True]

    # Each frame its own camera and distortion: the pose of frame i needs camera i.
    cameras = np.stack([K, K * [[0.5], [0.5], [1.0]], K * [[2.0], [2.0], [1.0]]])
    dists = np.stack([np.zeros(5), DIST, DIST * 0.5])
    uv = np.stack([project(BODY, r, t, c, d) for (r, _, t), c, d in zip(poses, cameras, dists, strict=True)])
    own = solve_pnp_batch(uv, BODY, cameras, dists)
    for result, (_, quaternion, t) in zip(own, poses, strict=True):
        assert (
            result.found
            and np.abs(result.position - t).max() < 1e-6
            and angle_deg(result.quaternion, quaternion) < 1e-6
        )


def test_rotation_vector_to_quaternion_worked_by_hand():
    # 120 deg about (1, 1, 1)/sqrt(3): q = (0.5, 0.5, 0.5, 0.5).
    q = rotation_vector_to_quaternion(np.full(3, 2 * math.pi / 3 / math.sqrt(3)))
    np.testing.assert_allclose(q, [0.5, 0.5, 0.5, 0.5], atol=1e-15)
    np.testing.assert_array_equal(rotation_vector_to_quaternion(np.zeros(3)), [0, 0, 0, 1])
    # 270 deg about z is -90 deg about z: (0, 0, sin 135, cos 135) on the w >= 0 side.
    q = rotation_vector_to_quaternion(np.array([0.0, 0.0, 1.5 * math.pi]))
    np.testing.assert_allclose(q, [0, 0, -math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (dict(min_keypoints=3), "min_keypoints must be an integer >= 4"),
        (dict(reprojection_px=0.0), "reprojection_px must be a positive"),
        (dict(iterations=0), "iterations must be an integer >= 1"),
        (dict(min_confidence=float("nan")), "min_confidence must be a finite"),
    ],
)
def test_bad_settings_are_named(settings, message):
    with pytest.raises(ValueError, match=message):
        PnPSettings(**settings)


def test_mismatched_shapes_are_named():
    with pytest.raises(ValueError, match=r"keypoints must be \[K, 2\] pixels and keypoints_3d \[K, 3\]"):
        solve_pnp(np.zeros((5, 2)), np.zeros((6, 3)), K)
    with pytest.raises(ValueError, match=r"confidence must be \[K\] = \[5\]"):
        solve_pnp(np.zeros((5, 2)), np.zeros((5, 3)), K, confidence=np.ones(4))


def _roughly_right_keypoints(seed: int, noise_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(keypoints of a random pose, each moved by Gaussian noise of ``noise_px``, the true position)."""
    rng = np.random.default_rng(seed)
    rotation, _, t = random_pose(rng)
    return project(BODY, rotation, t, K) + rng.normal(scale=noise_px, size=(len(BODY), 2)), t


@pytest.mark.parametrize(
    ("first_px", "alone_reason"),
    # Every keypoint about 3 px off (seed 11): within 0.5 px RANSAC finds no pose at all, within 2 px
    # one with 5 inliers (printed by OpenCV 4.x for these keypoints), both too few for 8.
    [(0.5, "found no pose from 12 keypoints within 0.5 px"), (2.0, "5 RANSAC inliers within 2 px; needs 8")],
)
def test_a_frame_with_too_few_inliers_is_tried_again_at_the_fallback_threshold(first_px, alone_reason):
    uv, t = _roughly_right_keypoints(11, 3.0)
    alone = solve_pnp(uv, BODY, K, settings=PnPSettings(min_keypoints=8, reprojection_px=first_px))
    assert not alone.found and alone_reason in alone.reason and math.isnan(alone.reprojection_px)
    retried = solve_pnp(
        uv, BODY, K, settings=PnPSettings(min_keypoints=8, reprojection_px=first_px, fallback_reprojection_px=12.0)
    )
    assert retried.found and retried.reprojection_px == 12.0 and retried.used >= 8
    # The pose is the least-squares pose of (nearly) all keypoints: metres, not the wrong pose.
    assert np.abs(retried.position - t).max() < 0.1 * t[2]
    # A wider threshold that still keeps too few says that both were tried.
    still = solve_pnp(
        uv, BODY, K, settings=PnPSettings(min_keypoints=12, reprojection_px=first_px, fallback_reprojection_px=2.5)
    )
    assert not still.found and f"within {first_px:g} or 2.5 px" in still.reason


def test_a_frame_posed_at_the_first_threshold_never_sees_the_fallback():
    uv, _ = _roughly_right_keypoints(12, 0.5)
    first = solve_pnp(uv, BODY, K, settings=PnPSettings(reprojection_px=3.0))
    with_fallback = solve_pnp(uv, BODY, K, settings=PnPSettings(reprojection_px=3.0, fallback_reprojection_px=50.0))
    assert first.found and first.reprojection_px == 3.0 and with_fallback.reprojection_px == 3.0
    np.testing.assert_array_equal(with_fallback.position, first.position)
    np.testing.assert_array_equal(with_fallback.quaternion, first.quaternion)
    assert with_fallback.used == first.used


@pytest.mark.parametrize("fallback", [3.0, 2.0, float("nan"), float("inf"), True, "8"])
def test_a_fallback_threshold_not_wider_than_the_first_is_named(fallback):
    with pytest.raises(
        ValueError, match=r"fallback_reprojection_px must be None or a number of pixels > reprojection_px = 3"
    ):
        PnPSettings(reprojection_px=3.0, fallback_reprojection_px=fallback)
