"""Training-step time with and without PSOSlackCallback, same model, one process, interleaved.

Prints the median step time of each, their ratio, and the time spent inside the callback's two
per-batch hooks (measured directly, so it is not lost in the step's noise) as a fraction of a
step. Goal: <= 0.3% of a step of the demo's model.

    python benchmarks/callback_overhead.py                      # the demo's URSONet (resnet18_half), 128x96, batch 8
    python benchmarks/callback_overhead.py --arch resnet18 --batch-size 4   # a torchvision classifier instead
    python benchmarks/callback_overhead.py --device cuda --sync-debug   # also checks for host syncs
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import lightning.pytorch as pl
import torch
import torchvision
from lightning.pytorch.callbacks import Callback
from torch import nn
from torch.utils.data import DataLoader, Dataset

from pepso_lightning import PSOSlackCallback
from pepso_lightning.data.render import parse_size


def load() -> str:
    try:
        return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "load average n/a"


class Images(Dataset):
    def __init__(self, n: int, width: int, height: int) -> None:
        g = torch.Generator().manual_seed(0)
        self.x = torch.rand(n, 3, height, width, generator=g)
        self.y = torch.randn(n, 3, generator=g)
        self.position = torch.cat([torch.randn(n, 2, generator=g), 5 + 10 * torch.rand(n, 1, generator=g)], 1)
        q = torch.randn(n, 4, generator=g)
        self.quaternion = q / q.norm(dim=1, keepdim=True)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"image": self.x[i], "target": self.y[i], "position": self.position[i], "quaternion": self.quaternion[i]}


class Net(pl.LightningModule):
    def __init__(self, arch: str) -> None:
        super().__init__()
        backbone = getattr(torchvision.models, arch)(weights=None)
        backbone.fc = nn.Identity()
        self.backbone = backbone
        self.head = nn.LazyLinear(3)

    def training_step(self, batch, batch_idx):
        features = self.backbone(batch["image"])
        slack = batch.get("pso_slack")
        if slack is None:
            slack = torch.zeros(len(features), device=features.device)
        pred = self.head(torch.cat([features, slack[:, None] / 20], 1))
        return nn.functional.mse_loss(pred, batch["target"])

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=1e-3, momentum=0.9)


class StepTimer(Callback):
    """Time between consecutive batch starts: the whole step, data and every hook included."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self._last: float | None = None

    def on_train_epoch_start(self, trainer, pl_module):
        self._last = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if pl_module.device.type == "cuda":
            torch.cuda.synchronize()
        now = time.perf_counter()
        if self._last is not None and batch_idx > 1:  # skip warm-up steps of each epoch
            self.times.append(now - self._last)
        self._last = now


class TimedPSO(PSOSlackCallback):
    """The real callback, with the time inside its per-batch hooks recorded, step by step.

    ``hook_times[i]`` is step i's time in both hooks; the score of a step is told to the swarm at the
    next batch start, and the last step's of an epoch at the epoch end: that tell is timed too and
    counted in the last step.
    """

    hook_times: list[float]

    def _timed(self, fn, *args) -> float:
        start = time.perf_counter()
        fn(*args)
        return time.perf_counter() - start

    def on_train_batch_start(self, *args):
        self.hook_times.append(self._timed(super().on_train_batch_start, *args))

    def on_train_batch_end(self, *args):
        self.hook_times[-1] += self._timed(super().on_train_batch_end, *args)

    def on_train_epoch_end(self, *args):
        if self.hook_times:
            self.hook_times[-1] += self._timed(self._tell_unscored)  # the last step's score
        super().on_train_epoch_end(*args)


def demo_model(size: tuple[int, int]) -> pl.LightningModule:
    """The demo's URSONet (its CpuRecipe model settings, read now) at ``size``."""
    import dataclasses
    import inspect

    from pepso_lightning.pose import URSONet
    from pepso_lightning.runs.recipe import CpuRecipe

    demo = CpuRecipe.load()
    names = set(inspect.signature(URSONet.__init__).parameters) - {"self"}
    kwargs = {f.name: getattr(demo, f.name) for f in dataclasses.fields(demo) if f.name in names}
    return URSONet(**{**kwargs, "image_size": size})


