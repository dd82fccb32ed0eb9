"""PSOSlackCallback under 2-process CPU DDP (gloo), and resuming its checkpoint on 1 and 2 processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).with_name("ddp_run.py")
pytestmark = [pytest.mark.slow, pytest.mark.distributed]


def run(out: Path, devices: int, max_epochs: int, ckpt: Path | None = None, identity: bool = False) -> None:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}  # 2 processes on 2 cores
    if identity:
        env["PEPSO_IDENTITY"] = "1"
    cmd = [sys.executable, str(SCRIPT), str(out), str(devices), str(max_epochs)] + ([str(ckpt)] if ckpt else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def load(path: Path) -> dict:
    return torch.load(path, weights_only=True)


def assert_same_swarm(a: dict, b: dict) -> None:
    for key, value in a.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, b[key]), key
        else:
            assert value == b[key], key


def assert_one_global_swarm_of_8_scored_particles(out: Path, epochs: int = 3) -> dict:
    """Both ranks hold the same swarm after every epoch; the last one has 8 scored particles."""
    for epoch in range(epochs):
        assert_same_swarm(load(out / f"rank0_epoch{epoch}.pt"), load(out / f"rank1_epoch{epoch}.pt"))
    final = load(out / f"rank0_epoch{epochs - 1}.pt")
    assert final["position"].shape == (8, 4)
    assert final["evaluated"].all() and torch.isfinite(final["best_fitness"]).all()
    assert final["global_best_fitness"] == final["best_fitness"].min()
    return final


def test_two_ranks_hold_the_same_global_swarm_every_epoch(tmp_path):
    run(tmp_path, devices=2, max_epochs=3)
    # 32 samples / 2 ranks / batch 4 = 4 batches per rank -> 8 global particles, all scored.
    final = assert_one_global_swarm_of_8_scored_particles(tmp_path)
    # Each rank fed its own particles: rank r at batch k got particle k*2+r (epoch 0: initial positions).
    slack0, slack1 = load(tmp_path / "rank0_slack.pt"), load(tmp_path / "rank1_slack.pt")
    assert not torch.equal(slack0[:, 2], slack1[:, 2])
    # Metrics agree across ranks (the swarm is identical, nothing to reduce).
    assert load(tmp_path / "rank0_metric.pt") == load(tmp_path / "rank1_metric.pt")
    checkpoint = torch.load(tmp_path / "ckpt" / "last.ckpt", weights_only=True)
    (state,) = [v for k, v in checkpoint["callbacks"].items() if k.startswith("PSOSlackCallback")]
    assert_same_swarm(state["swarm"], final)


@pytest.mark.parametrize("devices", [1, 2])
def test_ddp_checkpoint_resumes_on_one_or_two_processes(tmp_path, devices):
    run(tmp_path / "first", devices=2, max_epochs=2)
    ckpt = tmp_path / "first" / "ckpt" / "last.ckpt"
    run(tmp_path / "resumed", devices=devices, max_epochs=3, ckpt=ckpt)
    before = load(tmp_path / "first" / "rank0_epoch1.pt")
    after = load(tmp_path / "resumed" / "rank0_epoch2.pt")
    # Same global particle count (8) either way: 4 batches on each of 2 ranks, or 8 on one.
    assert after["position"].shape == before["position"].shape == (8, 4)
    assert after["iteration"] == 3 and after["global_best_fitness"] <= before["global_best_fitness"]
    if devices == 2:
        assert_same_swarm(
            load(tmp_path / "resumed" / "rank0_epoch2.pt"), load(tmp_path / "resumed" / "rank1_epoch2.pt")
        )


def test_batch_identities_stay_global_under_ddp(tmp_path):
    run(tmp_path, devices=2, max_epochs=3, identity=True)
    # 8 fixed batches, 4 per rank (rank 0 serves batches 0-3, rank 1 batches 4-7, unlike the batch-index
    # rule's k * 2 + r): 8 global particles, all scored, each taken from the rank that served it.
    assert_one_global_swarm_of_8_scored_particles(tmp_path)
    # Epoch 0 feeds each particle at its start: the slack sum seen for batch j is particle j's start.
    start = load(tmp_path / "rank0_epoch0.pt")["position"]
    for rank in (0, 1):
        seen = load(tmp_path / f"rank{rank}_slack.pt")  # (epoch, batch_idx, slack sum)
        sums = sorted(round(float(s), 4) for e, _, s in seen.tolist() if e == 0)
        assert sums == sorted(round(float(start[j].sum()), 4) for j in range(4 * rank, 4 * rank + 4))
