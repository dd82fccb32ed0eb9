"""Training logs once per epoch, with the same epoch means that per-step logging gave."""

from __future__ import annotations

import csv

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger
from torch.utils.data import DataLoader

from pepso_lightning.pose import URSONet

SMALL = dict(backbone="resnet18_half", image_size=(64, 48), head_width=32, num_bins=6)


class Recording(URSONet):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.steps: list[tuple[int, int, dict, torch.Tensor, torch.Tensor]] = []
        self.logs_in_steps = 0
        self._in_step = False

    def log(self, *args, **kwargs):
        self.logs_in_steps += self._in_step
        return super().log(*args, **kwargs)

    def training_step(self, batch, batch_idx):
        self._in_step = True
        try:
            losses, position, _ = self.compute_losses(batch, self.batch_slack(batch, "train"))
            self.steps.append(
                (
                    self.current_epoch,
                    len(batch["image"]),
                    {k: v.item() for k, v in losses.items()},
                    position,
                    batch["position"],
                )
            )
            return super().training_step(batch, batch_idx)
        finally:
            self._in_step = False


def test_epoch_means_are_batch_weighted_and_nothing_is_logged_per_step(blob_dataset_factory, tmp_path):
    torch.manual_seed(0)
    model = Recording(**SMALL)
    model.eval()  # BatchNorm in eval: compute_losses twice per step gives the same numbers
    model.train = lambda mode=True: model  # keep it so under the Trainer too
    trainer = pl.Trainer(
        accelerator="cpu",
        max_epochs=2,
        logger=CSVLogger(tmp_path, name="run"),
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_val_batches=0,
        num_sanity_val_steps=0,
    )
    trainer.fit(model, DataLoader(blob_dataset_factory(8), batch_size=3))  # batches of 3, 3, 2
    assert model.logs_in_steps == 0
    with open(tmp_path / "run" / "version_0" / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("train/loss")]
    assert [int(r["epoch"]) for r in rows] == [0, 1]
    for epoch, row in enumerate(rows):
        steps = [s for s in model.steps if s[0] == epoch]
        assert [b for _, b, _, _, _ in steps] == [3, 3, 2]
        for name in ("loss", "loss_position", "loss_orientation"):
            weighted = sum(b * losses[name] for _, b, losses, _, _ in steps) / 8
            assert float(row[f"train/{name}"]) == pytest.approx(weighted, rel=1e-5), name
        errors = torch.cat([(p - t).norm(dim=1) for _, _, _, p, t in steps])
        assert float(row["train/position_error_m"]) == pytest.approx(errors.mean().item(), rel=1e-5)
