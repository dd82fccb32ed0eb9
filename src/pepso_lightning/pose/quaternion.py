"""Quaternion algebra of the pose model (torch): normalise, canonicalise, multiply, convert, average.

Quaternions are **scalar-last** ``(x, y, z, w)``, unit norm, and canonicalised to the hemisphere
``w >= 0`` (the team's batch convention). ``q`` and ``-q`` are the same rotation, so every
distance here uses ``|q1 . q2|``. The numpy helpers of the data side use the same names
(:mod:`pepso_lightning.data.conventions`: ``canonical_quaternion``, ``quaternion_angle_deg``).
"""

from __future__ import annotations

import math  # noqa: F401  (the doctests use it)

import torch
from torch import Tensor

__all__ = [
    "canonical_quaternion",
    "normalize_quaternion",
    "quaternion_multiply",
    "quaternion_from_euler",
    "quaternion_to_matrix",
    "random_quaternions",
    "quaternion_angle_deg",
    "weighted_quaternion_average",
]


def normalize_quaternion(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Scale quaternions ``[..., 4]`` to unit norm.

    >>> normalize_quaternion(torch.tensor([0.0, 0.0, 0.0, 2.0])).tolist()
    [0.0, 0.0, 0.0, 1.0]
    """
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def canonical_quaternion(q: Tensor) -> Tensor:
    """Flip the sign of scalar-last quaternions so that ``w >= 0`` (same rotation).

    >>> canonical_quaternion(torch.tensor([0.0, 0.6, 0.0, -0.8])).tolist()
    [-0.0, -0.6000000238418579, -0.0, 0.800000011920929]
    """
    sign = torch.where(q[..., 3:4] < 0, -1.0, 1.0).to(q.dtype)
    return q * sign


def quaternion_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` of scalar-last quaternions (rotation ``b`` first, then ``a``).

    >>> i = torch.tensor([1.0, 0.0, 0.0, 0.0]); j = torch.tensor([0.0, 1.0, 0.0, 0.0])
    >>> quaternion_multiply(i, j).tolist()  # i * j = k
    [0.0, 0.0, 1.0, 0.0]
    """
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        dim=-1,
    )


def quaternion_from_euler(yaw: Tensor, pitch: Tensor, roll: Tensor) -> Tensor:
    """Quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (angles in radians), canonical ``w >= 0``.

    >>> q = quaternion_from_euler(torch.tensor(math.pi / 2), torch.tensor(0.0), torch.tensor(0.0))
    >>> [round(v, 4) for v in q.tolist()]
    [0.0, 0.0, 0.7071, 0.7071]
    """
    yaw, pitch, roll = torch.broadcast_tensors(torch.as_tensor(yaw), torch.as_tensor(pitch), torch.as_tensor(roll))
    cy, sy = torch.cos(yaw / 2), torch.sin(yaw / 2)
    cp, sp = torch.cos(pitch / 2), torch.sin(pitch / 2)
    cr, sr = torch.cos(roll / 2), torch.sin(roll / 2)
    q = torch.stack(
        (
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ),
        dim=-1,
    )
    return canonical_quaternion(q)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices ``[..., 3, 3]`` of scalar-last quaternions (``p_cam = R @ p_body``).

    >>> quaternion_to_matrix(torch.tensor([0.0, 0.0, 0.0, 1.0])).tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    x, y, z, w = normalize_quaternion(q).unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def random_quaternions(n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """``n`` rotations drawn uniformly from SO(3) (normalised 4-D Gaussians), canonical ``w >= 0``.

    >>> q = random_quaternions(5, generator=torch.Generator().manual_seed(0))
    >>> q.shape, bool((q[:, 3] >= 0).all()), bool(torch.allclose(q.norm(dim=1), torch.ones(5)))
    (torch.Size([5, 4]), True, True)
    """
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return canonical_quaternion(normalize_quaternion(q)).to(dtype)


def quaternion_angle_deg(q_pred: Tensor, q_true: Tensor) -> Tensor:
    """Rotation angle between quaternions, ``2 * arccos(|q_pred . q_true|)`` in degrees.

    Both inputs are normalised first; the dot product is clamped to ``[0, 1]`` so rounding
    never makes ``arccos`` return NaN.

    >>> a = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    >>> b = quaternion_from_euler(torch.tensor([math.radians(30.0)]), torch.zeros(1), torch.zeros(1))
    >>> round(float(quaternion_angle_deg(a, b)), 4)
    30.0
    """
    dot = (normalize_quaternion(q_pred) * normalize_quaternion(q_true)).sum(-1).abs()
    return torch.rad2deg(2.0 * torch.arccos(dot.clamp(0.0, 1.0)))


def weighted_quaternion_average(weights: Tensor, quaternions: Tensor) -> Tensor:
    """Weighted average rotation: top eigenvector of ``sum_i w_i q_i q_i^T`` (batched ``eigh``).

    ``weights`` is ``[B, M]`` (non-negative), ``quaternions`` is ``[M, 4]``; returns ``[B, 4]``
    unit quaternions with ``w >= 0``. The outer product makes the average blind to the sign
    of each ``q_i``.

    >>> q = torch.tensor([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, -1.0], [1.0, 0.0, 0.0, 0.0]])
    >>> weighted_quaternion_average(torch.tensor([[0.4, 0.4, 0.2]]), q).tolist()
    [[0.0, 0.0, 0.0, 1.0]]
    """
    # float32 or wider and outside autocast: eigh has no half-precision kernels.
    dtype = torch.promote_types(weights.dtype, torch.float32)
    with torch.autocast(device_type=weights.device.type, enabled=False):
        weights = weights.to(dtype)
        quaternions = quaternions.to(dtype)
        scatter = torch.einsum("bm,mi,mj->bij", weights, quaternions, quaternions)
        # eigh sorts eigenvalues ascending: the last column is the top eigenvector.
        _, vectors = torch.linalg.eigh(scatter)
        return canonical_quaternion(normalize_quaternion(vectors[..., -1]))
