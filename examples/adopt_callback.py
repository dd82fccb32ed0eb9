"""Adopting PE-PSO in your own Lightning model: a toy regression, no spacecraft involved.

The three lines that matter are marked ``# PE-PSO``: return dict batches, read the slack from the
batch, add the callback. Run it with ``python examples/adopt_callback.py``.
"""

from __future__ import annotations

import lightning.pytorch as pl
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from pepso_lightning import PSOSlackCallback


class NoisyLine(Dataset):
    """y = 3x - 1 plus noise; each sample is a dict, so the callback can add its slack to the batch."""

    def __init__(self, n: int = 256, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.x = torch.rand(n, 1, generator=g) * 4 - 2
        self.y = 3 * self.x - 1 + 0.1 * torch.randn(n, 1, generator=g)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"x": self.x[i], "y": self.y[i]}  # PE-PSO: dict samples


class Regressor(pl.LightningModule):
    def __init__(self, lr: float = 0.05) -> None:
        super().__init__()
        self.lr = lr
        self.net = nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 1))

    def forward(self, x: torch.Tensor, slack: torch.Tensor) -> torch.Tensor:
        # The slack enters beside the input (the paper's Eq. 6), scaled to about [-1, 1].
        return self.net(torch.cat([x, slack[:, None] / 20.0], dim=1))

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        slack = batch.get("pso_slack", torch.zeros(len(batch["x"]), device=self.device))  # PE-PSO: read it
        loss = nn.functional.mse_loss(self(batch["x"], slack), batch["y"])
        self.log("train_loss", loss, prog_bar=True)
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.lr)


def main(max_epochs: int = 5, default_root_dir: str | None = None) -> tuple[pl.Trainer, PSOSlackCallback]:
    pl.seed_everything(0, verbose=False)
    pso = PSOSlackCallback(omega=0.3, omega_damp=0.5)
    trainer = pl.Trainer(
        max_epochs=max_epochs,
        callbacks=[pso],  # PE-PSO: add the callback
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=default_root_dir,
    )
    trainer.fit(Regressor(), DataLoader(NoisyLine(), batch_size=8, shuffle=True))
    return trainer, pso


if __name__ == "__main__":
    trainer, pso = main()
    print(f"particles x slack values: {tuple(pso.swarm.position.shape)}")
    print(f"inertia weight after {trainer.current_epoch} epochs: {pso.swarm.inertia:.5f}")
    print(f"global-best fitness (train loss): {pso.swarm.global_best_fitness.item():.4f}")
