"""The paper's training setup on one device: URSONet ResNet-50, batch 4, 640x480 input, PE-PSO on.

Prints training images/s through Lightning (synthetic Soyuz images rendered at the input size,
served by SpacecraftDataModule with its decoded-image cache, the PSO callback, CSV logging) and the
ratio to the paper's 6.8 images/s (400,000 training images in 59,132 s on an RTX 4070, Table 2;
the issue's goal is >= 30x on one H100-class GPU). Also prints the bare forward+backward+step
images/s of the same model on a fixed batch in the same run (the pipeline efficiency).

    python benchmarks/gpu_paper_setup.py --device cuda --precision 16-mixed --channels-last
    python benchmarks/gpu_paper_setup.py --device cuda --cache disk --num-workers 4
    python benchmarks/gpu_paper_setup.py --device cpu --steps 3        # smoke run (no GPU needed)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pepso_lightning.data.render import parse_size  # noqa: E402
from pipeline_efficiency import bare_images_per_s, dataset_for, lightning_images_per_s, load, make_model  # noqa: E402

PAPER_IMAGES_PER_S = 400_000 / 59_131.978  # Table 2, case 1: 100 epochs x 1000 batches x 4 images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--steps", type=int, default=200, help="training batches per epoch measured")
    parser.add_argument("--epochs", type=int, default=2, help="epochs (the last one is the steady state)")
    parser.add_argument("--backbone", default="resnet50")
    parser.add_argument("--size", type=parse_size, default=(640, 480))
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--precision", default="32", choices=["32", "16-mixed", "bf16-mixed"])
    parser.add_argument("--channels-last", action="store_true")
    parser.add_argument(
        "--cache", default="memory", choices=["memory", "disk", "none"], help="decoded-image cache of the DataModule"
    )
    parser.add_argument("--num-workers", type=int, default=0)
    parser.add_argument("--no-pso", action="store_true", help="the conventional method (no callback)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--cache-dir", default=None, help="synthetic set cache (default $PEPSO_CACHE)")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is visible (use --device cpu for a smoke run)")
    if args.threads:
        torch.set_num_threads(args.threads)
    import lightning.pytorch as pl

    from pepso_lightning.data import SpacecraftDataModule

    pl.seed_everything(0, verbose=False)
    train_images = args.steps * args.batch_size
    root = dataset_for(train_images, args.size, args.cache_dir)
    device_name = torch.cuda.get_device_name() if args.device == "cuda" else "cpu"
    kwargs = dict(backbone=args.backbone, image_size=args.size)
    print(
        f"paper setup: {args.backbone} {args.size[0]}x{args.size[1]} batch {args.batch_size}, precision "
        f"{args.precision}, channels-last {args.channels_last}, cache {args.cache}, {args.num_workers} workers, "
        f"PE-PSO {not args.no_pso}, {args.steps} steps x {args.epochs} epochs on {device_name}; {load()}",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        dm = SpacecraftDataModule(
            root,
            image_size=args.size,
            batch_size=args.batch_size,
            cache=args.cache,
            cache_dir=tmp if args.cache == "disk" else None,
            num_workers=args.num_workers,
            pin_memory=args.device == "cuda",
            seed=0,
        )
        per_epoch = lightning_images_per_s(
            make_model(kwargs),
            dm,
            steps=args.steps,
            epochs=args.epochs,
            device="gpu" if args.device == "cuda" else "cpu",
            precision=args.precision,
            channels_last=args.channels_last,
            pso=not args.no_pso,
        )
        batch = torch.utils.data.default_collate([dm.dataset("train")[i] for i in range(args.batch_size)])
    device = torch.device(args.device)
    batch = {k: v.to(device) for k, v in batch.items() if isinstance(v, torch.Tensor)}
    bare = bare_images_per_s(
        make_model(kwargs),
        batch,
        max(2, min(args.steps, 50)),
        device,
        precision=args.precision,
        channels_last=args.channels_last,
    )
    steady = per_epoch[-1]
    for i, rate in enumerate(per_epoch):
        print(f"epoch {i + 1}: {rate:.2f} img/s through Lightning" + (" (decoding into the cache)" if i == 0 else ""))
    print(f"bare forward+backward+step: {bare:.2f} img/s; pipeline efficiency {steady / bare:.3f}")
    print(
        f"steady state {steady:.2f} img/s = {steady / PAPER_IMAGES_PER_S:.2f}x the paper's "
        f"{PAPER_IMAGES_PER_S:.2f} img/s (goal on one H100-class GPU: >= 30x); {load()}"
    )


if __name__ == "__main__":
    main()
