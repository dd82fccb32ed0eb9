"""Our URSO reading, augmentation and rendering held against UrsoNet's own formulas.

The reference functions below are re-typed (not copied) from the public repository
pedropro/UrsoNet:

* ``se3lib.quat2SO3``: the JPL matrix of a quaternion (x, y, z, w) (Trawny & Roumeliotis);
* ``se3lib.SO32quat``: its inverse;
* ``se3lib.quat_mult``: quaternion product (with a 1-D ``b``, ``b * c.T`` of numpy matrices is ``c @ b``);
* ``se3lib.euler2SO3_left``: the camera rotation of ``utils.rotate_cam`` / ``utils.rotate_image``;
* ``urso.Camera``: fx = 1280 / (2 tan 45 deg), fy = -960 / (2 tan 36.85 deg) (NEGATIVE), centre (640, 480);
* ``utils.visualize_axes``: a pose drawn as ``K (R p + C) / z`` with ``R = quat2SO3(q)``;
* ``utils.rotate_cam``: ``t' = t R^T``, ``q' = quat_mult(SO32quat(R), q)``, image warped by ``K R K^-1``
  (``cv2.warpPerspective(image, M, size, cv2.WARP_INVERSE_MAP)`` passes the flag as ``dst``, so the
  warp is the forward map).

Our pose of a body point ``p`` must land where UrsoNet draws the mirrored point ``F p``,
``F = diag(1, -1, 1)`` (the fixed body mirror that goes with URSO's y-up camera).
"""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest

from pepso_lightning.data import conventions, render_dataset, soyuz_mesh
from pepso_lightning.data import render as render_mod
from pepso_lightning.data.augment import rotate_camera
from pepso_lightning.data.formats import read_urso, read_urso_poses, write_urso_poses

F = np.diag([1.0, -1.0, 1.0])


# --- UrsoNet, re-typed ---------------------------------------------------------------------------


def ref_quat2SO3(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * y * y - 2 * z * z, 2 * (x * y + z * w), 2 * (x * z - y * w)],
            [2 * (x * y - z * w), 1 - 2 * x * x - 2 * z * z, 2 * (y * z + x * w)],
            [2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * x * x - 2 * y * y],
        ]
    )


def ref_SO32quat(r):
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    q = [0.0, 0.0, 0.0, 0.0]
    if tr > 0:
        s = math.sqrt(tr + 1) * 2
        q = [(r[1, 2] - r[2, 1]) / s, (r[2, 0] - r[0, 2]) / s, (r[0, 1] - r[1, 0]) / s, 0.25 * s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + 2 * r[0, 0] - tr) * 2
        q = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] - r[2, 1]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + 2 * r[1, 1] - tr) * 2
        q = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[2, 0] - r[0, 2]) / s]
    else:
        s = math.sqrt(1.0 + 2 * r[2, 2] - tr) * 2
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[0, 1] - r[1, 0]) / s]
    return np.array(q)


def ref_quat_mult(a, b):
    c = np.array(
        [
            [a[3], a[2], -a[1], a[0]],
            [-a[2], a[3], a[0], a[1]],
            [a[1], -a[0], a[3], a[2]],
            [-a[0], -a[1], -a[2], a[3]],
        ]
    )
    out = c @ np.asarray(b, float)
    return out / np.linalg.norm(out)


def ref_euler2SO3_left(pitch, yaw, roll):
    cp, sp = math.cos(math.radians(pitch)), math.sin(math.radians(pitch))
    cy, sy = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    cr, sr = math.cos(math.radians(roll)), math.sin(math.radians(roll))
    return np.array(
        [
            [cy * cr, sp * sy * cr - cp * sr, cp * sy * cr + sp * sr],
            [cy * sr, sp * sy * sr + cp * cr, cp * sy * sr - sp * cr],
            [-sy, sp * cy, cp * cy],
        ]
    )


def ref_camera(scale=1.0):
    fx = 1280 / (2 * math.tan(math.radians(90.0) / 2))
    fy = -960 / (2 * math.tan(math.radians(73.7) / 2))
    return np.array([[fx * scale, 0, 640 * scale], [0, fy * scale, 480 * scale], [0, 0, 1]])


def ref_project(points, q, c, k):
    """``utils.visualize_axes``: R = quat2SO3(q), P_t = R P + C, p = K P_t / z."""
    p_t = ref_quat2SO3(q) @ np.asarray(points, float).T + np.asarray(c, float)[:, None]
    uvw = k @ (p_t / p_t[2])
    return uvw[:2].T


