"""Run by the reliability tests in a subprocess: URSONet + SpacecraftDataModule + PSOSlackCallback on a
tiny synthetic set (CPU, deterministic), checkpointing every few steps and at every epoch end, and
optionally killing itself with SIGKILL at a chosen point.

    python train_run.py OUT DATA [--kill HOOK:N] [--resume | --from CKPT] [--epochs 3] [--devices 1] [--validate]

HOOK (N is the trainer's global step, or the epoch for ``epoch_end``):
    batch_start  before training step N+1 (the batch is fetched, the swarm moved, no optimiser step)
    batch_end    after step N, before that step's checkpoint is written (checkpoint callbacks run last)
    epoch_end    in the training-epoch end of epoch N, after the PSO epoch end, before checkpoints
    validation   at the first validation batch after step N
    save         in the middle of writing ``last.ckpt`` at step N (half of its bytes on disk)

Writes ``OUT/steps.jsonl`` (one line per training step: global step, epoch, batch index, sample ids,
slack sum; appended by every run) and, when training completes, ``OUT/final.pt`` (model weights,
optimiser state, PSO state), and each rank's swarm at every epoch end (``OUT/swarm_rank{r}_epoch{e}.pt``).
With ``--resume`` it continues from ``OUT/ckpt/last.ckpt``; ``--validate`` saves each rank's validation
metrics after fitting (``OUT/val_rank{r}.pt``).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import sys
from pathlib import Path

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

sys.path.insert(0, str(Path(__file__).parents[1]))  # run as a script: tests/support.py
from pepso_lightning import PSOSlackCallback  # noqa: E402
from pepso_lightning.data import SpacecraftDataModule  # noqa: E402
from pepso_lightning.pose import URSONet  # noqa: E402
from pepso_lightning.runs.checkpoint import AtomicCheckpointIO  # noqa: E402
from support import tiny_ursonet  # noqa: E402

HOOKS = ("batch_start", "batch_end", "epoch_end", "validation", "save")


def die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


class Killer(Callback):
    def __init__(self, hook: str | None, at: int) -> None:
        self.hook, self.at = hook, at

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.hook == "batch_start" and trainer.global_step == self.at:
            die()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.hook == "batch_end" and trainer.global_step == self.at:
            die()

    def on_train_epoch_end(self, trainer, pl_module):
        if self.hook == "epoch_end" and trainer.current_epoch == self.at:
            die()

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        if self.hook == "validation" and trainer.global_step == self.at and not trainer.sanity_checking:
            die()


class StepLog(Callback):
    """Appends what each training step trained on (after the PSO callback wrote the slack)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        line = json.dumps(
            {
                "step": trainer.global_step,
                "epoch": trainer.current_epoch,
                "batch_idx": batch_idx,
                "ids": list(batch["sample_id"]),
                "slack": float(batch["pso_slack"].double().sum()),
            }
        )
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
        try:
            os.write(fd, (line + "\n").encode())  # one write: a kill never leaves half a line
        finally:
            os.close(fd)


class DumpSwarm(Callback):
    """Each rank saves its swarm at every epoch end (after the PSO callback's epoch end)."""

    def __init__(self, pso: PSOSlackCallback, out: Path) -> None:
        self.pso, self.out = pso, out

    def on_train_epoch_end(self, trainer, pl_module):
        path = self.out / f"swarm_rank{trainer.global_rank}_epoch{trainer.current_epoch}.pt"
        torch.save(self.pso.swarm.state_dict(), path)


