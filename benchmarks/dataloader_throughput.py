"""SpacecraftDataModule's training loader images/s against what training consumes, in one run.

For each worker count, iterates the training loader for two epochs: epoch 1 decodes the PNGs
(and fills the per-process memory cache), epoch 2 serves the cache (steady state; augmentation,
when on, runs in both). Training consumption is the bare forward+backward+step images/s of the
demo's model at the same size and batch (see pipeline_efficiency.py). A ratio above 1 means the
loader keeps ahead of training.

    python benchmarks/dataloader_throughput.py                      # demo size, workers 0 and 2
    python benchmarks/dataloader_throughput.py --n 64 --workers 0   # smoke run
    python benchmarks/dataloader_throughput.py --size 640x480 --augment --backbone resnet50
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pepso_lightning.data.render import parse_size  # noqa: E402
from pipeline_efficiency import bare_images_per_s, demo_model_kwargs, load, make_model  # noqa: E402


def loader_images_per_s(dm, epochs: int = 2) -> list[float]:
    loader = dm.train_dataloader()
    out = []
    for epoch in range(epochs):
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(epoch)
        start, count = time.perf_counter(), 0
        for batch in loader:
            count += batch["image"].shape[0]
        out.append(count / (time.perf_counter() - start))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    model_defaults = demo_model_kwargs()
    parser.add_argument("--n", type=int, default=600, help="images in the synthetic set (80%% train)")
    parser.add_argument("--size", type=parse_size, default=tuple(model_defaults.get("image_size", (128, 96))))
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--augment", action="store_true", help="URSONet augmentation on")
    parser.add_argument("--backbone", default=model_defaults.get("backbone", "mobilenet_v3_small"))
    parser.add_argument("--train-steps", type=int, default=20, help="bare training steps measured")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--cache-dir", default=None, help="synthetic set cache (default $PEPSO_CACHE)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from pepso_lightning.data import SpacecraftDataModule
    from pepso_lightning.data.synthetic import synthetic_dataset

    root = synthetic_dataset(args.n, "easy", args.size, 30.0, 0, root=args.cache_dir, progress=False)
    print(
        f"data-loader throughput: {args.n} images {args.size[0]}x{args.size[1]}, batch {args.batch_size}, "
        f"augment {args.augment}; {load()}",
        flush=True,
    )
    rates = {}
    for workers in args.workers:
        dm = SpacecraftDataModule(
            root, image_size=args.size, batch_size=args.batch_size, num_workers=workers, augment=args.augment, seed=0
        )
        dm.setup("fit")
        rates[workers] = loader_images_per_s(dm)
        print(
            f"workers {workers}: epoch 1 (decode) {rates[workers][0]:.0f} img/s, epoch 2 (memory cache) "
            f"{rates[workers][1]:.0f} img/s",
            flush=True,
        )
    dm = SpacecraftDataModule(root, image_size=args.size, batch_size=args.batch_size, seed=0)
    batch = torch.utils.data.default_collate([dm.dataset("train")[i] for i in range(args.batch_size)])
    batch = {k: v for k, v in batch.items() if isinstance(v, torch.Tensor)}
    kwargs = {**model_defaults, "backbone": args.backbone, "image_size": args.size}
    train = statistics.median(
        bare_images_per_s(make_model(kwargs), batch, args.train_steps, torch.device("cpu")) for _ in range(3)
    )
    print(f"training consumes {train:.1f} img/s ({args.backbone}, forward+backward+step, {args.threads} thread(s))")
    for workers, (cold, warm) in rates.items():
        print(f"ratio loader/training, workers {workers}: decode {cold / train:.1f}x, cached {warm / train:.1f}x")
    print(load())


if __name__ == "__main__":
    main()
