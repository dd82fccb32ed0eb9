"""The real pipeline (URSONet + SpacecraftDataModule + PSOSlackCallback) under 2-process CPU DDP (gloo):
the same swarm on both ranks at every epoch end, a checkpoint that resumes on 2 processes and on 1 (the
particle count changes: warned resize), and validation metrics equal to one process's over the same data."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch

from pepso_lightning.data import SpacecraftDataModule

SCRIPT = Path(__file__).with_name("train_run.py")
pytestmark = [pytest.mark.slow, pytest.mark.distributed]


def run(out: Path, data: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(out), str(data), *args], capture_output=True, text=True, timeout=600, env=env
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def swarm(out: Path, rank: int, epoch: int) -> dict:
    return torch.load(out / f"swarm_rank{rank}_epoch{epoch}.pt", weights_only=True)


def load_script():
    spec = importlib.util.spec_from_file_location("reliability_train_run", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_urso_net_ddp_swarm_resume_on_one_and_two_processes_and_metrics(tmp_path, tiny_dataset):
    train_run = load_script()
    assert_equal_tree = train_run.assert_equal_tree
    first = tmp_path / "ddp"
    run(first, tiny_dataset, "--devices", "2", "--epochs", "2")
    for epoch in range(2):
        assert_equal_tree(swarm(first, 0, epoch), swarm(first, 1, epoch), f"epoch {epoch}")
    # 20 training images over 2 ranks = 10 each = 3 batches (4, 4, 2) per rank: 6 global particles.
    assert swarm(first, 0, 1)["position"].shape == (6, 4) and swarm(first, 0, 1)["evaluated"].all()
    checkpoint = first / "ckpt" / "last.ckpt"
    assert torch.load(checkpoint, weights_only=True)["global_step"] == 6

    two = tmp_path / "resumed_on_2"
    run(two, tiny_dataset, "--devices", "2", "--epochs", "3", "--from", str(checkpoint), "--validate")
    assert_equal_tree(swarm(two, 0, 2), swarm(two, 1, 2), "resumed epoch 2")
    assert swarm(two, 0, 2)["iteration"] == 3 and swarm(two, 0, 2)["position"].shape == (6, 4)

    one = tmp_path / "resumed_on_1"
    proc = run(one, tiny_dataset, "--devices", "1", "--epochs", "3", "--from", str(checkpoint))
    assert "the swarm has 6 particles x 4 values but this run has 5 batches per epoch (all ranks) x batch size 4" in (
        proc.stdout + proc.stderr
    )
    resized = swarm(one, 0, 2)
    assert resized["position"].shape == (5, 4) and resized["iteration"] == 3
    assert torch.isfinite(resized["best_fitness"]).all()

    # Validation after the 2-process fit: both ranks report the metrics of all the validation samples.
    per_rank = [torch.load(two / f"val_rank{r}.pt", weights_only=True) for r in range(2)]
    assert per_rank[0] == per_rank[1]
    model = train_run.make_model()
    model.load_state_dict(torch.load(two / "final.pt", weights_only=True)["model"])
    dm = SpacecraftDataModule(tiny_dataset, image_size=(64, 48), batch_size=4, seed=0)
    trainer = pl.Trainer(
        accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    (single,) = trainer.validate(model, datamodule=dm, verbose=False)
    assert len(dm.dataset("val")) == 2  # one sample per rank under DDP, both in one batch here
    for name in ("val/position_error_m", "val/orientation_error_deg", "val/esa_score", "val/loss"):
        assert per_rank[0][name] == pytest.approx(single[name], rel=1e-5, abs=1e-6), name
