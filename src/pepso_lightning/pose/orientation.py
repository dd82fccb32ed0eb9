"""The Euler-bin soft classification coding of orientations (the quaternion algebra it uses is
:mod:`pepso_lightning.pose.quaternion`).

The soft classification coding (URSONet, Proenca & Gao 2020) discretises each of the three
Euler angles of the aerospace sequence (yaw about z, pitch about y, roll about x, applied as
``R = Rz(yaw) Ry(pitch) Rx(roll)``) into ``N`` values, giving ``N**3`` bins, each stored as a
quaternion. The grids include both ends: yaw and roll take ``linspace(-180, 180, N)`` and pitch
``linspace(-90, 90, N)`` degrees. That makes some bins the same rotation as others: yaw or roll
at -180 and +180 are one rotation, and at pitch = +-90 (gimbal lock) every pair (yaw, roll)
with the same ``yaw -+ roll`` collapses. Rather than special-casing these cases, duplicates are
found numerically: bin ``j`` is masked when an earlier bin ``i < j`` has ``|q_i . q_j| > 1 - tol``.
Masked bins get zero target mass and are excluded from the loss and from decoding.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor

from pepso_lightning.pose.quaternion import normalize_quaternion, quaternion_from_euler, weighted_quaternion_average

__all__ = [
    "euler_bin_quaternions",
    "duplicate_bin_representatives",
    "duplicate_bin_mask",
    "euler_bin_volumes",
    "soft_bin_variance",
    "soft_bin_targets",
    "weighted_quaternion_average",
    "OrientationBinCoder",
]


def euler_bin_quaternions(num_bins: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """The ``num_bins**3`` bin-centre quaternions ``[N**3, 4]``, index ``(i_yaw * N + i_pitch) * N + i_roll``.

    Yaw and roll take ``linspace(-pi, pi, N)``, pitch ``linspace(-pi/2, pi/2, N)`` (both ends
    included, as in the reference coding; the duplicates this creates are masked by
    :func:`duplicate_bin_mask`).

    >>> euler_bin_quaternions(3).shape
    torch.Size([27, 4])
    """
    if num_bins < 2:
        raise ValueError(f"num_bins must be >= 2, got {num_bins}")
    full = torch.linspace(-math.pi, math.pi, num_bins, dtype=torch.float64)
    half = torch.linspace(-math.pi / 2, math.pi / 2, num_bins, dtype=torch.float64)
    yaw, pitch, roll = torch.meshgrid(full, half, full, indexing="ij")
    q = quaternion_from_euler(yaw.reshape(-1), pitch.reshape(-1), roll.reshape(-1))
    return q.to(dtype)


def duplicate_bin_representatives(bin_quaternions: Tensor, tol: float = 1e-6, chunk: int = 512) -> Tensor:
    """Index ``[M]`` of the first bin that is the same rotation as each bin (itself if none earlier).

    Bins ``i`` and ``j`` are the same rotation when ``|q_i . q_j| > 1 - tol``.

    >>> rep = duplicate_bin_representatives(euler_bin_quaternions(3))
    >>> rep[:3].tolist(), int(rep[2])  # roll = +180 (index 2) repeats roll = -180 (index 0)
    ([0, 1, 0], 0)
    """
    q = bin_quaternions.to(torch.float64)
    m = q.shape[0]
    representative = torch.empty(m, dtype=torch.long)
    for start in range(0, m, chunk):
        same = (q[start : start + chunk] @ q.T).abs() > 1.0 - tol  # [b, M], each row matches itself
        # argmax of a bool row returns its first True: the earliest bin with the same rotation.
        representative[start : start + chunk] = same.to(torch.uint8).argmax(dim=1)
    return representative


def duplicate_bin_mask(bin_quaternions: Tensor, tol: float = 1e-6) -> Tensor:
    """Boolean mask ``[M]``: True for the first bin of each distinct rotation, False for repeats.

    Bin ``j`` is a repeat when some earlier bin ``i < j`` has ``|q_i . q_j| > 1 - tol``. This
    finds the +-180 deg boundary duplicates and the gimbal-lock duplicates alike, without
    special cases.

    >>> mask = duplicate_bin_mask(euler_bin_quaternions(3))
    >>> int(mask.sum())  # 27 grid points: 4 distinct at pitch 0, 2 at each of pitch +-90
    8
    """
    representative = duplicate_bin_representatives(bin_quaternions, tol)
    return representative == torch.arange(representative.numel())


def euler_bin_volumes(num_bins: int, representative: Tensor | None = None) -> Tensor:
    """Haar volume ``[N**3]`` of the cell around each bin, summed onto its representative bin.

    The Euler grid is denser near pitch = +-90 deg: the SO(3) volume element of this sequence
    is ``cos(pitch) d(yaw) d(pitch) d(roll)``. The cell of a grid point spans half a step either
    side (clipped at the ends of each range); the volume of repeated bins is added to the bin
    they repeat, so masked bins get 0 and the total is ``8 pi**2``, the volume of SO(3) in
    these coordinates. Weighting the decoder's average by these volumes removes the pull
    towards the poles that an unweighted average over a non-uniform grid has.

    >>> v = euler_bin_volumes(6)
    >>> round(float(v.sum()) / (8 * math.pi**2), 6)
    1.0
    """
    full = torch.linspace(-math.pi, math.pi, num_bins, dtype=torch.float64)
    half = torch.linspace(-math.pi / 2, math.pi / 2, num_bins, dtype=torch.float64)
    step_full, step_half = float(full[1] - full[0]), float(half[1] - half[0])
    width_full = torch.full((num_bins,), step_full, dtype=torch.float64)
    width_full[0] = width_full[-1] = step_full / 2
    low = (half - step_half / 2).clamp(min=-math.pi / 2)
    high = (half + step_half / 2).clamp(max=math.pi / 2)
    width_pitch = torch.sin(high) - torch.sin(low)  # integral of cos(pitch) over the cell
    volume = (width_full[:, None, None] * width_pitch[None, :, None] * width_full[None, None, :]).reshape(-1)
    if representative is None:
        representative = duplicate_bin_representatives(euler_bin_quaternions(num_bins, torch.float64))
    return torch.zeros_like(volume).index_add_(0, representative, volume)


def soft_bin_variance(num_bins: int, beta: float = 6.0) -> float:
    """Kernel variance ``(beta / N)**2 / 12`` of the soft assignment.

    >>> soft_bin_variance(24, 6.0) == (6.0 / 24) ** 2 / 12
    True
    """
    return (beta / num_bins) ** 2 / 12.0


def soft_bin_targets(q: Tensor, bin_quaternions: Tensor, variance: float, mask: Tensor | None = None) -> Tensor:
    """Soft bin probabilities ``[B, M]`` of quaternions ``q`` ``[B, 4]``.

    ``p_j ~ exp(-2 * (arccos|q . q_j| / pi)**2 / variance)``, zero on masked bins, summing to 1
    over the unmasked bins.

    >>> bins = euler_bin_quaternions(4); mask = duplicate_bin_mask(bins)
    >>> p = soft_bin_targets(bins[5:6], bins, soft_bin_variance(4), mask)
    >>> round(float(p.sum()), 5), int(p.argmax())
    (1.0, 5)
    """
    # At least float32 and outside autocast: in bf16 the dot products near 1 (small angles) are
    # too coarse for arccos.
    dtype = torch.promote_types(q.dtype, torch.float32)
    with torch.autocast(device_type=q.device.type, enabled=False):
        q = normalize_quaternion(q.to(dtype))
        dot = (q @ bin_quaternions.to(dtype).T).abs().clamp(0.0, 1.0)
        logits = -2.0 * (torch.arccos(dot) / math.pi) ** 2 / variance
        if mask is not None:
            logits = logits.masked_fill(~mask.to(logits.device), float("-inf"))
        return torch.softmax(logits, dim=-1)


@functools.lru_cache(maxsize=8)
def _bins_and_mask(num_bins: int, tol: float) -> tuple[Tensor, Tensor, Tensor]:
    # Cached: the N = 24 mask compares 13824**2 pairs, which is worth doing once per process.
    bins = euler_bin_quaternions(num_bins, dtype=torch.float64)
    representative = duplicate_bin_representatives(bins, tol=tol)
    mask = representative == torch.arange(representative.numel())
    return bins, mask, euler_bin_volumes(num_bins, representative)


class OrientationBinCoder(torch.nn.Module):
    """Encode quaternions as soft bin targets and decode bin probabilities back to quaternions.

    Holds the ``N**3`` bin quaternions, the duplicate mask and the decoder weights as buffers,
    so they move with the model (``.to(device)``) and are stored in its checkpoints.

    Args:
        num_bins: bins per Euler angle ``N`` (``N**3`` bins in all).
        beta: width of the soft assignment kernel (URSONet uses 6).
        decoding: ``"volume_weighted"`` (default) weights each bin's probability by the SO(3)
            volume of its cell (:func:`euler_bin_volumes`) before the eigenvector average;
            ``"plain"`` is the reference URSONet average of the probabilities alone, which is
            biased towards pitch = +-90 deg where the Euler grid is denser.
        duplicate_tol: ``|q_i . q_j| > 1 - duplicate_tol`` marks bin ``j`` as a repeat of ``i``.

    >>> coder = OrientationBinCoder(num_bins=10)
    >>> from pepso_lightning.pose.quaternion import quaternion_angle_deg, random_quaternions
    >>> q = random_quaternions(3, generator=torch.Generator().manual_seed(1))
    >>> bool((quaternion_angle_deg(coder.decode(coder.encode(q)), q) < 1.0).all())
    True
    """

    bin_quaternions: Tensor
    mask: Tensor
    kept_index: Tensor
    decode_weights: Tensor

    def __init__(
        self,
        num_bins: int = 24,
        beta: float = 6.0,
        decoding: str = "volume_weighted",
        duplicate_tol: float = 1e-6,
    ) -> None:
        super().__init__()
        if isinstance(num_bins, bool) or not isinstance(num_bins, int) or num_bins < 2:
            raise ValueError(f"num_bins must be an int >= 2, got {num_bins!r}")
        if not beta > 0:
            raise ValueError(f"beta must be > 0, got {beta!r}")
        if decoding not in ("volume_weighted", "plain"):
            raise ValueError(f"decoding must be 'volume_weighted' or 'plain', got {decoding!r}")
        self.num_bins = num_bins
        self.beta = float(beta)
        self.decoding = decoding
        self.variance = soft_bin_variance(num_bins, beta)
        bins, mask, volumes = _bins_and_mask(num_bins, float(duplicate_tol))
        kept_index = torch.nonzero(mask).squeeze(1)
        if decoding == "volume_weighted":
            kept_volumes = volumes.index_select(0, kept_index)
            decode_weights = kept_volumes / kept_volumes.mean()
        else:
            decode_weights = torch.ones(kept_index.numel(), dtype=torch.float64)
        self.register_buffer("bin_quaternions", bins.to(torch.float32))
        self.register_buffer("mask", mask)
        self.register_buffer("kept_index", kept_index)
        self.register_buffer("decode_weights", decode_weights.to(torch.float32))

    @property
    def total_bins(self) -> int:
        """``N**3``: the number of logits an orientation head outputs."""
        return self.num_bins**3

    @property
    def num_distinct_bins(self) -> int:
        """Bins left after masking duplicates."""
        return int(self.kept_index.numel())

    def kept_bins(self) -> Tensor:
        """Quaternions of the unmasked bins ``[M_kept, 4]``."""
        return self.bin_quaternions.index_select(0, self.kept_index)

    def encode(self, q: Tensor) -> Tensor:
        """Soft targets ``[B, N**3]`` (zero on masked bins) of quaternions ``[B, 4]``."""
        return soft_bin_targets(q, self.bin_quaternions, self.variance, self.mask)

    def encode_kept(self, q: Tensor) -> Tensor:
        """Soft targets over the unmasked bins only ``[B, M_kept]``."""
        return soft_bin_targets(q, self.kept_bins(), self.variance)

    def decode_kept(self, probabilities: Tensor) -> Tensor:
        """Quaternions ``[B, 4]`` of probabilities over the unmasked bins ``[B, M_kept]``."""
        weights = probabilities.float() * self.decode_weights
        return weighted_quaternion_average(weights, self.kept_bins())

    def decode(self, probabilities: Tensor) -> Tensor:
        """Quaternions ``[B, 4]`` of bin probabilities ``[B, N**3]`` (masked bins ignored)."""
        return self.decode_kept(probabilities.index_select(-1, self.kept_index))

    def log_probabilities(self, logits: Tensor) -> Tensor:
        """``log_softmax`` over the unmasked bins ``[B, M_kept]`` of head logits ``[B, N**3]``."""
        return torch.log_softmax(logits.index_select(-1, self.kept_index).float(), dim=-1)

    def decode_logits(self, logits: Tensor) -> Tensor:
        """Quaternions ``[B, 4]`` of head logits ``[B, N**3]``: softmax over unmasked bins, then average."""
        return self.decode_kept(self.log_probabilities(logits).exp())

    def extra_repr(self) -> str:
        return (
            f"num_bins={self.num_bins}, beta={self.beta}, decoding={self.decoding!r}, "
            f"distinct_bins={self.num_distinct_bins}"
        )
