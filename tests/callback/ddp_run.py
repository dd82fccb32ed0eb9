"""Run by test_distributed.py in a subprocess: 2-process CPU DDP (gloo) training with PSOSlackCallback.

Each rank saves its swarm at every epoch end to OUT/rank{r}_epoch{e}.pt; rank 0 saves a checkpoint.
Usage: python ddp_run.py OUT DEVICES MAX_EPOCHS [CKPT]
With PEPSO_IDENTITY=1 each batch carries its global identity (batch["pso_particle"]): fixed batches of
4 samples, rank r serving the r-th contiguous block of them, in a reshuffled order every epoch.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

sys.path[:0] = [str(Path(__file__).parent), str(Path(__file__).parents[1])]  # toys.py and support.py
from torch.utils.data import DataLoader  # noqa: E402
from toys import DictData, RecordingModel, ShuffledFixedBatches, loader  # noqa: E402

from pepso_lightning import PSOSlackCallback  # noqa: E402


class DumpSwarm(Callback):
    def __init__(self, pso: PSOSlackCallback, out: Path) -> None:
        self.pso, self.out = pso, out

    def on_train_epoch_end(self, trainer, pl_module):  # runs after the PSO callback's epoch end
        torch.save(self.pso.swarm.state_dict(), self.out / f"rank{trainer.global_rank}_epoch{trainer.current_epoch}.pt")


def rank_batches(rank: int, world: int) -> ShuffledFixedBatches:
    """Fixed batches of 4 of 32 samples; rank r serves the r-th contiguous block of batches (rank 0: 0-3 of 8,
    rank 1: 4-7), not the batch-index pattern j % world; the order is reshuffled every pass."""
    per_rank = 8 // world
    return ShuffledFixedBatches([list(range(4 * j, 4 * j + 4)) for j in range(rank * per_rank, (rank + 1) * per_rank)])


class Identified(DictData):
    def __getitem__(self, i):
        return {**super().__getitem__(i), "pso_particle": i // 4}


class IdentityData(pl.LightningDataModule):
    def train_dataloader(self) -> DataLoader:  # called once the processes are launched: ranks are known
        return DataLoader(Identified(32), batch_sampler=rank_batches(self.trainer.global_rank, self.trainer.world_size))


def main() -> None:
    out, devices, max_epochs = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    ckpt = sys.argv[4] if len(sys.argv) > 4 else None
    out.mkdir(parents=True, exist_ok=True)
    pl.seed_everything(0, verbose=False)
    pso = PSOSlackCallback(seed=3)
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=devices,
        strategy="ddp" if devices > 1 else "auto",
        max_epochs=max_epochs,
        callbacks=[pso, DumpSwarm(pso, out), ModelCheckpoint(dirpath=out / "ckpt", save_last=True, save_top_k=0)],
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(out),
        use_distributed_sampler=not os.environ.get("PEPSO_IDENTITY"),  # the identity loader splits by rank itself
    )
    model = RecordingModel()
    if os.environ.get("PEPSO_IDENTITY"):
        trainer.fit(model, datamodule=IdentityData(), ckpt_path=ckpt)
    else:
        trainer.fit(model, loader(n=32, batch_size=4), ckpt_path=ckpt)
    steps = torch.tensor([(e, k, float(s.sum())) for e, k, s in model.seen_slack])
    torch.save(steps, out / f"rank{trainer.global_rank}_slack.pt")
    metric = trainer.callback_metrics["pso/global_best_fitness"]
    torch.save(metric, out / f"rank{trainer.global_rank}_metric.pt")


if __name__ == "__main__":
    main()
