"""Per-sample pose losses and the slack-to-loss-weight mapping.

All functions return one value per sample (``[B]``); the module reduces them to batch means,
optionally weighted (``slack_mode="loss_weight"``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from pepso_lightning.pose.quaternion import normalize_quaternion

__all__ = [
    "relative_position_loss",
    "batch_relative_position_loss",
    "soft_classification_loss",
    "quaternion_regression_loss",
    "slack_loss_weights",
    "weighted_mean",
]


def relative_position_loss(position_pred: Tensor, position_true: Tensor, eps: float = 1e-6) -> Tensor:
    """URSONet location loss ``||t - t_hat|| / ||t||`` per sample ``[B]``.

    >>> relative_position_loss(torch.tensor([[0.0, 0.0, 9.0]]), torch.tensor([[0.0, 0.0, 10.0]])).tolist()
    [0.10000000149011612]
    """
    return (position_pred - position_true).norm(dim=-1) / position_true.norm(dim=-1).clamp_min(eps)


def batch_relative_position_loss(
    position_pred: Tensor, position_true: Tensor, weights: Tensor | None = None, eps: float = 1e-6
) -> Tensor:
    """UrsoNet's own location loss (``net.py`` ``rel_loss_graph``, ``tf.norm((Y - Y_hat) / tf.norm(Y))``):
    ONE norm over the whole batch, ``||Y - Y_hat||_F / ||Y||_F``, a scalar. With per-sample
    ``weights`` (slack mode ``loss_weight``) each sample's squared terms are weighted:
    ``sqrt(sum w_i ||e_i||^2) / sqrt(sum w_i ||t_i||^2)``, the plain form when all weights are 1.

    Near and far samples differ from the per-sample mean: errors of 1 m at 10 m and 0 m at 20 m give
    ``1 / sqrt(100 + 400) = 0.0447`` here and ``(0.1 + 0) / 2 = 0.05`` per sample.

    >>> round(batch_relative_position_loss(torch.tensor([[0.0, 0, 9], [0, 0, 20]]),
    ...                                    torch.tensor([[0.0, 0, 10], [0, 0, 20]])).item(), 6)
    0.044721
    """
    error2 = (position_pred - position_true).pow(2).sum(dim=-1)
    true2 = position_true.pow(2).sum(dim=-1)
    if weights is not None:
        error2, true2 = error2 * weights, true2 * weights
    return error2.sum().sqrt() / true2.sum().sqrt().clamp_min(eps)


def soft_classification_loss(log_probabilities: Tensor, soft_targets: Tensor) -> Tensor:
    """Cross-entropy ``-sum_j p_j log p_hat_j`` per sample ``[B]`` over the unmasked bins.

    Both inputs cover the same (unmasked) bins, so no ``0 * log 0`` terms arise.

    >>> logp = torch.log(torch.tensor([[0.5, 0.25, 0.25]]))
    >>> round(float(soft_classification_loss(logp, torch.tensor([[1.0, 0.0, 0.0]]))), 4)
    0.6931
    """
    return -(soft_targets * log_probabilities).sum(dim=-1)


def quaternion_regression_loss(q_pred: Tensor, q_true: Tensor) -> Tensor:
    """Regression loss ``1 - |q . q_hat|`` per sample ``[B]`` (sign-blind).

    >>> quaternion_regression_loss(torch.tensor([[0.0, 0.0, 0.0, -1.0]]), torch.tensor([[0.0, 0.0, 0.0, 1.0]])).tolist()
    [0.0]
    """
    return 1.0 - (normalize_quaternion(q_pred) * normalize_quaternion(q_true)).sum(dim=-1).abs()


def slack_loss_weights(slack: Tensor, temperature: float = 10.0) -> Tensor:
    """Per-sample loss weights ``B * softmax(slack / temperature)``: positive, mean exactly 1.

    Monotone: a larger slack gives a larger weight. With the PSO bounds +-20 and
    ``temperature = 10`` the largest possible ratio of two weights is ``exp(4) ~ 55``; equal
    slacks give equal weights of 1 (the conventional, unweighted loss).

    >>> w = slack_loss_weights(torch.tensor([-10.0, 0.0, 10.0, 0.0]))
    >>> round(float(w.mean()), 6), bool(w[0] < w[1] < w[2])
    (1.0, True)
    """
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature!r}")
    return torch.softmax(slack / temperature, dim=0) * slack.shape[0]


def weighted_mean(values: Tensor, weights: Tensor | None) -> Tensor:
    """``mean(values * weights)`` (the plain mean when ``weights`` is None).

    With weights of mean 1 this is the weighted average ``sum(w v) / sum(w)``.

    >>> weighted_mean(torch.tensor([1.0, 3.0]), torch.tensor([1.5, 0.5])).item()
    1.5
    """
    if weights is None:
        return values.mean()
    return (values * weights).mean()
