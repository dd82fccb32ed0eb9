import math

import pytest
import torch

from pepso_lightning.pose.orientation import (
    OrientationBinCoder,
    duplicate_bin_mask,
    euler_bin_quaternions,
    euler_bin_volumes,
    soft_bin_targets,
    soft_bin_variance,
)
from pepso_lightning.pose.quaternion import (
    canonical_quaternion,
    quaternion_angle_deg,
    quaternion_from_euler,
    quaternion_multiply,
    quaternion_to_matrix,
    random_quaternions,
    weighted_quaternion_average,
)


def _rot(axis: str, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)
    if axis == "y":
        return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)


@pytest.mark.parametrize("angles", [(0.3, -0.7, 1.9), (-2.5, 1.2, -0.4), (3.0, -1.5, 0.1)])
def test_euler_is_the_aerospace_sequence_rz_ry_rx(angles):
    yaw, pitch, roll = angles
    q = quaternion_from_euler(
        torch.tensor(yaw, dtype=torch.float64),
        torch.tensor(pitch, dtype=torch.float64),
        torch.tensor(roll, dtype=torch.float64),
    )
    expected = _rot("z", yaw) @ _rot("y", pitch) @ _rot("x", roll)
    assert torch.allclose(quaternion_to_matrix(q), expected, atol=1e-12)
    assert q[3] >= 0