def ref_rotate_cam_pose(t, q, r_change):
    """``utils.rotate_cam``'s pose update for a given R_change."""
    t_new = np.asarray(t, float) @ r_change.T
    return t_new, ref_quat_mult(ref_SO32quat(r_change), q)


# --- helpers -------------------------------------------------------------------------------------


def _file_poses(rng, n):
    """Random URSO file labels: q uniform on S^3 (either sign), the object 8-40 m in front."""
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    z = rng.uniform(8, 40, n)
    t = np.c_[rng.uniform(-0.3, 0.3, n) * z, rng.uniform(-0.25, 0.25, n) * z, z]
    return t, q


def _ours_k():
    k = conventions.urso_camera_matrix()
    assert k[1, 1] > 0
    return k


def test_reference_ports_agree_with_each_other():
    """The re-typed UrsoNet pieces are consistent: SO32quat inverts quat2SO3 and quat_mult composes."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = (v / np.linalg.norm(v) for v in rng.standard_normal((2, 4)))
        a, b = (v if v[3] >= 0 else -v for v in (a, b))
        assert np.allclose(ref_quat2SO3(ref_SO32quat(ref_quat2SO3(a))), ref_quat2SO3(a), atol=1e-12)
        assert np.allclose(ref_quat2SO3(ref_quat_mult(a, b)), ref_quat2SO3(a) @ ref_quat2SO3(b), atol=1e-12)


def test_reader_poses_project_where_ursonet_draws(tmp_path):
    """Many random file labels and body points: our pose of p lands on UrsoNet's pixel of F p."""
    rng = np.random.default_rng(12)
    t_file, q_file = _file_poses(rng, 400)
    path = tmp_path / "gt.csv"
    path.write_text(
        "x,y,z,q1,q2,q3,q4\n"
        + "".join(",".join(f"{v:.12g}" for v in (*t, *q)) + "\n" for t, q in zip(t_file, q_file, strict=True))
    )
    poses = read_urso_poses(path)
    k_ref, k = ref_camera(), _ours_k()
    diffs, wrong = [], []
    for (t, q, _), tf, qf in zip(poses, t_file, q_file, strict=True):
        points = rng.uniform(-4, 4, (30, 3))
        ref = ref_project(points @ F, qf, tf, k_ref)
        diffs.append(np.abs(conventions.project_points(points, t, q, k) - ref).max())
        # The reading before issue 12 (q taken as the Hamilton body -> camera rotation, y-mirrored).
        q_old = conventions.canonical_quaternion(qf * [-1, 1, -1, 1])
        wrong.append(np.abs(conventions.project_points(points, t, q_old, k) - ref).max())
    print(
        f"URSO reader vs UrsoNet visualize_axes: max {max(diffs):.3g} px, mean {np.mean(diffs):.3g} px over "
        f"{len(diffs)} poses x 30 points; the old reading: max {max(wrong):.0f} px, mean {np.mean(wrong):.0f} px"
    )
    assert max(diffs) < 1e-6
    assert np.mean(wrong) > 20  # the test would catch the old convention


def test_real_layout_folder_reads_in_ursonet_convention(tmp_path):
    """A folder in the released layout (gt.csv, <i>_rgb.png at 1280x960, no camera.json)."""
    rng = np.random.default_rng(3)
    t_file, q_file = _file_poses(rng, 3)
    root = tmp_path / "soyuz_easy"
    root.mkdir()
    (root / "gt.csv").write_text(
        "x,y,z,q1,q2,q3,q4\n"
        + "".join(",".join(f"{v:.9g}" for v in (*t, *q)) + "\n" for t, q in zip(t_file, q_file, strict=True))
    )
    for i in range(3):
        cv2.imwrite(str(root / f"{i}_rgb.png"), np.zeros((960, 1280, 3), np.uint8))
    index = read_urso(root)
    assert index.image_size == (1280, 960)
    points = rng.uniform(-3, 3, (20, 3))
    for s, tf, qf in zip(index.samples, t_file, q_file, strict=True):
        ours = conventions.project_points(points, s.position, s.quaternion, index.camera_matrix)
        assert np.abs(ours - ref_project(points @ F, qf, tf, ref_camera())).max() < 1e-4


