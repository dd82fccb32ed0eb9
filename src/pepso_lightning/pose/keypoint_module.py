"""KeypointPoseNet: keypoint heatmaps, then PnP, as a LightningModule of its own (a second model family).

The approach of the strongest SPEED+ entries (heatmaps of known body points, then a PnP solver; e.g.
SPNv2's heatmap head, Park and D'Amico 2023): a :class:`~.keypoint_network.HeatmapNet` predicts one
heatmap per keypoint (:mod:`.heatmaps`: Gaussian targets, sub-pixel decoding) and
:func:`~.pnp.solve_pnp` turns the decoded keypoints into a pose with the camera's intrinsics and
distortion. Frames with too few confident keypoints get no pose: they are counted
(``<stage>/pose_found_rate``) and left out of the pose metrics, which are otherwise URSONet's
(:func:`~.metrics.pose_metric_collection`: position and orientation errors, ESA score, ...).

Batches are dicts (the data package's keypoint batches): ``image`` [B, 3, H, W] in [0, 1],
``keypoints`` [B, K, 2] pixels of the image as served, ``keypoint_visible`` [B, K] bool,
``keypoints_3d`` [B, K, 3] body-frame metres, ``camera_matrix`` [B, 3, 3], optional ``dist_coeffs``
[B, D], and for scoring ``position`` [B, 3] and ``quaternion`` [B, 4]. Training needs the image and
the keypoints only. The model keeps the body points it was trained with (a buffer saved in its
checkpoints, or ``keypoints_3d=``), so that prediction on unlabelled images needs no keypoint file.

PE-PSO: the slack ``batch[slack_key]`` [B] enters through the same couplings as URSONet's
(:mod:`.slack_modes`): ``"input"`` (one extra constant feature map of the head), ``"loss_weight"``,
``"pixel_offset"`` and ``"none"``; ``slack_key`` declares the key, so ``PSOSlackCallback()`` works
unchanged (its default fitness is the training ``loss``, the heatmap loss). ``eval_slack`` as URSONet's.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_info
from torch import Tensor
from torchmetrics import MetricCollection

from pepso_lightning.batch_keys import SLACK_KEY
from pepso_lightning.errors import InputError, check_choice, check_positive, invalid_argument
from pepso_lightning.pose.base import PoseModel, check_slack_arguments
from pepso_lightning.pose.heatmaps import (
    check_symmetry_permutation,
    decode_heatmaps,
    gaussian_heatmaps,
    heatmap_loss,
    symmetric_heatmap_loss,
)
from pepso_lightning.pose.keypoint_metrics import KeypointError, PoseFoundRate
from pepso_lightning.pose.keypoint_network import HEATMAP_STRIDES, HeatmapNet
from pepso_lightning.pose.losses import weighted_mean
from pepso_lightning.pose.metrics import check_score_rule, pose_metric_collection
from pepso_lightning.pose.network import BACKBONES
from pepso_lightning.pose.pnp import PnPSettings, is_fallback_threshold, solve_pnp_batch
from pepso_lightning.pose.slack_modes import SLACK_COUPLINGS
from pepso_lightning.pose.weights import load_backbone_weights

__all__ = ["KeypointPoseNet"]

_LOSS_NAMES = ("loss",)
_KEYPOINT_KEYS = ("image", "keypoints", "keypoint_visible")


def _check_arguments(a: Mapping[str, Any]) -> None:
    """Raises a ValueError naming the first bad argument of :class:`KeypointPoseNet` (``a``: its
    arguments) and what was expected."""
    if a["score"] is not None:
        check_score_rule(a["score"])
    check_choice("backbone", a["backbone"], BACKBONES)
    check_choice("heatmap_stride", a["heatmap_stride"], HEATMAP_STRIDES)
    check_slack_arguments(a["slack_mode"], a["slack_key"], a["eval_slack"])
    check_choice("lr_scheduler", a["lr_scheduler"], ("none", "cosine"))
    k = a["num_keypoints"]
    if isinstance(k, bool) or not isinstance(k, int) or k < 4:
        raise invalid_argument("num_keypoints", "an integer >= 4 (PnP needs 4 points)", k)
    for name in ("heatmap_sigma", "lr", "slack_temperature"):
        check_positive(name, a[name])
    check_positive("weight_decay", a["weight_decay"], allow_zero=True)
    check_positive("hypothesis_weight", a["hypothesis_weight"], allow_zero=True)
    for i, permutation in enumerate(a["keypoint_symmetries"] or ()):
        check_symmetry_permutation(f"keypoint_symmetries[{i}]", permutation, k)
    fallback = a["pnp_fallback_reprojection_px"]
    if not is_fallback_threshold(fallback, a["pnp_reprojection_px"]):
        raise invalid_argument(
            "pnp_fallback_reprojection_px",
            f"None or a number of pixels > pnp_reprojection_px = {a['pnp_reprojection_px']!r}",
            fallback,
        )
    points = a["keypoints_3d"]
    if points is not None and np.asarray(points, dtype=np.float64).shape != (k, 3):
        raise ValueError(
            f"keypoints_3d must be None or [num_keypoints, 3] = [{k}, 3] metres, got shape {np.asarray(points).shape}"
        )


def _pnp_settings(a: Mapping[str, Any]) -> PnPSettings:
    """The :class:`~.pnp.PnPSettings` of :class:`KeypointPoseNet`'s arguments ``a`` (checked before)."""
    fallback = a["pnp_fallback_reprojection_px"]
    return PnPSettings(
        a["min_keypoint_confidence"],
        a["min_keypoints"],
        a["pnp_reprojection_px"],
        fallback_reprojection_px=None if fallback is None else float(fallback),
    )


