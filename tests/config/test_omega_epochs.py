"""The README says from which epoch a sweep over w can differ: the slack of every particle is the
same for any w in epochs 0 and 1 (unmoved, then moved from zero velocity, which w multiplies) and
first differs in epoch 2."""

from __future__ import annotations

import lightning.pytorch as pl
import torch
from torch.utils.data import DataLoader, Dataset

from pepso_lightning import PSOSlackCallback


class _Sums(Dataset):
    def __len__(self) -> int:
        return 32

    def __getitem__(self, i: int) -> dict:
        x = torch.randn(3, generator=torch.Generator().manual_seed(i))
        return {"x": x, "y": x.sum(0, keepdim=True)}


class _Linear(pl.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Linear(4, 1)

    def training_step(self, batch: dict, batch_idx: int) -> dict:
        pred = self.net(torch.cat([batch["x"], batch["pso_slack"][:, None] / 20], 1))
        return {"loss": ((pred - batch["y"]) ** 2).mean()}

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def test_cases_differ_from_epoch_2_on():
    positions = {}
    for omega in (0.5, 0.1):
        pl.seed_everything(0, verbose=False)
        callback = PSOSlackCallback(omega=omega, omega_damp=0.5)
        trainer = pl.Trainer(
            max_epochs=3,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            callbacks=[callback],
        )
        trainer.fit(_Linear(), DataLoader(_Sums(), batch_size=4))
        positions[omega] = callback.history()["positions"]
    a, b = positions[0.5], positions[0.1]
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[2], b[2])