def test_writer_is_what_ursonet_reads(tmp_path):
    """Internal poses written by write_urso_poses draw (UrsoNet's way) at our pixels."""
    rng = np.random.default_rng(4)
    ts = [np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(10, 30)]) for _ in range(50)]
    qs = [conventions.canonical_quaternion(rng.standard_normal(4)) for _ in range(50)]
    path = write_urso_poses(tmp_path / "gt.csv", ts, qs)
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["x", "y", "z", "q1", "q2", "q3", "q4"]
    points = rng.uniform(-3, 3, (20, 3))
    for row, t, q in zip(rows, ts, qs, strict=True):
        tf = [float(row[c]) for c in "xyz"]
        qf = np.array([float(row[c]) for c in ("q1", "q2", "q3", "q4")])
        assert qf[3] >= 0
        ref = ref_project(points @ F, qf, tf, ref_camera())
        assert np.abs(conventions.project_points(points, t, q, _ours_k()) - ref).max() < 1e-4


@pytest.mark.parametrize("kind", ["camera_rotation", "roll"])
def test_augmentation_from_file_labels_matches_rotate_cam(kind):
    """Our camera rotation / roll of a file label gives the labels and warp UrsoNet's rotate_cam /
    rotate_image give for the same rotation (ours is the mirrored one, F R_change F)."""
    rng = np.random.default_rng(21 if kind == "roll" else 22)
    t_file, q_file = _file_poses(rng, 200)
    k_ref, k = ref_camera(), _ours_k()
    diffs, angles, old_angles = [], [], []
    for tf, qf in zip(t_file, q_file, strict=True):
        qf = qf if qf[3] >= 0 else -qf  # urso.py keeps q4 >= 0
        if kind == "roll":  # rotate_image: (rand - 0.5) * 170 about the optical axis
            r_change = ref_euler2SO3_left(0, 0, rng.uniform(-85, 85))
        else:  # rotate_cam(magnitude=20): (rand(3) - 0.5) * 20 per angle
            r_change = ref_euler2SO3_left(*rng.uniform(-10, 10, 3))
        t_ref, q_ref = ref_rotate_cam_pose(tf, qf, r_change)
        t, q = conventions.urso_to_internal(tf, qf)
        _, t_new, q_new, h = rotate_camera(np.zeros((4, 4, 3), np.uint8), t, q, k, F @ r_change @ F)
        points = rng.uniform(-4, 4, (30, 3))
        ref = ref_project(points @ F, q_ref, t_ref, k_ref)
        diffs.append(np.abs(conventions.project_points(points, t_new, q_new, k) - ref).max())
        # Written back, the labels are UrsoNet's (up to the sign of q).
        tw, qw = conventions.internal_to_urso(t_new, q_new)
        assert np.allclose(tw, t_ref, atol=1e-9)
        angles.append(conventions.quaternion_angle_deg(qw, q_ref))
        # The warp is UrsoNet's M = K R_change K^-1 (with its negative fy).
        m = k_ref @ r_change @ np.linalg.inv(k_ref)
        assert np.allclose(h / h[2, 2], m / m[2, 2], atol=1e-9)
        # The old reading (Hamilton q, y mirror) rotated the same way, against UrsoNet's label.
        t_o, q_o = tf * [1, -1, 1], conventions.canonical_quaternion(qf * [-1, 1, -1, 1])
        _, _, q_on, _ = rotate_camera(np.zeros((4, 4, 3), np.uint8), t_o, q_o, k, F @ r_change @ F)
        old_angles.append(
            conventions.quaternion_angle_deg(conventions.canonical_quaternion(q_on * [-1, 1, -1, 1]), q_ref)
        )
    print(
        f"{kind}: our augmented labels vs UrsoNet's: max {max(diffs):.3g} px, mean {np.mean(diffs):.3g} px, "
        f"max {max(angles):.2g} deg; the old reading was off by a mean of {np.mean(old_angles):.1f} deg"
    )
    assert max(diffs) < 1e-6 and max(angles) < 1e-5
    assert np.mean(old_angles) > 5