def test_multiply_composes_rotations_and_matrix_is_orthonormal():
    a, b = random_quaternions(2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    ra, rb = quaternion_to_matrix(a), quaternion_to_matrix(b)
    assert torch.allclose(quaternion_to_matrix(quaternion_multiply(a, b)), ra @ rb, atol=1e-12)
    assert torch.allclose(ra @ ra.T, torch.eye(3, dtype=torch.float64), atol=1e-12)


def test_random_quaternions_are_unit_canonical_and_seeded():
    q1 = random_quaternions(20000, generator=torch.Generator().manual_seed(0))
    q2 = random_quaternions(20000, generator=torch.Generator().manual_seed(0))
    assert torch.equal(q1, q2)
    assert torch.allclose(q1.norm(dim=1), torch.ones(20000), atol=1e-6)
    assert (q1[:, 3] >= 0).all()
    # Uniform on SO(3): the mean rotation angle is pi/2 + 2/pi rad = 126.5 deg (std 37 deg, so
    # the mean of 20000 draws has a standard error of 0.26 deg).
    identity = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    assert abs(float(quaternion_angle_deg(q1, identity).mean()) - math.degrees(math.pi / 2 + 2 / math.pi)) < 1.0


def test_canonicalize_keeps_rotation_and_sets_w_nonnegative():
    q = torch.tensor([[0.1, -0.2, 0.3, -0.9]])
    c = canonical_quaternion(q)
    assert c[0, 3] > 0 and torch.allclose(c, -q)


@pytest.mark.parametrize("n", [3, 4, 10, 24])
def test_distinct_bin_count_matches_the_grid_geometry(n):
    # Yaw and roll: n values with -180 == +180, so n - 1 distinct; pitch: n - 2 interior values,
    # and at each gimbal pole only yaw -+ roll matters: n - 1 distinct rotations per pole.
    mask = OrientationBinCoder(n).mask  # cached per process, shared with the other tests
    assert mask.numel() == n**3
    assert int(mask.sum()) == (n - 2) * (n - 1) ** 2 + 2 * (n - 1)


def test_masked_bins_repeat_a_kept_bin_and_kept_bins_are_distinct():
    bins = euler_bin_quaternions(10, dtype=torch.float64)
    mask = duplicate_bin_mask(bins)
    kept, dropped = bins[mask], bins[~mask]
    assert ((dropped @ kept.T).abs().max(dim=1).values > 1 - 1e-9).all()
    gram = (kept @ kept.T).abs() - torch.eye(kept.shape[0], dtype=torch.float64) * 2
    assert gram.max() < 1 - 1e-6


def test_duplicate_detection_is_numeric_not_special_cased():
    q = random_quaternions(3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    extended = torch.cat((q, -q[1:2]))  # the same rotation as q[1], opposite sign
    assert duplicate_bin_mask(extended).tolist() == [True, True, True, False]


def test_bin_volumes_sum_to_the_volume_of_so3_and_vanish_on_masked_bins():
    for n in (6, 10):
        volumes = euler_bin_volumes(n)
        mask = duplicate_bin_mask(euler_bin_quaternions(n, dtype=torch.float64))
        assert math.isclose(float(volumes.sum()), 8 * math.pi**2, rel_tol=1e-9)
        assert float(volumes[~mask].abs().max()) == 0.0
        assert (volumes[mask] > 0).all()


def test_soft_targets_follow_the_formula_on_unmasked_bins():
    coder = OrientationBinCoder(num_bins=6, beta=6.0)
    q = random_quaternions(2, generator=torch.Generator().manual_seed(5))
    targets = coder.encode(q)
    assert torch.allclose(targets.sum(dim=1), torch.ones(2), atol=1e-5)
    assert float(targets[:, ~coder.mask].abs().max()) == 0.0
    dot = (q @ coder.bin_quaternions.T).abs().clamp(max=1.0)
    raw = torch.exp(-2 * (torch.arccos(dot) / math.pi) ** 2 / soft_bin_variance(6, 6.0)) * coder.mask
    assert torch.allclose(targets, raw / raw.sum(dim=1, keepdim=True), atol=1e-6)
    assert torch.allclose(coder.encode_kept(q), targets[:, coder.mask], atol=1e-6)


def test_soft_target_peaks_on_the_bin_itself():
    bins = euler_bin_quaternions(8)
    mask = duplicate_bin_mask(bins)
    index = int(torch.nonzero(mask)[100])
    p = soft_bin_targets(bins[index : index + 1], bins, soft_bin_variance(8), mask)
    assert int(p.argmax()) == index


def test_weighted_average_of_rotations_about_one_axis():
    angles = torch.tensor([0.2, 0.4])
    q = quaternion_from_euler(angles, torch.zeros(2), torch.zeros(2))
    mean = weighted_quaternion_average(torch.tensor([[0.5, 0.5], [1.0, 0.0]]), q)
    expected = quaternion_from_euler(torch.tensor([0.3, 0.2]), torch.zeros(2), torch.zeros(2))
    assert quaternion_angle_deg(mean, expected).max() < 1e-3
    # Sign blind: flipping an input quaternion does not change the average.
    flipped = weighted_quaternion_average(torch.tensor([[0.5, 0.5]]), q * torch.tensor([[1.0], [-1.0]]))
    assert quaternion_angle_deg(flipped, expected[:1]).item() < 1e-3


def _round_trip(coder: OrientationBinCoder, n: int) -> torch.Tensor:
    q = random_quaternions(n, generator=torch.Generator().manual_seed(0))
    return torch.cat([quaternion_angle_deg(coder.decode(coder.encode(c)), c) for c in q.split(500)])


def test_round_trip_bounds_documented_in_pose_md():
    # docs/POSE.md: N = 24 volume-weighted decoding mean 0.010 / max 0.125 deg; N = 10 mean 0.18 /
    # max 0.39 deg; the plain (reference) average at N = 10: mean 6.9 / max 10.4 deg.
    errors_24 = _round_trip(OrientationBinCoder(24), 1000)
    assert errors_24.mean() < 0.05 and errors_24.max() < 0.3
    errors_10 = _round_trip(OrientationBinCoder(10), 2000)
    assert errors_10.mean() < 0.3 and errors_10.max() < 0.6
    plain_10 = _round_trip(OrientationBinCoder(10, decoding="plain"), 2000)
    assert 4.0 < plain_10.mean() < 9.0 and plain_10.max() < 12.0


def test_coder_buffers_move_with_the_module_and_are_saved():
    coder = OrientationBinCoder(num_bins=5)
    state = coder.state_dict()
    assert set(state) == {"bin_quaternions", "mask", "kept_index", "decode_weights"}
    assert coder.double().decode_weights.dtype == torch.float64


@pytest.mark.parametrize(
    "kwargs, match",
    [({"num_bins": 1}, "num_bins"), ({"beta": 0.0}, "beta"), ({"decoding": "mean"}, "decoding")],
)
def test_coder_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OrientationBinCoder(**kwargs)
