"""`pepso export` of a KeypointPoseNet: the heatmap network in ONNX equal to torch, and the decoding and
PnP after it in numpy/OpenCV (KeypointOnnxPoseEstimator) giving the pose back from exact heatmaps.

The batches are made here: body points projected with the pinhole formula of the package's
convention (``u = fx x/z + cx``, ``v = fy y/z + cy``, ``p_cam = R p + t``), the identity rotation."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from optional_extras import import_extra
from pepso_lightning import cli
from pepso_lightning.pose import KeypointPoseNet
from pepso_lightning.pose.heatmaps import gaussian_heatmaps
from support import quiet_trainer

onnx = import_extra("onnx")  # missing: skipped, or a failure in CI (tests/optional_extras.py)
ort = import_extra("onnxruntime")

from pepso_lightning.runs.keypoint_export import KeypointOnnxPoseEstimator  # noqa: E402

SIZE = (64, 48)
K = np.array([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]])
BODY = np.array([[2.0, 0, 0], [-1.5, 1.8, 0.2], [-1.5, -1.8, 0.2], [-1.8, 0, 0.8], [0.6, 0.8, 0.8], [0.6, -0.8, -0.8]])


def project(t: np.ndarray) -> np.ndarray:
    cam = BODY + t  # the identity rotation
    return np.stack([K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2], K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]], axis=1)


def samples(n: int) -> list[dict]:
    out = []
    for i in range(n):
        t = np.array([0.3 * i - 0.5, 0.2, 12.0 + i])
        out.append(
            {
                "image": torch.rand(3, SIZE[1], SIZE[0], generator=torch.Generator().manual_seed(i)),
                "keypoints": torch.tensor(project(t), dtype=torch.float32),
                "keypoint_visible": torch.ones(len(BODY), dtype=torch.bool),
                "keypoints_3d": torch.tensor(BODY, dtype=torch.float32),
                "camera_matrix": torch.tensor(K, dtype=torch.float32),
                "position": torch.tensor(t, dtype=torch.float32),
                "quaternion": torch.tensor([0.0, 0.0, 0.0, 1.0]),
            }
        )
    return out


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("keypoint_export")
    torch.manual_seed(0)
    model = KeypointPoseNet(
        num_keypoints=len(BODY), backbone="resnet18_half", image_size=SIZE, head_channels=8, heatmap_stride=8
    )
    trainer = quiet_trainer(max_epochs=1, limit_val_batches=0)
    trainer.fit(model, DataLoader(samples(4), batch_size=2))
    path = root / "keypoints.ckpt"
    trainer.save_checkpoint(path)
    return path


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    """The checkpoint exported once by ``pepso export`` (about 10 s), and what it printed."""
    out = tmp_path_factory.mktemp("deploy") / "keypoints.onnx"
    capture = io.StringIO()
    with contextlib.redirect_stdout(capture):
        assert cli.main(["export", str(checkpoint), "--out", str(out)]) == 0
    return out, capture.getvalue()


def test_the_heatmap_network_runs_in_onnxruntime_equal_to_torch(checkpoint, exported):
    out, printed = exported
    assert "heatmaps differ by at most" in printed and "decoded keypoints by" in printed
    meta = {p.key: p.value for p in onnx.load(out).metadata_props}
    assert meta["model"] == "KeypointPoseNet" and meta["heatmap_stride"] == "8" and meta["slack"] == "neutral (0)"
    np.testing.assert_allclose(json.loads(meta["keypoints_3d"]), BODY, atol=1e-6)  # learnt from the batches
    model = KeypointPoseNet.load_from_checkpoint(checkpoint, weights=None, map_location="cpu").eval()
    images = torch.rand(5, 3, SIZE[1], SIZE[0], generator=torch.Generator().manual_seed(9))  # another batch size
    estimator = KeypointOnnxPoseEstimator(out)
    maps = estimator.heatmaps(images.numpy())
    with torch.no_grad():
        np.testing.assert_allclose(maps, model(images).numpy(), atol=1e-4, rtol=0)
    result = estimator(images.numpy(), K)
    torch_pose = model.predict_pose(images, torch.tensor(K).expand(5, 3, 3))
    np.testing.assert_allclose(result["keypoints"], torch_pose["keypoints"].numpy(), atol=1e-3)
    assert [p.found for p in result["poses"]] == torch_pose["pose_found"].tolist()
    assert not list(out.parent.glob(".*.tmp"))  # the temp file was renamed


def test_the_numpy_opencv_stage_gives_the_pose_back_from_exact_heatmaps(exported):
    estimator = KeypointOnnxPoseEstimator(exported[0])
    batch = samples(3)
    keypoints = torch.stack([s["keypoints"] for s in batch])
    maps = gaussian_heatmaps(keypoints, torch.ones(3, len(BODY), dtype=torch.bool), (8, 6), 8, 1.5).numpy()
    decoded, confidence, poses = estimator.poses(maps, K)
    np.testing.assert_allclose(decoded, keypoints.numpy(), atol=0.05)
    for pose, sample in zip(poses, batch, strict=True):
        assert pose.found
        np.testing.assert_allclose(pose.position, sample["position"].numpy(), atol=0.05)
        assert abs(pose.quaternion[3]) > np.cos(np.radians(0.5) / 2)  # within 0.5 deg of the identity


def test_an_onnx_file_of_another_model_is_refused(tmp_path):
    graph = onnx.helper.make_graph(
        [onnx.helper.make_node("Identity", ["image"], ["out"])],
        "g",
        [onnx.helper.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1])],
        [onnx.helper.make_tensor_value_info("out", onnx.TensorProto.FLOAT, [1])],
    )
    path = tmp_path / "other.onnx"
    onnx.save(onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 18)]), str(path))
    with pytest.raises(Exception, match="not an export of a KeypointPoseNet"):
        KeypointOnnxPoseEstimator(path)


def test_the_estimator_takes_its_pnp_settings_confidences_and_distortion(exported, tmp_path):
    batch = samples(2)
    keypoints = torch.stack([s["keypoints"] for s in batch])
    maps = gaussian_heatmaps(keypoints, torch.ones(2, len(BODY), dtype=torch.bool), (8, 6), 8, 1.5).numpy()
    maps[0, 2] *= 0.05  # frame 0, keypoint 2: a peak below min_keypoint_confidence 0.1
    estimator = KeypointOnnxPoseEstimator(exported[0])
    unsure, sure = estimator.poses(maps, K)[2]
    assert not unsure.found and "5 of 6 keypoints confident" in unsure.reason and sure.found
    # The settings come from the file's metadata: min_keypoints=5 there poses frame 0 too.
    model = onnx.load(exported[0])
    for prop in model.metadata_props:
        prop.value = {"min_keypoints": "5", "pnp_reprojection_px": "2.5"}.get(prop.key, prop.value)
    onnx.save(model, str(tmp_path / "five.onnx"))
    five = KeypointOnnxPoseEstimator(tmp_path / "five.onnx")
    assert (five.settings.min_keypoints, five.settings.reprojection_px) == (5, 2.5)
    assert five.settings.fallback_reprojection_px is None
    # The fallback threshold comes from the metadata too; a file written before it existed has none.
    for prop in model.metadata_props:
        prop.value = {"pnp_fallback_reprojection_px": "6.5"}.get(prop.key, prop.value)
    onnx.save(model, str(tmp_path / "fallback.onnx"))
    assert KeypointOnnxPoseEstimator(tmp_path / "fallback.onnx").settings.fallback_reprojection_px == 6.5
    kept = [prop for prop in model.metadata_props if prop.key != "pnp_fallback_reprojection_px"]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    onnx.save(model, str(tmp_path / "older.onnx"))
    assert KeypointOnnxPoseEstimator(tmp_path / "older.onnx").settings.fallback_reprojection_px is None
    assert five.poses(maps, K)[2][0].found
    # Distorted keypoints (k1 = 3: x'' = x' (1 + k1 r^2), OpenCV's model) give the pose with the distortion.
    dist = np.array([3.0, 0.0, 0.0, 0.0, 0.0])
    t = batch[1]["position"].numpy().astype(np.float64)
    cam = BODY + t
    x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    radial = 1 + 3.0 * (x * x + y * y)
    uv = np.stack([K[0, 0] * x * radial + K[0, 2], K[1, 1] * y * radial + K[1, 2]], axis=1)
    distorted = gaussian_heatmaps(
        torch.tensor(uv[None], dtype=torch.float32), torch.ones(1, 6, dtype=torch.bool), (8, 6), 8, 1.5
    )
    pose = estimator.poses(distorted.numpy(), K, dist)[2][0]
    assert pose.found and np.abs(pose.position - t).max() < 0.05
