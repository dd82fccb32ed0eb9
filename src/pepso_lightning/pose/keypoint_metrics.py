"""Metrics of a keypoint model beside the pose metrics: keypoint pixel error and the share of posed frames.

Functional core and thin torchmetrics classes, as :mod:`pepso_lightning.pose.metrics`; each keeps a
sum and a count (``dist_reduce_fx="sum"``), so under DDP its value is the mean over all ranks.

- :class:`KeypointError`: mean ``||k_hat - k||`` in pixels over the visible keypoints.
- :class:`PoseFoundRate`: the fraction of frames that got a pose (the others had too few confident
  keypoints or no PnP solution; they are reported, not guessed, and left out of the pose metrics).
"""

from __future__ import annotations

import torch  # noqa: F401  (the doctests use it)
from torch import Tensor

from pepso_lightning.pose.metrics import SampleMean

__all__ = ["KeypointError", "PoseFoundRate", "keypoint_errors_px"]


def keypoint_errors_px(keypoints_pred: Tensor, keypoints_true: Tensor, visible: Tensor) -> Tensor:
    """The pixel errors ``||k_hat - k||`` of the visible keypoints, flattened ``[N_visible]``.

    >>> keypoint_errors_px(torch.tensor([[[3.0, 4.0], [9.0, 9.0]]]), torch.zeros(1, 2, 2),
    ...                    torch.tensor([[True, False]])).tolist()
    [5.0]
    """
    if keypoints_pred.shape != keypoints_true.shape or keypoints_pred.ndim != 3 or keypoints_pred.shape[-1] != 2:
        raise ValueError(
            f"keypoints_pred and keypoints_true must both be [B, K, 2], got {tuple(keypoints_pred.shape)} and "
            f"{tuple(keypoints_true.shape)}"
        )
    if visible.shape != keypoints_pred.shape[:2]:
        raise ValueError(
            f"keypoint_visible must be [B, K] = {list(keypoints_pred.shape[:2])}, got {tuple(visible.shape)}"
        )
    errors = (keypoints_pred.double() - keypoints_true.double()).norm(dim=-1)
    return errors[visible.bool()]


class KeypointError(SampleMean):
    """Mean pixel error of the visible keypoints.

    >>> metric = KeypointError()
    >>> metric.update(torch.tensor([[[3.0, 4.0], [1.0, 0.0]]]), torch.zeros(1, 2, 2), torch.tensor([[True, True]]))
    >>> metric.compute().item()
    3.0
    """

    higher_is_better = False

    def update(self, keypoints_pred: Tensor, keypoints_true: Tensor, visible: Tensor) -> None:
        self._accumulate(keypoint_errors_px(keypoints_pred.detach(), keypoints_true.detach(), visible))


class PoseFoundRate(SampleMean):
    """The fraction of frames with a pose.

    >>> metric = PoseFoundRate()
    >>> metric.update(torch.tensor([True, False, True, True]))
    >>> metric.compute().item()
    0.75
    """

    higher_is_better = True

    def update(self, found: Tensor) -> None:
        if found.ndim != 1:
            raise ValueError(f"found must be [B] booleans, got shape {tuple(found.shape)}")
        self._accumulate(found.bool().double())