def test_warped_dots_land_where_ursonet_projects_the_new_label():
    """Pixels: dots drawn at UrsoNet's projection of a file label, warped by our augmentation,
    land where UrsoNet projects rotate_cam's new label."""
    size, scale = (320, 240), 0.25
    k_ref = ref_camera(scale)
    k = conventions.scale_camera_matrix(_ours_k(), (1280, 960), size)
    # The half-pixel shift of the scaled principal point is a constant: compare in our pixels.
    shift = k[:2, 2] - k_ref[:2, 2]
    qf = np.array([0.3, -0.5, 0.2, 0.787])
    qf /= np.linalg.norm(qf)
    tf = np.array([0.5, 0.4, 20.0])
    r_change = ref_euler2SO3_left(6, -8, 9)
    points = np.array([[x, y, z] for x in (-3, 0, 3) for y in (-2.5, 2.5) for z in (-1.5, 1.5)], float)
    uv = ref_project(points @ F, qf, tf, k_ref) + shift
    img = np.zeros((size[1], size[0], 3), np.float32)
    for u, v in np.round(uv).astype(int):
        img[v - 1 : v + 2, u - 1 : u + 2] = 1.0
    t, q = conventions.urso_to_internal(tf, qf)
    warped, _, _, h = rotate_camera(img, t, q, k, F @ r_change @ F)
    t_ref, q_ref = ref_rotate_cam_pose(tf, qf, r_change)
    target = ref_project(points @ F, q_ref, t_ref, k_ref) + shift
    checked = 0
    for p_old, p_new in zip(np.round(uv), target, strict=True):
        hp = h @ [p_old[0], p_old[1], 1.0]
        hp = hp[:2] / hp[2]
        if not (6 <= hp[0] < size[0] - 6 and 6 <= hp[1] < size[1] - 6):
            continue
        u0, v0 = np.round(hp).astype(int)
        win = warped[v0 - 4 : v0 + 5, u0 - 4 : u0 + 5, 0]
        ys, xs = np.nonzero(win > 0.05)
        w = win[ys, xs]
        centroid = np.array([(xs * w).sum() / w.sum() + u0 - 4, (ys * w).sum() / w.sum() + v0 - 4])
        assert np.linalg.norm(centroid - p_new) < 1.0  # the dot was drawn at the rounded point
        checked += 1
    assert checked >= 8


def test_renderer_writes_what_ursonet_draws_on_the_image(tmp_path):
    """The mesh projected UrsoNet's way from the rendered gt.csv (and its camera.json, fy negated as
    urso.Camera has it) covers the spacecraft the renderer drew: silhouette IoU."""
    size = (160, 120)
    root = render_dataset(tmp_path / "r", 6, size=size, seed=3, workers=1, progress=False, depth_range=(8, 14))
    cam = json.loads((root / "camera.json").read_text())
    k_ref = np.array([[cam["fx"], 0, cam["cx"]], [0, -cam["fy"], cam["cy"]], [0, 0, 1]])
    with open(root / "gt.csv") as f:
        rows = [[float(v) for v in r] for r in list(csv.reader(f))[1:]]
    k = conventions.urso_camera_matrix(size)
    ious, old_ious = [], []
    for i, row in enumerate(rows):
        rng = np.random.default_rng(render_mod.image_seed(3, i, "easy"))
        mask = render_mod.render_image(rng, k, size, with_mask=True, depth_range=(8, 14)).mask
        # The renderer's level of detail for this distance (render.LOD_PIXELS).
        coarse = k[0, 0] * 7.4 / row[2] < render_mod.LOD_PIXELS
        tris = soyuz_mesh(render_mod.LOD_SEGMENTS).triangles if coarse else soyuz_mesh().triangles
        for q_used, store in ((np.array(row[3:]), ious), (np.array(row[3:]) * [-1, -1, -1, 1], old_ious)):
            uv = ref_project(tris.reshape(-1, 3) @ F, q_used / np.linalg.norm(q_used), row[:3], k_ref)
            drawn = np.zeros(size[::-1], np.uint8)
            for tri in np.round(uv.reshape(-1, 3, 2) * 16).astype(np.int32):
                cv2.fillConvexPoly(drawn, tri, 255, cv2.LINE_8, 4)
            drawn = drawn > 0
            store.append((drawn & mask).sum() / max(1, (drawn | mask).sum()))
    print(
        f"renderer vs UrsoNet's projection of its gt.csv: silhouette IoU min {min(ious):.3f}; "
        f"with the transposed rotation {np.mean(old_ious):.3f}"
    )
    assert min(ious) > 0.97
    assert np.mean(old_ious) < 0.9
