"""2-process DDP run of SpacecraftDataModule(train_batches="fixed") with PSOSlackCallback.

Usage: python ddp_fixed_batches.py DATA_DIR OUT. Each rank saves OUT/rank{r}.pt: per step
(epoch, batch identity, sample ids), and its swarm's particle count.
"""

from __future__ import annotations

import sys
from pathlib import Path

import lightning.pytorch as pl
import torch

from pepso_lightning import PSOSlackCallback
from pepso_lightning.data import SpacecraftDataModule


class Recorder(pl.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.ones(1))
        self.steps: list[tuple[int, int, list[str]]] = []

    def training_step(self, batch, batch_idx):
        self.steps.append((self.current_epoch, batch["pso_particle"], list(batch["sample_id"])))
        return (self.weight * batch["image"].mean(dim=(1, 2, 3)) * (1 + batch["pso_slack"] / 100)).mean() ** 2

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def main() -> None:
    data_dir, out = Path(sys.argv[1]), Path(sys.argv[2])
    torch.set_num_threads(1)
    pso = PSOSlackCallback(seed=0, history_file=None)
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=2,
        strategy="ddp",
        max_epochs=3,
        callbacks=[pso],
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_val_batches=0,
        num_sanity_val_steps=0,
    )
    model = Recorder()
    trainer.fit(model, datamodule=SpacecraftDataModule(data_dir, batch_size=2, seed=3, train_batches="fixed"))
    torch.save({"steps": model.steps, "particles": pso.swarm.num_particles}, out / f"rank{trainer.global_rank}.pt")


if __name__ == "__main__":
    main()
