"""Toys for the callback tests: a tiny dict-batch model that records what the callback gave it."""

from __future__ import annotations

import lightning.pytorch as pl
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler

from support import quiet_trainer


class DictData(Dataset):
    def __init__(self, n: int = 30, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randn(n, 3, generator=g)
        self.y = self.x.sum(1, keepdim=True) + 0.1 * torch.randn(n, 1, generator=g)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"x": self.x[i], "y": self.y[i]}


class TupleData(DictData):
    def __getitem__(self, i: int):
        return self.x[i], self.y[i]


class RecordingModel(pl.LightningModule):
    """Uses the slack as an extra input and records slack and per-step losses."""

    def __init__(self, extra_outputs: bool = True) -> None:
        super().__init__()
        self.net = nn.Linear(4, 1)
        self.extra_outputs = extra_outputs
        self.seen_slack: list[tuple[int, int, torch.Tensor]] = []
        self.step_losses: list[tuple[int, int, float]] = []
        self.val_batches: list[dict] = []

    def training_step(self, batch, batch_idx):
        slack = batch["pso_slack"]
        self.seen_slack.append((self.current_epoch, batch_idx, slack.detach().clone()))
        pred = self.net(torch.cat([batch["x"], slack[:, None] / 20], dim=1))
        per_sample = (pred - batch["y"]).pow(2).squeeze(1)
        loss = per_sample.mean()
        self.step_losses.append((self.current_epoch, batch_idx, loss.item()))
        if not self.extra_outputs:
            return loss
        return {"loss": loss, "loss_a": 2 * loss, "loss_b": per_sample}

    def validation_step(self, batch, batch_idx):
        self.val_batches.append(dict(batch))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.05)


def make_trainer(callbacks, tmp_path=None, **kwargs) -> pl.Trainer:
    """A quiet 3-epoch Trainer (``support.quiet_trainer``) whose root folder is ``tmp_path``."""
    kwargs.setdefault("max_epochs", 3)
    return quiet_trainer(callbacks, default_root_dir=str(tmp_path) if tmp_path is not None else None, **kwargs)


def loader(batch_size: int = 4, n: int = 30, dataset=None, **kwargs) -> DataLoader:
    return DataLoader(dataset if dataset is not None else DictData(n), batch_size=batch_size, **kwargs)


class ShuffledFixedBatches(Sampler):
    """A batch sampler over fixed batches (lists of indices), served in a new seeded order every pass."""

    def __init__(self, batches: list[list[int]]) -> None:
        self.batches = batches
        self.passes = 0

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self):
        order = torch.randperm(len(self.batches), generator=torch.Generator().manual_seed(self.passes)).tolist()
        self.passes += 1
        return iter([self.batches[j] for j in order])
