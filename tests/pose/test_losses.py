import math

import pytest
import torch

from pepso_lightning.pose.losses import (
    quaternion_regression_loss,
    relative_position_loss,
    slack_loss_weights,
    soft_classification_loss,
    weighted_mean,
)


def test_relative_position_loss_per_sample():
    pred = torch.tensor([[1.0, 2.0, 10.0], [0.0, 0.0, 5.0]])
    true = torch.tensor([[0.0, 0.0, 10.0], [0.0, 3.0, 4.0]])
    expected = torch.tensor([math.sqrt(5.0) / 10.0, math.sqrt(9.0 + 1.0) / 5.0])
    assert torch.allclose(relative_position_loss(pred, true), expected)


def test_soft_classification_loss_is_cross_entropy_with_soft_targets():
    logits = torch.tensor([[1.0, 2.0, 0.5]])
    targets = torch.tensor([[0.2, 0.7, 0.1]])
    logp = torch.log_softmax(logits, dim=1)
    expected = -(0.2 * logp[0, 0] + 0.7 * logp[0, 1] + 0.1 * logp[0, 2])
    assert torch.allclose(soft_classification_loss(logp, targets), expected.unsqueeze(0))
    # Its minimum over the predictions is the targets' entropy, reached at p_hat = targets.
    entropy = -(targets * targets.log()).sum()
    assert torch.allclose(soft_classification_loss(targets.log(), targets), entropy.unsqueeze(0))


def test_quaternion_regression_loss():
    s = math.sqrt(0.5)
    pred = torch.tensor([[0.0, 0.0, s, s], [0.0, 0.0, 0.0, -2.0]])  # second: unnormalised, sign flipped
    true = torch.tensor([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    assert torch.allclose(quaternion_regression_loss(pred, true), torch.tensor([1.0 - s, 0.0]), atol=1e-7)


def test_slack_loss_weights_mean_one_monotone_and_neutral():
    slack = torch.tensor([-20.0, -5.0, 0.0, 3.0, 20.0])
    weights = slack_loss_weights(slack, temperature=10.0)
    assert torch.allclose(weights.mean(), torch.tensor(1.0))
    assert (weights.diff() > 0).all() and (weights > 0).all()
    expected = torch.exp(slack / 10.0) / torch.exp(slack / 10.0).sum() * 5
    assert torch.allclose(weights, expected)
    assert torch.equal(slack_loss_weights(torch.full((4,), 7.0)), torch.ones(4))
    with pytest.raises(ValueError, match="temperature"):
        slack_loss_weights(slack, temperature=0.0)


def test_weighted_mean():
    values = torch.tensor([1.0, 2.0, 6.0])
    weights = torch.tensor([0.5, 0.5, 2.0])
    assert weighted_mean(values, None).item() == 3.0
    assert weighted_mean(values, weights).item() == pytest.approx((0.5 + 1.0 + 12.0) / 3)