def run(with_pso: bool, args, model: pl.LightningModule, data: DataLoader) -> tuple[list[float], list[float]]:
    timer = StepTimer()
    callbacks: list[Callback] = [timer]
    pso = None
    if with_pso:
        pso = TimedPSO(history_file=None, fitness_keys=args.fitness_keys)
        pso.hook_times = []
        callbacks.append(pso)
    trainer = pl.Trainer(
        accelerator=args.device,
        devices=1,
        max_epochs=1,
        limit_train_batches=args.steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=callbacks,
    )
    trainer.fit(model, data)
    return timer.times, (pso.hook_times if pso else [])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--arch", default="demo", help="'demo' (the demo's URSONet, default) or a torchvision model name, e.g. resnet18"
    )
    parser.add_argument("--size", default="128x96", help="input WIDTHxHEIGHT (default 128x96)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--steps", type=int, default=25, help="steps per run")
    parser.add_argument("--rounds", type=int, default=6, help="interleaved (without, with) pairs")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--sync-debug",
        action="store_true",
        help="CUDA only: error on any host-device synchronisation inside the callback's hooks",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    width, height = parse_size(args.size)
    pl.seed_everything(0, verbose=False)
    data = DataLoader(Images(args.steps * args.batch_size, width, height), batch_size=args.batch_size)
    if args.arch == "demo":
        model = demo_model((width, height))
        args.fitness_keys = ("loss", "loss_position", "loss_orientation")  # the paper's Eq. 5
    else:
        model = Net(args.arch)
        args.fitness_keys = ("loss",)
    if args.sync_debug:
        if args.device != "cuda":
            parser.error("--sync-debug needs --device cuda")
        original = PSOSlackCallback.on_train_batch_start, PSOSlackCallback.on_train_batch_end

        def strict(fn):
            def wrapped(self, *a):
                torch.cuda.set_sync_debug_mode("error")
                try:
                    return fn(self, *a)
                finally:
                    torch.cuda.set_sync_debug_mode("default")

            return wrapped

        PSOSlackCallback.on_train_batch_start = strict(original[0])  # type: ignore[method-assign]
        PSOSlackCallback.on_train_batch_end = strict(original[1])  # type: ignore[method-assign]

    run(False, args, model, data)  # warm-up (lazy layers, allocator, threads)
    without: list[float] = []
    with_: list[float] = []
    hooks: list[float] = []
    for _ in range(args.rounds):
        without += run(False, args, model, data)[0]
        times, hook_times = run(True, args, model, data)
        with_ += times
        hooks += hook_times
    m_without, m_with = statistics.median(without), statistics.median(with_)
    hook_per_step = statistics.median(hooks)  # each entry: one step's time in both hooks
    print(
        f"device {args.device}, {torch.get_num_threads()} threads, {args.arch} at {width}x{height}, batch "
        f"{args.batch_size}, {args.rounds} interleaved rounds x {args.steps} steps; {load()}"
    )
    print(f"median step without callback: {m_without * 1e3:.2f} ms ({len(without)} steps)")
    print(f"median step with callback:    {m_with * 1e3:.2f} ms ({len(with_)} steps)")
    print(f"ratio with/without:           {m_with / m_without:.4f}")
    print(
        f"time inside the callback's per-batch hooks: {hook_per_step * 1e3:.3f} ms/step "
        f"= {100 * hook_per_step / m_without:.3f}% of a step (goal <= 0.3%); {load()}"
    )
    if args.sync_debug:
        print("sync debug mode 'error': no host-device synchronisation inside the callback's per-batch hooks")


if __name__ == "__main__":
    main()
