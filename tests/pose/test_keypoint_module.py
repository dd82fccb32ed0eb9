"""KeypointPoseNet (pose/keypoint_module.py): a real fit with PSOSlackCallback, the slack couplings,
decoding + PnP on exact heatmaps, prediction of frames without a pose, and its arguments.

The batches are made here, independently of the data package: known body points projected with
the pinhole formula of the package's convention (``p_cam = R p + t``, ``u = fx x/z + cx``,
``v = fy y/z + cy``; R from an axis and angle by Rodrigues' formula, its quaternion
``(a sin(theta/2), cos(theta/2))``), and images with a bright disc at each keypoint.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from pepso_lightning import PSOSlackCallback
from pepso_lightning.errors import InputError
from pepso_lightning.pose.heatmaps import gaussian_heatmaps
from pepso_lightning.pose.keypoint_module import KeypointPoseNet
from pepso_lightning.pose.pnp import PnPSettings
from support import quiet_trainer

SIZE = 64
K_MATRIX = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 31.5], [0.0, 0.0, 1.0]])
BODY = np.array(
    [
        [3.0, 0, 0],
        [-2.0, 2.5, 0.2],
        [-2.0, -2.5, 0.2],
        [-2.5, 0, 1.0],
        [0.8, 1.0, 1.0],
        [0.8, -1.0, -1.0],
        [0.3, 1.1, -0.9],
        [-0.8, -0.9, 1.1],
    ]
)
TINY = dict(num_keypoints=len(BODY), backbone="mobilenet_v3_small", image_size=(SIZE, SIZE), head_channels=16, lr=1e-3)


def rodrigues(axis: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation = np.eye(3) + math.sin(theta) * a + (1 - math.cos(theta)) * a @ a
    return rotation, np.array([*(axis * math.sin(theta / 2)), math.cos(theta / 2)])


class ProjectedPoints(Dataset):
    """Samples of random poses of :data:`BODY` 12-18 m away, each keypoint a bright disc."""

    def __init__(self, n: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.samples = []
        for index in range(n):
            axis = rng.normal(size=3)
            rotation, quaternion = rodrigues(axis / np.linalg.norm(axis), rng.uniform(0, 0.6))
            t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(12, 18)])
            cam = BODY @ rotation.T + t
            uv = np.stack(
                [
                    K_MATRIX[0, 0] * cam[:, 0] / cam[:, 2] + K_MATRIX[0, 2],
                    K_MATRIX[1, 1] * cam[:, 1] / cam[:, 2] + K_MATRIX[1, 2],
                ],
                1,
            )
            image = np.full((SIZE, SIZE, 3), 40, np.uint8)
            for u, v in uv:
                cv2.circle(image, (round(u), round(v)), 2, (230, 230, 230), -1)
            inside = (uv >= -0.5).all(1) & (uv < SIZE - 0.5).all(1)
            self.samples.append(
                {
                    "image": torch.from_numpy(image).permute(2, 0, 1).float() / 255.0,
                    "keypoints": torch.tensor(uv, dtype=torch.float32),
                    "keypoint_visible": torch.from_numpy(inside),
                    "keypoints_3d": torch.tensor(BODY, dtype=torch.float32),
                    "camera_matrix": torch.tensor(K_MATRIX, dtype=torch.float32),
                    "dist_coeffs": torch.zeros(5),
                    "position": torch.tensor(t, dtype=torch.float32),
                    "quaternion": torch.tensor(quaternion, dtype=torch.float32),
                    "sample_id": str(index),
                }
            )

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        return dict(self.samples[index])


def loader(n: int = 8, seed: int = 0, batch_size: int = 4) -> DataLoader:
    return DataLoader(ProjectedPoints(n, seed), batch_size=batch_size, shuffle=False)


def batch(n: int = 4, seed: int = 0) -> dict:
    return next(iter(loader(n, seed, n)))


class SeenInputs:
    """Records what the heatmap network is given and the slack the batch held, per training step."""

    def __init__(self, model: KeypointPoseNet) -> None:
        self.images: list[torch.Tensor] = []
        self.batches: list[tuple[torch.Tensor, torch.Tensor]] = []
        model.net.register_forward_pre_hook(self._record)
        original = model.training_step

        def training_step(batch, batch_idx):
            self.batches.append((batch["image"].clone(), batch["pso_slack"].clone()))
            return original(batch, batch_idx)

        model.training_step = training_step  # type: ignore[method-assign]

    def _record(self, net: torch.nn.Module, args: tuple) -> None:
        if net.training:  # training steps only, not validation
            self.images.append(args[0].detach().clone())


def test_a_real_fit_with_the_pso_callback_passes_the_slack_to_the_network(tmp_path):
    torch.manual_seed(0)
    model = KeypointPoseNet(**TINY, slack_mode="pixel_offset")
    seen = SeenInputs(model)
    pso = PSOSlackCallback(seed=3)
    trainer = quiet_trainer([pso], max_epochs=2, default_root_dir=tmp_path)
    trainer.fit(model, loader(8, 0), loader(4, 1))
    assert trainer.state.finished and len(seen.batches) == 4
    for (image, slack), net_input in zip(seen.batches, seen.images, strict=True):
        assert slack.abs().max() > 0.1  # the swarm's values, not zeros
        expected = (image + slack.view(-1, 1, 1, 1) / 255.0).clamp(0, 1)
        torch.testing.assert_close(net_input, expected)  # the pixel offset reached the network's input
    history = pso.history()
    assert history["positions"].shape[0] == 2 and torch.isfinite(history["fitness"]).all()
    metrics = trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"]) and torch.isfinite(metrics["val/loss"])
    assert "val/pose_found_rate" in metrics and "val/esa_score" in metrics and "val/keypoint_error_px" in metrics
    # The body points came with the batches and are now the model's (saved in its checkpoints).
    torch.testing.assert_close(model.keypoints_3d, torch.tensor(BODY, dtype=torch.float64))


def test_the_head_reads_the_slack_in_input_mode_and_eval_is_neutral():
    torch.manual_seed(0)
    model = KeypointPoseNet(**TINY, slack_mode="input", slack_scale=1.0).eval()
    image = batch()["image"]
    plain = model(image)
    torch.testing.assert_close(model(image, torch.zeros(4)), plain)  # zeros = no slack
    assert (model(image, torch.full((4,), 5.0)) - plain).abs().max() > 1e-4
    b = {**batch(), "pso_slack": torch.full((4,), 5.0)}
    assert model.batch_slack(b, "val") is None and model.batch_slack(b, "train") is not None
    assert KeypointPoseNet(**TINY, eval_slack="batch").batch_slack(b, "val") is not None
    assert KeypointPoseNet(**TINY, slack_mode="none").slack_key is None
    assert KeypointPoseNet(**TINY, slack_key="other").slack_key == "other"


def test_loss_weight_mode_weights_the_per_sample_heatmap_losses():
    torch.manual_seed(0)
    model = KeypointPoseNet(**TINY, slack_mode="loss_weight", slack_temperature=10.0).eval()
    b = batch()
    slack = torch.tensor([20.0, -20.0, 0.0, 5.0])
    with torch.no_grad():
        losses, (heatmaps, _) = model.compute_losses(b, slack)  # (heatmaps, no hypothesis head)
        target = gaussian_heatmaps(b["keypoints"], b["keypoint_visible"], (16, 16), 4, model.hparams.heatmap_sigma)
    per_keypoint = ((heatmaps - target) ** 2).mean(dim=(2, 3))
    visible = b["keypoint_visible"].float()
    per_sample = (per_keypoint * visible).sum(1) / visible.sum(1)
    weights = 4 * torch.softmax(slack / 10.0, dim=0)  # B * softmax(slack / T), the URSONet coupling
    torch.testing.assert_close(losses["loss"], (weights * per_sample).mean())
    assert not torch.allclose(losses["loss"], per_sample.mean())


def test_exact_heatmaps_decode_and_solve_to_the_true_pose():
    model = KeypointPoseNet(**TINY, heatmap_sigma=1.5, min_keypoints=6)
    b = batch(4, seed=5)
    maps = gaussian_heatmaps(b["keypoints"], b["keypoint_visible"], model.net.heatmap_size, 4, 1.5)
    pose = model.solve_poses(maps, b["camera_matrix"], torch.tensor(BODY, dtype=torch.float64), b["dist_coeffs"])
    assert pose["pose_found"].all()
    assert (pose["keypoints"] - b["keypoints"]).norm(dim=-1)[b["keypoint_visible"]].max() < 0.05
    assert (pose["position"] - b["position"]).norm(dim=-1).max() < 0.05
    dots = (pose["quaternion"].double() * b["quaternion"].double()).sum(-1).abs().clamp(max=1)
    assert torch.rad2deg(2 * torch.acos(dots)).max() < 0.5


def test_frames_without_confident_keypoints_are_reported_with_nan_poses():
    torch.manual_seed(0)
    model = KeypointPoseNet(**TINY, min_keypoint_confidence=2.0).eval()  # no heatmap peak reaches 2
    out = model.predict_step(batch(), 0)
    assert set(out) == {"keypoints", "keypoint_confidence", "position", "quaternion", "pose_found", "sample_id"}
    assert not out["pose_found"].any() and torch.isnan(out["position"]).all() and torch.isnan(out["quaternion"]).all()
    assert out["keypoints"].shape == (4, len(BODY), 2) and out["sample_id"] == ["0", "1", "2", "3"]


def test_the_body_points_are_the_models_own_for_unlabelled_images():
    model = KeypointPoseNet(**TINY, keypoints_3d=BODY.tolist()).eval()
    b = batch()
    unlabelled = {"image": b["image"], "camera_matrix": b["camera_matrix"]}
    assert model.predict_step(unlabelled, 0)["position"].shape == (4, 3)
    with pytest.raises(ValueError, match="KeypointPoseNet has no body points: pass keypoints_3d="):
        KeypointPoseNet(**TINY).eval().predict_step(unlabelled, 0)


def test_a_batch_without_keypoints_names_what_to_pass():
    model = KeypointPoseNet(**TINY)
    b = batch()
    with pytest.raises(KeyError, match=r"lacks key\(s\) \['keypoints', 'keypoint_visible'\].*keypoints=True"):
        model.compute_losses({"image": b["image"]}, None)


def test_data_with_another_number_of_keypoints_is_refused_by_name():
    # 8 data points into num_keypoints=4: a plain reshape would make [8, 4, 3] of a [4, 8, 3] batch.
    model = KeypointPoseNet(**{**TINY, "num_keypoints": 4}).eval()
    b = batch()
    message = r"num_keypoints=4\) got batches whose '{}' has 8 keypoints; set num_keypoints=8"
    with pytest.raises(ValueError, match=message.format("keypoints")):
        model.compute_losses(b, None)
    with pytest.raises(ValueError, match=message.format("keypoints_3d")):
        model.predict_step({k: b[k] for k in ("image", "camera_matrix", "keypoints_3d")}, 0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(heatmap_stride=16), r"heatmap_stride must be one of \(4, 8\)"),
        (dict(num_keypoints=3), "num_keypoints must be an integer >= 4"),
        (dict(slack_mode="other"), "slack_mode must be one of"),
        (dict(backbone="vgg"), "backbone must be one of"),
        (dict(heatmap_sigma=0.0), "heatmap_sigma must be > 0"),
        (dict(keypoints_3d=[[0.0, 0.0, 0.0]]), r"keypoints_3d must be None or \[num_keypoints, 3\] = \[8, 3\]"),
        (dict(min_keypoints=2), "min_keypoints must be an integer >= 4"),
        (dict(lr_scheduler="step"), "lr_scheduler must be one of"),
        (
            dict(pnp_reprojection_px=3.0, pnp_fallback_reprojection_px=3.0),
            r"pnp_fallback_reprojection_px must be None or a number of pixels > pnp_reprojection_px = 3.0, got 3.0",
        ),
        (dict(pnp_fallback_reprojection_px=True), "pnp_fallback_reprojection_px must be None or a number"),
    ],
)
def test_bad_arguments_are_named(change, message):
    with pytest.raises(ValueError, match=message):
        KeypointPoseNet(**{**TINY, **change})


def test_a_scoring_rule_is_logged_beside_the_esa_score():
    model = KeypointPoseNet(**TINY, score="spec2021")
    assert "val/spec2021_score" in model.val_metrics.keys(keep_base=False)
    assert "test/esa_score" in model.test_metrics.keys(keep_base=False)
    assert "val/spec2021_score" not in KeypointPoseNet(**TINY).val_metrics.keys(keep_base=False)
    with pytest.raises(ValueError, match="score"):
        KeypointPoseNet(**TINY, score="spec2099")


def test_stride_8_and_a_size_off_the_backbone_grid():
    model = KeypointPoseNet(**{**TINY, "image_size": (72, 40)}, heatmap_stride=8)
    assert model(torch.rand(2, 3, 40, 72)).shape == (2, len(BODY), 5, 9)


def test_the_pnp_settings_and_the_export_metadata_are_the_arguments_given():
    model = KeypointPoseNet(
        **TINY, min_keypoint_confidence=0.3, min_keypoints=5, pnp_reprojection_px=3.5, keypoints_3d=BODY.tolist()
    )
    assert model.pnp_settings == PnPSettings(min_confidence=0.3, min_keypoints=5, reprojection_px=3.5)
    meta = model.export_metadata()
    assert (meta["min_keypoint_confidence"], meta["min_keypoints"], meta["pnp_reprojection_px"]) == ("0.3", "5", "3.5")
    assert meta["pnp_fallback_reprojection_px"] == "None"
    assert json.loads(meta["keypoints_3d"]) == BODY.tolist()
    wider = KeypointPoseNet(**TINY, pnp_reprojection_px=3.5, pnp_fallback_reprojection_px=8, keypoints_3d=BODY.tolist())
    assert wider.pnp_settings == PnPSettings(reprojection_px=3.5, fallback_reprojection_px=8.0)
    assert wider.export_metadata()["pnp_fallback_reprojection_px"] == "8.0"


def test_the_loss_targets_are_gaussians_of_heatmap_sigma_cells():
    # Hand: the keypoint at pixel u sits at cell (u + 0.5) / 4 - 0.5; its target exp(-d^2 / (2 sigma^2)).
    model = KeypointPoseNet(**TINY, heatmap_sigma=1.0)
    b = batch()
    cells = (b["keypoints"].double() + 0.5) / 4 - 0.5
    grid = torch.arange(16, dtype=torch.float64)
    d2 = (grid.view(1, 1, 1, -1) - cells[..., 0, None, None]) ** 2 + (
        grid.view(1, 1, -1, 1) - cells[..., 1, None, None]
    ) ** 2

    def losses_of(sigma: float) -> float:
        maps = torch.exp(-d2 / (2 * sigma**2)) * b["keypoint_visible"][..., None, None]
        model.forward = lambda image, slack=None: maps.float()  # type: ignore[method-assign]
        return float(model.compute_losses(b, None)[0]["loss"])

    assert losses_of(1.0) < 1e-12
    assert losses_of(2.0) > 1e-3  # the test can tell sigma 2 (the default) from 1


def test_the_pose_metrics_use_the_batchs_distortion_and_only_the_frames_with_a_pose():
    model = KeypointPoseNet(**TINY, heatmap_sigma=1.5, min_keypoints=6)
    b = batch(4, seed=5)
    dist = torch.tensor([3.0, 0.0, 0.0, 0.0, 0.0])  # k1 only: x'' = x' (1 + k1 r^2) (OpenCV's model)
    rotations = [
        rodrigues(q[:3] / q[:3].norm(), 2 * math.atan2(q[:3].norm(), q[3]))[0] for q in b["quaternion"].double()
    ]
    uv = []
    for rotation, t in zip(rotations, b["position"].double().numpy(), strict=True):
        cam = BODY @ rotation.T + t
        x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        radial = 1 + 3.0 * (x * x + y * y)
        uv.append(np.stack([60.0 * x * radial + 31.5, 60.0 * y * radial + 31.5], 1))
    b["keypoints"] = torch.tensor(np.stack(uv), dtype=torch.float32)
    b["keypoint_visible"] = torch.ones(4, len(BODY), dtype=torch.bool)
    b["dist_coeffs"] = dist.expand(4, 5)
    maps = gaussian_heatmaps(b["keypoints"], b["keypoint_visible"], model.net.heatmap_size, 4, 1.5)
    maps[1] = 0.0  # frame 1: no confident keypoint, no pose
    model.update_metrics(b, (maps, None), "val")  # compute_step's outputs: heatmaps, no hypothesis head
    pose_metrics, keypoint_metrics = (m.compute() for m in model.stage_metrics("val"))
    assert float(keypoint_metrics["val/pose_found_rate"]) == 0.75
    assert float(pose_metrics["val/position_error_m"]) < 0.05  # the three posed frames only
    assert float(pose_metrics["val/orientation_error_deg"]) < 0.5


# --- near symmetry: keypoint_symmetries ------------------------------------------------------------
#: A permutation of BODY's keypoints (1 <-> 2, 4 <-> 5): the model takes it as given.
SWAP = [0, 2, 1, 3, 5, 4, 6, 7]


def test_symmetries_add_a_hypothesis_head_and_bad_ones_are_named():
    assert KeypointPoseNet(**TINY).net.hypothesis_head is None
    model = KeypointPoseNet(**TINY, keypoint_symmetries=[SWAP])
    assert model.net.hypothesis_head.out_features == 2 and model.hypothesis_orders == [list(range(8)), SWAP]
    for bad in ([list(range(8))], [[0, 1, 1, 3, 4, 5, 6, 7]], [[1, 0]]):
        with pytest.raises(ValueError, match=r"keypoint_symmetries\[0\] must be a permutation of the 8 keypoints"):
            KeypointPoseNet(**TINY, keypoint_symmetries=bad)


def test_the_symmetric_loss_is_the_nearest_hypothesis_plus_the_heads_cross_entropy():
    model = KeypointPoseNet(**TINY, keypoint_symmetries=[SWAP], hypothesis_weight=0.5).eval()
    b = batch(2, seed=3)
    target = gaussian_heatmaps(b["keypoints"], b["keypoint_visible"], model.net.heatmap_size, 4, 2.0)
    # Frame 0 shows the truth, frame 1 the swapped hypothesis (map j holds target SWAP[j]): both losses 0.
    maps = torch.stack([target[0], target[1][SWAP]])
    logits = torch.tensor([[0.0, math.log(3.0)], [math.log(3.0), 0.0]])  # both heads wrong, p = 1/4
    model.net.forward_with_hypotheses = lambda image, slack=None: (maps, logits)  # type: ignore[method-assign]
    losses, (_, chosen) = model.compute_losses(b, None)
    # Cross-entropy -log(e^{l_y} / sum e^l): for the true hypothesis at 1 / (1 + 3), log 4 each.
    assert losses["loss"].item() == pytest.approx(0.5 * math.log(4.0), rel=1e-6)
    assert chosen.tolist() == [1, 0]  # what the head chose, for decoding


@pytest.mark.parametrize("order", [SWAP, [1, 2, 0, 3, 4, 5, 6, 7]])  # a swap and a 3-cycle (not its own inverse)
def test_decoding_puts_a_frames_keypoints_back_in_the_bodys_order_by_its_hypothesis(order):
    model = KeypointPoseNet(**TINY, heatmap_sigma=1.5, min_keypoints=6, keypoint_symmetries=[order])
    b = batch(4, seed=5)
    # Map j shows body keypoint order[j]: the maps of that hypothesis.
    maps = gaussian_heatmaps(b["keypoints"], b["keypoint_visible"], model.net.heatmap_size, 4, 1.5)[:, order]
    body = torch.tensor(BODY, dtype=torch.float64)
    right = model.solve_poses(maps, b["camera_matrix"], body, b["dist_coeffs"], torch.ones(4, dtype=torch.long))
    assert right["pose_found"].all() and right["hypothesis"].tolist() == [1, 1, 1, 1]
    assert (right["keypoints"] - b["keypoints"]).norm(dim=-1)[b["keypoint_visible"]].max() < 0.05
    assert (right["position"] - b["position"]).norm(dim=-1).max() < 0.05
    wrong = model.solve_poses(maps, b["camera_matrix"], body, b["dist_coeffs"], torch.zeros(4, dtype=torch.long))
    assert (wrong["keypoints"] - b["keypoints"]).norm(dim=-1)[b["keypoint_visible"]].max() > 1.0
    assert "hypothesis" not in model.solve_poses(maps, b["camera_matrix"], body, b["dist_coeffs"])  # none chosen


def test_a_model_with_symmetries_trains_its_head_and_refuses_the_onnx_export(tmp_path):
    torch.manual_seed(0)
    model = KeypointPoseNet(**TINY, keypoint_symmetries=[SWAP])
    before = model.net.hypothesis_head.weight.detach().clone()
    trainer = quiet_trainer([], max_epochs=1, default_root_dir=tmp_path)
    trainer.fit(model, loader(8, 0), loader(4, 1))
    assert trainer.state.finished and not torch.equal(before, model.net.hypothesis_head.weight)
    with pytest.raises(InputError, match="keypoint_symmetries cannot be exported to ONNX yet"):
        model.export_module()
