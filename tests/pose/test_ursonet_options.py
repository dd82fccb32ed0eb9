"""URSONet's own settings as options (issue 12, section 5), held against its code in
pedropro/UrsoNet ``net.py``: ``rel_loss_graph`` (location loss), ``bottleneck_layer`` (a linear
Conv2D) and ``ori_final`` (``Dense(N^3, activation='relu')``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from pepso_lightning.pose import URSONet
from pepso_lightning.pose.losses import batch_relative_position_loss


def ref_rel_loss(y_gt: np.ndarray, y_pred: np.ndarray) -> float:
    """``rel_loss_graph``, re-typed: ``tf.norm((y_gt - y_pred) / tf.norm(y_gt))``; ``tf.norm`` of a
    [B, 3] tensor with no axis is the Euclidean norm of all its entries; ``K.mean`` of a scalar is it."""
    return float(np.sqrt((((y_gt - y_pred) / np.sqrt((y_gt**2).sum())) ** 2).sum()))


def _batch(seed=0, b=4):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(b, 4, generator=g)
    q = q / q.norm(dim=1, keepdim=True)
    q = torch.where(q[:, 3:] < 0, -q, q)
    position = torch.stack(
        [torch.rand(b, generator=g) - 0.5, torch.rand(b, generator=g) - 0.5, 5 + 20 * torch.rand(b, generator=g)], dim=1
    )
    return {"image": torch.rand(b, 3, 48, 64, generator=g), "position": position, "quaternion": q}


def test_batch_location_loss_is_ursonets_rel_loss():
    torch.manual_seed(0)
    model = URSONet(
        backbone="resnet18_half", image_size=(64, 48), orientation="regression", head_width=8, location_loss="batch"
    )
    batch = _batch()
    losses, position, _ = model.compute_losses(batch, None)
    expected = ref_rel_loss(batch["position"].double().numpy(), position.double().numpy())
    assert abs(losses["loss_position"].item() - expected) < 1e-6 * max(1.0, expected)
    per_sample = URSONet(backbone="resnet18_half", image_size=(64, 48), orientation="regression", head_width=8)
    per_sample.load_state_dict(model.state_dict())
    other, position2, _ = per_sample.compute_losses(batch, None)
    assert torch.allclose(position, position2)
    mean = ((position2 - batch["position"]).norm(dim=1) / batch["position"].norm(dim=1)).mean().item()
    assert abs(other["loss_position"].item() - mean) < 1e-6 and abs(mean - expected) > 1e-4
    # Gradients flow through it.
    losses["loss"].backward()
    assert model.net.position_head[-1].weight.grad is not None


def test_batch_location_loss_by_hand_and_weights():
    pred = torch.tensor([[0.0, 0.0, 9.0], [0.0, 0.0, 20.0]])
    true = torch.tensor([[0.0, 0.0, 10.0], [0.0, 0.0, 20.0]])
    # One norm over the batch: 1 / sqrt(100 + 400).
    assert abs(batch_relative_position_loss(pred, true).item() - 1 / 500**0.5) < 1e-7
    assert abs(batch_relative_position_loss(pred, true, torch.ones(2)).item() - 1 / 500**0.5) < 1e-7
    # Weights (1.5, 0.5): sqrt(1.5 * 1) / sqrt(1.5 * 100 + 0.5 * 400) = sqrt(1.5 / 350).
    w = torch.tensor([1.5, 0.5])
    assert abs(batch_relative_position_loss(pred, true, w).item() - (1.5 / 350) ** 0.5) < 1e-7


def test_bottleneck_and_orientation_activations():
    torch.manual_seed(1)
    linear = URSONet(
        backbone="resnet18_half",
        image_size=(64, 48),
        num_bins=4,
        head_width=8,
        bottleneck_activation="none",
        orientation_activation="relu",
    )
    ours = URSONet(backbone="resnet18_half", image_size=(64, 48), num_bins=4, head_width=8)
    assert not any(isinstance(m, nn.ReLU) for m in linear.net.bottleneck)
    assert isinstance(ours.net.bottleneck[-1], nn.ReLU)
    assert isinstance(linear.net.orientation_head[-1], nn.ReLU)
    assert isinstance(ours.net.orientation_head[-1], nn.Linear)
    # Same parameter names either way: checkpoints of one load into the other.
    assert list(linear.state_dict()) == list(ours.state_dict())
    image = torch.rand(3, 3, 48, 64)
    linear.eval()
    assert (linear.net.features(image) < 0).any()  # a linear bottleneck passes negatives
    assert (linear.net(image)[1] >= 0).all()  # UrsoNet's ReLU on the bin outputs
    assert (ours.eval().net.features(image) >= 0).all()
    for bad in ({"bottleneck_activation": "tanh"}, {"orientation_activation": "softplus"}, {"location_loss": "sum"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            URSONet(backbone="resnet18_half", image_size=(64, 48), num_bins=4, head_width=8, **bad)