def _keypoint_metric_collection(prefix: str) -> MetricCollection:
    """``<prefix>keypoint_error_px`` and ``<prefix>pose_found_rate``; update with ``keypoints_pred=,
    keypoints_true=, visible=, found=``."""
    return MetricCollection({"keypoint_error_px": KeypointError(), "pose_found_rate": PoseFoundRate()}, prefix=prefix)


class KeypointPoseNet(PoseModel):
    """Keypoint heatmaps and PnP (see the module docstring), with PE-PSO slack support.

    Args:
        num_keypoints: K, the body points the data's keypoints are of.
        backbone: ``resnet18|34|50|101``, ``mobilenet_v3_small`` or ``resnet18_half``.
        weights: the backbone's initial weights, as URSONet's: ``None``, a torchvision weight name,
            a COCO detection weight name for resnet50 (``"MaskRCNN_ResNet50_FPN_Weights.COCO_V1"``)
            or a checkpoint/state-dict path.
        image_size: ``(width, height)`` of the images served.
        heatmap_stride: pixels per heatmap cell, 4 or 8.
        head_channels: channels of the deconvolution head.
        heatmap_sigma: the target Gaussians' standard deviation, heatmap cells (Simple Baselines: 2;
            too narrow for the heatmap size keeps the loss on its all-zero plateau, see the demo's 3).
        min_keypoint_confidence: keypoints whose heatmap peak is below this are left out of PnP.
        min_keypoints: a frame with fewer confident keypoints (or RANSAC inliers) gets no pose.
        pnp_reprojection_px: RANSAC's inlier threshold, pixels of the served image.
        pnp_fallback_reprojection_px: None, or a wider threshold (pixels, > ``pnp_reprojection_px``)
            RANSAC tries once more on a frame that kept fewer than ``min_keypoints`` inliers (see
            :mod:`.pnp`).
        keypoints_3d: the body points ``[K, 3]`` (metres, the package's body frame); None: taken from
            the first training batch that carries ``keypoints_3d`` (and saved in checkpoints).
        slack_mode, slack_key, slack_scale, slack_temperature, eval_slack: as URSONet's.
        lr, weight_decay: Adam's settings (Simple Baselines: Adam, 1e-3).
        lr_scheduler: ``"none"`` or ``"cosine"`` (per epoch over ``trainer.max_epochs``).
        speed_plus_thresholds: apply the SPEED+ zeroing in the logged ESA score.
        score: None or one of the field's scoring rules, also logged under its own name (as URSONet's).
        log_train_metrics: also solve PnP on training batches and log their pose metrics.
        keypoint_symmetries: the keypoint permutations of the body's near symmetries (identity left
            out; :mod:`.symmetry` finds them from a mesh, a keypoint file may declare them). Given,
            the heatmaps are trained on :func:`~.heatmaps.symmetric_heatmap_loss` (each image held to
            the hypothesis it is nearest), a hypothesis head on the pooled features learns which
            hypothesis the heatmaps follow (cross-entropy, ``hypothesis_weight``), and decoding
            puts each frame's keypoints back in the body's order by the head's choice before PnP.
            The ONNX export of such a model is refused (its graph would lack the head).
        hypothesis_weight: the hypothesis head's cross-entropy beside the heatmap loss.

    Example:
        >>> import torch
        >>> _ = torch.manual_seed(0)
        >>> model = KeypointPoseNet(num_keypoints=4, backbone="mobilenet_v3_small", image_size=(64, 64),
        ...                         head_channels=8, keypoints_3d=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        >>> pose = model.eval().predict_pose(torch.rand(2, 3, 64, 64), torch.eye(3).expand(2, 3, 3))
        >>> pose["keypoints"].shape, pose["position"].shape, pose["pose_found"].dtype
        (torch.Size([2, 4, 2]), torch.Size([2, 3]), torch.bool)
    """

    keypoints_3d: Tensor
    family = "keypoints"
    needs_keypoints = True
    cpu_config = "soyuz_keypoints_cpu"
    demo_rows = ("keypoints", "keypoints-pe-pso")
    demo_labels = ("keypoints + PnP, conventionally", "keypoints + PnP with PE-PSO")
    #: With ``keypoint_symmetries`` also ``"hypothesis"``, the one the head chose per frame.
    predict_keys = ("position", "quaternion", "keypoints", "keypoint_confidence", "pose_found")
    batch_hint = (
        " (a keypoint model needs the data's keypoints: SpacecraftDataModule(keypoints=True) or keypoints=<file>)"
    )
    export_output_names = ("heatmaps",)
    export_difference_names: ClassVar[Mapping[str, tuple[str, str]]] = {
        "max_abs_diff": ("heatmaps differ by at most", ""),
        "max_keypoint_diff_px": (
            "decoded keypoints by",
            " px (runs.keypoint_export.KeypointOnnxPoseEstimator decodes them and solves PnP)",
        ),
    }

    def __init__(
        self,
        num_keypoints: int = 12,
        backbone: str = "resnet18",
        weights: str | None = None,
        image_size: tuple[int, int] = (640, 480),
        heatmap_stride: int = 4,
        head_channels: int = 256,
        heatmap_sigma: float = 2.0,
        min_keypoint_confidence: float = 0.1,
        min_keypoints: int = 6,
        pnp_reprojection_px: float = 8.0,
        pnp_fallback_reprojection_px: float | None = None,
        keypoints_3d: Sequence[Sequence[float]] | None = None,
        slack_mode: str = "input",
        slack_key: str = SLACK_KEY,
        slack_scale: float = 0.05,
        slack_temperature: float = 10.0,
        eval_slack: Literal["neutral", "batch"] = "neutral",
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        lr_scheduler: Literal["none", "cosine"] = "none",
        speed_plus_thresholds: bool = False,
        log_train_metrics: bool = False,
        score: str | None = None,
        keypoint_symmetries: Sequence[Sequence[int]] | None = None,
        hypothesis_weight: float = 1.0,
    ) -> None:
        super().__init__()
        _check_arguments(locals())
        image_size = tuple(int(v) for v in image_size)  # type: ignore[assignment]
        if keypoints_3d is not None:  # plain floats in the hparams (weights_only checkpoint loading)
            keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64).tolist()
        if weights is not None and not isinstance(weights, str):
            weights = str(weights)
        if keypoint_symmetries is not None:  # plain ints in the hparams
            keypoint_symmetries = [[int(j) for j in p] for p in keypoint_symmetries]
        self.save_hyperparameters()
        #: The hypotheses of a frame: the identity, then each symmetry's permutation.
        self.hypothesis_orders = [list(range(num_keypoints)), *(keypoint_symmetries or [])]
        self.pnp_settings = _pnp_settings(self.hparams)
        self.net = HeatmapNet(
            backbone, num_keypoints, image_size, heatmap_stride, head_channels,
            slack_input=SLACK_COUPLINGS[slack_mode].head_input, slack_scale=slack_scale,
            hypotheses=len(self.hypothesis_orders),
        )  # fmt: skip
        self.loaded_weights = load_backbone_weights(self.net.backbone, weights, backbone)
        if weights is not None:
            rank_zero_info(f"KeypointPoseNet backbone weights: {self.loaded_weights}")
        points = torch.full((num_keypoints, 3), float("nan"), dtype=torch.float64)
        if keypoints_3d is not None:
            points = torch.tensor(keypoints_3d, dtype=torch.float64)
        self.register_buffer("keypoints_3d", points)
        self.init_metrics(
            lambda prefix: {
                "metrics": pose_metric_collection(prefix, speed_plus_thresholds, score=score),
                "keypoint_metrics": _keypoint_metric_collection(prefix),
            }
        )

    def forward(self, image: Tensor, slack: Tensor | None = None) -> Tensor:
        """Heatmaps ``[B, K, H / stride, W / stride]``."""
        coupling = self.slack_coupling
        return self.net(coupling.images(image, slack), coupling.head_slack(slack))

    def heatmaps_and_hypotheses(self, image: Tensor, slack: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """(heatmaps as :meth:`forward`, the hypothesis logits ``[B, G]``, None without symmetries)."""
        if self.net.hypothesis_head is None:
            return self(image, slack), None
        coupling = self.slack_coupling
        return self.net.forward_with_hypotheses(coupling.images(image, slack), coupling.head_slack(slack))

    def _check_count(self, count: int, key: str) -> None:
        # A reshape of K data points into num_keypoints can succeed on the wrong numbers.
        if count != self.hp.num_keypoints:
            raise InputError(
                f"KeypointPoseNet(num_keypoints={self.hp.num_keypoints}) got batches whose {key!r} has {count} "
                f"keypoints; set num_keypoints={count} (the data's keypoint model) or give the data "
                f"{self.hp.num_keypoints} keypoints"
            )

    # ------------------------------------------------------------------------- pose
    def _body_points(self, batch: Mapping[str, Any] | None) -> Tensor:
        """The body points ``[K, 3]``: the batch's (remembered on first sight) or the model's own."""
        if batch is not None and "keypoints_3d" in batch:
            points = torch.as_tensor(batch["keypoints_3d"], dtype=torch.float64)
            self._check_count(points.shape[-2] if points.dim() >= 2 else -1, "keypoints_3d")
            points = points.reshape(-1, self.hp.num_keypoints, 3)
            if bool(torch.isnan(self.keypoints_3d).any()):
                self.keypoints_3d.copy_(points[0].to(self.keypoints_3d.device))
            return points[0].cpu()
        if bool(torch.isnan(self.keypoints_3d).any()):
            raise ValueError(
                "KeypointPoseNet has no body points: pass keypoints_3d=[[x, y, z], ...] or batches with "
                "'keypoints_3d' (SpacecraftDataModule(keypoints=...))"
            )
        return self.keypoints_3d.cpu()

    @torch.no_grad()
    def solve_poses(
        self,
        heatmaps: Tensor,
        camera_matrix: Tensor,
        points: Tensor,
        dist_coeffs: Tensor | None = None,
        hypothesis: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Decoded keypoints and their PnP poses of ``heatmaps`` ``[B, K, h, w]``: ``keypoints`` [B, K, 2]
        pixels, ``keypoint_confidence`` [B, K], ``position`` [B, 3] and ``quaternion`` [B, 4] (NaN where
        no pose was found), ``pose_found`` [B] bool. ``hypothesis`` [B] (an index of
        :attr:`hypothesis_orders`): map j of frame b shows body keypoint ``order[j]``, so the decoded
        keypoints are put back in the body's order first; the dict then also holds it (``"hypothesis"``
        [B] int64: 0 the identity, ``i`` the i-th of ``keypoint_symmetries``)."""
        keypoints, confidence = decode_heatmaps(heatmaps.detach().float().cpu().numpy(), self.hp.heatmap_stride)
        if hypothesis is not None:
            keypoints, confidence = self._in_body_order(keypoints, confidence, hypothesis)
        k = torch.as_tensor(camera_matrix, dtype=torch.float64).cpu().numpy()
        dist = None if dist_coeffs is None else torch.as_tensor(dist_coeffs, dtype=torch.float64).cpu().numpy()
        results = solve_pnp_batch(keypoints, points.numpy(), k, dist, confidence, self.pnp_settings)
        device = heatmaps.device
        return {
            "keypoints": torch.as_tensor(keypoints, dtype=torch.float32, device=device),
            "keypoint_confidence": torch.as_tensor(confidence, dtype=torch.float32, device=device),
            "position": torch.as_tensor(np.stack([r.position for r in results]), dtype=torch.float32, device=device),
            "quaternion": torch.as_tensor(
                np.stack([r.quaternion for r in results]), dtype=torch.float32, device=device
            ),
            "pose_found": torch.as_tensor([r.found for r in results], dtype=torch.bool, device=device),
        } | ({} if hypothesis is None else {"hypothesis": hypothesis.to(device=device, dtype=torch.int64)})

    def _in_body_order(
        self, keypoints: np.ndarray, confidence: np.ndarray, hypothesis: Tensor
    ) -> tuple[np.ndarray, np.ndarray]:
        ordered_keypoints, ordered_confidence = np.empty_like(keypoints), np.empty_like(confidence)
        for b, h in enumerate(hypothesis.tolist()):
            order = self.hypothesis_orders[int(h)]
            ordered_keypoints[b, order], ordered_confidence[b, order] = keypoints[b], confidence[b]
        return ordered_keypoints, ordered_confidence

    @torch.no_grad()
    def predict_pose(
        self,
        image: Tensor,
        camera_matrix: Tensor,
        dist_coeffs: Tensor | None = None,
        slack: Tensor | None = None,
        keypoints_3d: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """:meth:`solve_poses` of ``[0, 1]`` images with their intrinsics ``[B, 3, 3]`` (the model's
        body points unless ``keypoints_3d`` [K, 3] is given)."""
        points = self._body_points(None) if keypoints_3d is None else torch.as_tensor(keypoints_3d, dtype=torch.float64)
        heatmaps, logits = self.heatmaps_and_hypotheses(image, slack)
        return self.solve_poses(heatmaps, camera_matrix, points, dist_coeffs, _choice(logits))

    # ------------------------------------------------------------------------- steps
    def compute_losses(
        self, batch: Mapping[str, Any], slack: Tensor | None
    ) -> tuple[dict[str, Tensor], tuple[Tensor, Tensor | None]]:
        """``{"loss": ...}`` (the heatmap loss, with symmetries the nearest hypothesis's plus the hypothesis
        head's cross-entropy, weighted per sample by a ``loss_weight`` slack) and (the heatmaps, the
        hypothesis the head chooses per frame or None)."""
        self.require(batch, _KEYPOINT_KEYS)
        self._check_count(int(batch["keypoints"].shape[1]), "keypoints")
        heatmaps, logits = self.heatmaps_and_hypotheses(batch["image"], slack)
        visible = torch.as_tensor(batch["keypoint_visible"], device=heatmaps.device).bool()
        target = gaussian_heatmaps(
            batch["keypoints"].float(), visible, self.net.heatmap_size, self.hp.heatmap_stride, self.hp.heatmap_sigma
        )
        if logits is None:
            per_sample = heatmap_loss(heatmaps, target, visible)
        else:
            per_sample, nearest = symmetric_heatmap_loss(heatmaps, target, visible, self.hypothesis_orders[1:])
            head = torch.nn.functional.cross_entropy(logits, nearest.detach(), reduction="none")
            per_sample = per_sample + self.hp.hypothesis_weight * head
        loss = weighted_mean(per_sample, self.slack_coupling.loss_weights(slack, self.hp.slack_temperature))
        return {"loss": loss}, (heatmaps, _choice(logits))

    def compute_step(self, batch: Mapping[str, Any], slack: Tensor | None) -> tuple[dict[str, Tensor], Any]:
        losses, heatmaps = self.compute_losses(batch, slack)
        if "keypoints_3d" in batch:
            self._body_points(batch)  # remembered on first sight, so that checkpoints carry them
        return losses, heatmaps

    def update_metrics(self, batch: Mapping[str, Any], outputs: Any, stage: str) -> None:
        """Decodes the heatmaps ``outputs``, solves PnP and updates the stage's metrics (pose metrics over
        the posed frames)."""
        self.require(batch, ("camera_matrix", "position", "quaternion"))
        heatmaps, hypothesis = outputs
        pose = self.solve_poses(
            heatmaps, batch["camera_matrix"], self._body_points(batch), batch.get("dist_coeffs"), hypothesis
        )
        found = pose["pose_found"]
        pose_metrics, keypoint_metrics = self.stage_metrics(stage)
        pose_metrics.update(
            position_pred=pose["position"][found],
            position_true=batch["position"][found],
            quaternion_pred=pose["quaternion"][found],
            quaternion_true=batch["quaternion"][found],
        )
        keypoint_metrics.update(
            keypoints_pred=pose["keypoints"],
            keypoints_true=batch["keypoints"],
            visible=batch["keypoint_visible"],
            found=found,
        )

    def predict_outputs(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """:meth:`solve_poses`' dict."""
        self.require(batch, ("image", "camera_matrix"))
        heatmaps, logits = self.heatmaps_and_hypotheses(batch["image"], self.batch_slack(batch, "predict"))
        points = self._body_points(batch)
        return self.solve_poses(heatmaps, batch["camera_matrix"], points, batch.get("dist_coeffs"), _choice(logits))

    # ------------------------------------------------------------------------- optimisation
    def make_optimizer(self, parameters: Sequence[torch.nn.Parameter]) -> torch.optim.Optimizer:
        return torch.optim.Adam(parameters, lr=self.hp.lr, weight_decay=self.hp.weight_decay)

    # ------------------------------------------------------------------------- ONNX export
    def export_module(self) -> torch.nn.Module:
        """``image -> heatmaps`` with the slack at its neutral value; decoding and PnP follow outside ONNX
        (``runs.keypoint_export.KeypointOnnxPoseEstimator``, from the metadata)."""
        if len(self.hypothesis_orders) > 1:
            raise InputError(
                "KeypointPoseNet with keypoint_symmetries cannot be exported to ONNX yet: the exported graph and "
                "runs.keypoint_export.KeypointOnnxPoseEstimator would lack its hypothesis head"
            )
        return _ExportedHeatmapNet(self).eval()

    def export_metadata(self) -> dict[str, str]:
        hp = self.hp
        points = self.keypoints_3d.double().cpu()
        if bool(points.isnan().any()):
            raise InputError(
                "the model has no body points (it never saw a batch with keypoints_3d); "
                "train it on keypoint batches or pass KeypointPoseNet(keypoints_3d=...)"
            )
        return {
            "model": "KeypointPoseNet",
            "heatmaps": f"float32 [batch, {hp.num_keypoints}, H / {hp.heatmap_stride}, W / {hp.heatmap_stride}]",
            "heatmap_stride": str(hp.heatmap_stride),
            "keypoints_3d": json.dumps(points.tolist()),
            "min_keypoint_confidence": repr(float(hp.min_keypoint_confidence)),
            "min_keypoints": str(hp.min_keypoints),
            "pnp_reprojection_px": repr(float(hp.pnp_reprojection_px)),
            "pnp_fallback_reprojection_px": repr(self.pnp_settings.fallback_reprojection_px),
            "pose": "PnP of keypoints_3d: position metres, camera frame x right, y down, z forward; "
            "quaternion (x, y, z, w) body -> camera, w >= 0",
            "backbone": str(hp.backbone),
        }

    def export_differences(self, exported: Mapping[str, Any], images: Tensor) -> dict[str, float]:
        """The largest difference of the keypoints decoded from the exported heatmaps and from torch's."""
        with torch.no_grad():
            maps_torch = self(images).float().numpy()
        keypoints, _ = decode_heatmaps(np.asarray(exported["heatmaps"]), self.hp.heatmap_stride)
        keypoints_torch, _ = decode_heatmaps(maps_torch, self.hp.heatmap_stride)
        return {"max_keypoint_diff_px": float(np.abs(keypoints - keypoints_torch).max())}


def _choice(logits: Tensor | None) -> Tensor | None:
    """The hypothesis each frame's logits choose ``[B]``, or None without a hypothesis head."""
    return None if logits is None else logits.detach().argmax(dim=1)


class _ExportedHeatmapNet(torch.nn.Module):
    """``image -> heatmaps`` of a KeypointPoseNet, slack neutral (zeros in the ``"input"`` coupling)."""

    def __init__(self, model: KeypointPoseNet) -> None:
        super().__init__()
        self.net = model.net

    def forward(self, image: Tensor) -> Tensor:
        return self.net(image, None)