class KillingCheckpointIO(AtomicCheckpointIO):
    """Writes half of ``last.ckpt``'s bytes at step ``at`` and dies (inside the atomic writer)."""

    def __init__(self, at: int | None) -> None:
        super().__init__()
        self.at = at

    def save_checkpoint(self, checkpoint, path, storage_options=None):
        if self.at is None or checkpoint.get("global_step") != self.at or Path(path).name != "last.ckpt":
            return super().save_checkpoint(checkpoint, path, storage_options)
        real_save = torch.save

        def half_then_die(obj, f, *args, **kwargs):
            buffer = io.BytesIO()
            real_save(obj, buffer, *args, **kwargs)
            data = buffer.getvalue()
            f.write(data[: len(data) // 2])
            f.flush()
            os.fsync(f.fileno())
            die()

        torch.save = half_then_die
        try:
            return super().save_checkpoint(checkpoint, path, storage_options)
        finally:
            torch.save = real_save


def assert_equal_tree(a, b, path="") -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.shape == b.shape and a.dtype == b.dtype, path
        assert torch.equal(a, b) or (
            a.is_floating_point() and torch.equal(a.isnan(), b.isnan()) and torch.equal(a.nan_to_num(), b.nan_to_num())
        ), path
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{path}: keys {sorted(map(str, a))} != {sorted(map(str, b))}"
        for key in a:
            assert_equal_tree(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_equal_tree(x, y, f"{path}[{i}]")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def make_model() -> URSONet:
    return tiny_ursonet()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("out", type=Path)
    parser.add_argument("data", type=Path)
    parser.add_argument("--kill", default=None, help="HOOK:N")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--devices", type=int, default=1)
    parser.add_argument("--from", dest="from_ckpt", default=None, help="resume from this checkpoint")
    parser.add_argument("--validate", action="store_true", help="validate after fitting, save the metrics")
    args = parser.parse_args()
    hook, at = (None, -1)
    if args.kill:
        hook, _, n = args.kill.partition(":")
        assert hook in HOOKS, hook
        at = int(n)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out / "ckpt"

    torch.set_num_threads(1)  # the test machine's 2 cores are shared: intra-op threads only spin
    pl.seed_everything(0, workers=True, verbose=False)
    model = make_model()
    data = SpacecraftDataModule(args.data, image_size=(64, 48), batch_size=4, augment=True, seed=0, cache="memory")
    pso = PSOSlackCallback(
        omega=0.5, omega_damp=0.5, fitness_keys=("loss", "loss_position", "loss_orientation"), seed=3, history_file=None
    )
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=args.devices,
        strategy="ddp" if args.devices > 1 else "auto",
        max_epochs=args.epochs,
        deterministic=True,
        limit_val_batches=1,
        num_sanity_val_steps=0,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(out),
        plugins=[KillingCheckpointIO(at if hook == "save" else None)],
        callbacks=[
            pso,
            DumpSwarm(pso, out),
            StepLog(out / "steps.jsonl"),
            Killer(hook, at),
            # Both write last.ckpt (no "-v1" versions): it is always the newest checkpoint.
            ModelCheckpoint(
                dirpath=ckpt_dir,
                filename="{step}",
                every_n_train_steps=3,
                save_top_k=-1,
                save_last=True,
                enable_version_counter=False,
            ),
            ModelCheckpoint(
                dirpath=ckpt_dir,
                filename="{epoch}",
                every_n_epochs=1,
                save_top_k=-1,
                save_last=True,
                enable_version_counter=False,
            ),
        ],
    )
    ckpt_path = args.from_ckpt or (str(ckpt_dir / "last.ckpt") if args.resume else None)
    trainer.fit(model, datamodule=data, ckpt_path=ckpt_path)
    if args.validate:
        (metrics,) = trainer.validate(model, datamodule=data, verbose=False)
        torch.save({k: float(v) for k, v in metrics.items()}, out / f"val_rank{trainer.global_rank}.pt")
    if trainer.is_global_zero:
        torch.save(
            {
                "model": model.state_dict(),
                "optimizer": trainer.optimizers[0].state_dict(),
                "pso": pso.state_dict(),
                "global_step": trainer.global_step,
            },
            out / "final.pt",
        )


if __name__ == "__main__":
    main()
