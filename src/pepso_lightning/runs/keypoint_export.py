"""Running the ONNX export of a :class:`~pepso_lightning.pose.KeypointPoseNet`: its heatmap network in
onnxruntime, then the decoding and PnP after it in numpy and OpenCV (:class:`KeypointOnnxPoseEstimator`).

``pepso export CKPT --out model.onnx`` (:func:`~pepso_lightning.runs.export.export_onnx`) writes, for
a keypoint model's checkpoint, an ONNX model that takes ``image``, float32 ``[batch, 3, H, W]`` RGB in
[0, 1] (the network applies the ImageNet normalisation itself), with a dynamic batch axis, and
returns ``heatmaps`` ``[batch, K, ceil(H / stride), ceil(W / stride)]``. The slack of PE-PSO is at
its neutral value (zeros in the ``"input"`` coupling; no offset; ``eval_slack="neutral"``).

Its metadata carry what the pose needs besides the camera: ``heatmap_stride``, ``keypoints_3d``
(JSON ``[[x, y, z], ...]``, metres, the package's body frame), ``min_keypoint_confidence``,
``min_keypoints``, ``pnp_reprojection_px`` and ``pnp_fallback_reprojection_px`` (``None`` or pixels; an
export made before it existed has none and reads as ``None``). :class:`KeypointOnnxPoseEstimator` reads them, runs the
model in onnxruntime, decodes the heatmaps (:func:`~pepso_lightning.pose.heatmaps.decode_heatmaps`)
and solves PnP (:func:`~pepso_lightning.pose.pnp.solve_pnp_batch`, OpenCV) with the intrinsics (and
distortion) of the images given.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from pepso_lightning.errors import InputError
from pepso_lightning.pose.heatmaps import decode_heatmaps
from pepso_lightning.pose.keypoint_module import KeypointPoseNet
from pepso_lightning.pose.pnp import PnPResult, PnPSettings, solve_pnp_batch

__all__ = ["KeypointOnnxPoseEstimator", "OUTPUT_NAMES"]

INPUT_NAME = "image"
OUTPUT_NAMES = KeypointPoseNet.export_output_names


class KeypointOnnxPoseEstimator:
    """An exported keypoint model in onnxruntime, with decoding and PnP after it (numpy and OpenCV).

    Args:
        path: the ``.onnx`` file :func:`~pepso_lightning.runs.export.export_onnx` wrote.

    ``estimator(images, camera_matrix, dist_coeffs)`` returns ``keypoints`` [B, K, 2] (pixels),
    ``keypoint_confidence`` [B, K] and ``poses``, one :class:`~pepso_lightning.pose.pnp.PnPResult` per
    image (``found`` False, with the reason, for an image with too few confident keypoints).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        try:
            import onnxruntime as ort
        except ImportError as error:
            raise InputError(f"running the export needs onnxruntime ({error}); pip install onnxruntime") from None
        self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("model") != "KeypointPoseNet":
            raise InputError(
                f"{path}: not an export of a KeypointPoseNet (its metadata say model={meta.get('model')!r})"
            )
        self.stride = int(meta["heatmap_stride"])
        self.keypoints_3d = np.asarray(json.loads(meta["keypoints_3d"]), dtype=np.float64)
        fallback = meta.get("pnp_fallback_reprojection_px", "None")  # absent from exports before it existed
        self.settings = PnPSettings(
            float(meta["min_keypoint_confidence"]),
            int(meta["min_keypoints"]),
            float(meta["pnp_reprojection_px"]),
            fallback_reprojection_px=None if fallback == "None" else float(fallback),
        )

    def heatmaps(self, images: np.ndarray) -> np.ndarray:
        """The heatmaps ``[B, K, h, w]`` of float32 images ``[B, 3, H, W]`` in [0, 1]."""
        return self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: np.asarray(images, dtype=np.float32)})[0]

    def poses(
        self, heatmaps: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, list[PnPResult]]:
        """Decoded keypoints, their confidences and the PnP poses of ``heatmaps``."""
        keypoints, confidence = decode_heatmaps(heatmaps, self.stride)
        return (
            keypoints,
            confidence,
            solve_pnp_batch(keypoints, self.keypoints_3d, camera_matrix, dist_coeffs, confidence, self.settings),
        )

    def __call__(
        self, images: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray | None = None
    ) -> dict[str, Any]:
        keypoints, confidence, poses = self.poses(self.heatmaps(images), camera_matrix, dist_coeffs)
        return {"keypoints": keypoints, "keypoint_confidence": confidence, "poses": poses}
