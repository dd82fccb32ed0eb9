"""Tiny generated pose data for the pose tests: no files, no downloads, deterministic."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import Dataset

from pepso_lightning.pose.quaternion import quaternion_from_euler

# Four well separated attitudes (yaw, pitch, roll in degrees); each has its own blob colour.
ATTITUDES_DEG = ((0.0, 0.0, 0.0), (90.0, 20.0, 0.0), (-60.0, -30.0, 45.0), (150.0, 10.0, -120.0))
COLOURS = ((1.0, 0.2, 0.2), (0.2, 1.0, 0.2), (0.2, 0.4, 1.0), (1.0, 1.0, 0.3))


class BlobPoseDataset(Dataset):
    """Images of a coloured disc whose pixel position and radius follow the projected position
    and whose colour and cross-bar orientation follow one of four attitudes.

    Samples are dicts in the team batch format (image [3, H, W] in [0, 1], position [3] m,
    quaternion [4] scalar-last w >= 0, camera_matrix [3, 3], sample_id str).
    """

    def __init__(self, size: int = 64, width: int = 64, height: int = 48, seed: int = 0) -> None:
        generator = torch.Generator().manual_seed(seed)
        self.width, self.height = width, height
        focal = float(width)
        self.camera_matrix = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
        depth = 6.0 + 8.0 * torch.rand(size, generator=generator)
        lateral = (torch.rand(size, 2, generator=generator) - 0.5) * 0.5 * depth.unsqueeze(1)
        self.positions = torch.cat((lateral, depth.unsqueeze(1)), dim=1)
        self.attitude_index = torch.randint(0, len(ATTITUDES_DEG), (size,), generator=generator)
        angles = torch.tensor(ATTITUDES_DEG).deg2rad()
        self.attitudes = quaternion_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
        noise = 0.05 * torch.rand(size, 3, height, width, generator=generator)
        ys, xs = torch.meshgrid(torch.arange(height) + 0.5, torch.arange(width) + 0.5, indexing="ij")
        images = noise
        for i in range(size):
            x, y, z = self.positions[i].tolist()
            u, v = focal * x / z + width / 2, focal * y / z + height / 2
            radius = 0.12 * width * 8.0 / z
            inside = ((xs - u) ** 2 + (ys - v) ** 2) <= radius**2
            k = int(self.attitude_index[i])
            colour = torch.tensor(COLOURS[k]).view(3, 1, 1)
            images[i] = torch.where(inside, colour.expand(3, height, width), images[i])
        self.images = images.clamp(0.0, 1.0)

    def __len__(self) -> int:
        return self.images.shape[0]

    def __getitem__(self, index: int) -> dict:
        return {
            "image": self.images[index],
            "position": self.positions[index],
            "quaternion": self.attitudes[int(self.attitude_index[index])],
            "camera_matrix": self.camera_matrix,
            "sample_id": f"blob_{index:04d}",
        }


@pytest.fixture
def blob_dataset_factory():
    return BlobPoseDataset


def pose_batch(batch_size: int = 4, width: int = 64, height: int = 48, seed: int = 0) -> dict:
    """One random batch in the team format (for shape and wiring tests)."""
    generator = torch.Generator().manual_seed(seed)
    q = torch.randn(batch_size, 4, generator=generator)
    q = q / q.norm(dim=1, keepdim=True)
    q = q * torch.where(q[:, 3:] < 0, -1.0, 1.0)
    position = torch.cat(
        (torch.randn(batch_size, 2, generator=generator), 5 + 10 * torch.rand(batch_size, 1, generator=generator)),
        dim=1,
    )
    return {
        "image": torch.rand(batch_size, 3, height, width, generator=generator),
        "position": position,
        "quaternion": q,
        "sample_id": [f"s{i}" for i in range(batch_size)],
    }


@pytest.fixture
def batch_factory():
    return pose_batch
