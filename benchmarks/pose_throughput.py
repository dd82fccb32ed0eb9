"""Training throughput of the URSONet pose model and the round-trip error of its orientation coding.

Throughput: images per second of full training steps (forward, losses, backward, gradient-norm
clip at 5, SGD step) on a fixed random batch in the team format, after warm-up steps; the
median and spread over repeats are printed. The repeats of the configurations run round-robin,
so that load from other processes hits them alike; on a shared machine the absolute numbers
are still noisy (the load average is printed).

Round trip: uniform random rotations -> soft bin targets -> decoded quaternion; angle errors in
degrees (computed in float64).

    python benchmarks/pose_throughput.py                        # ResNet-18 160x120 b4, MobileNet 128x96 b4
    python benchmarks/pose_throughput.py --backbone resnet50 --size 128 96 --batch 4
    python benchmarks/pose_throughput.py --round-trip-only
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import torch

from pepso_lightning.pose import URSONet
from pepso_lightning.pose.orientation import OrientationBinCoder
from pepso_lightning.pose.quaternion import quaternion_angle_deg, random_quaternions


def make_training_step(
    backbone: str, width: int, height: int, batch: int, num_bins: int, orientation: str = "soft_classification"
) -> Callable[[], None]:
    """One full training step on a fixed random batch (forward, losses, backward, clip 5, SGD)."""
    torch.manual_seed(0)
    model = URSONet(backbone=backbone, image_size=(width, height), num_bins=num_bins, orientation=orientation)
    model.train()
    optimizer = model.configure_optimizers()
    generator = torch.Generator().manual_seed(0)
    data = {
        "image": torch.rand(batch, 3, height, width, generator=generator),
        "position": torch.cat((torch.randn(batch, 2, generator=generator), torch.full((batch, 1), 10.0)), dim=1),
        "quaternion": random_quaternions(batch, generator=generator),
        "pso_slack": torch.empty(batch).uniform_(-20, 20, generator=generator),
    }

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        losses, _, _ = model.compute_losses(data, data["pso_slack"])
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        optimizer.step()

    return step


def interleaved_images_per_second(
    steps_by_name: dict[str, Callable[[], None]], batch: int, steps: int, warmup: int, repeats: int
) -> dict[str, list[float]]:
    """Images/s per configuration; repeats go round-robin so every configuration sees the same load."""
    for step in steps_by_name.values():
        for _ in range(warmup):
            step()
    rates: dict[str, list[float]] = {name: [] for name in steps_by_name}
    for _ in range(repeats):
        for name, step in steps_by_name.items():
            start = time.perf_counter()
            for _ in range(steps):
                step()
            rates[name].append(steps * batch / (time.perf_counter() - start))
    return rates


def round_trip(num_bins: int, count: int, decoding: str) -> torch.Tensor:
    coder = OrientationBinCoder(num_bins=num_bins, decoding=decoding)
    q = random_quaternions(count, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    errors = [
        quaternion_angle_deg(coder.decode(coder.encode(chunk.float())).double(), chunk) for chunk in q.split(1000)
    ]
    return torch.cat(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", action="append", help="backbone(s); default resnet18 and mobilenet_v3_small")
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        action="append",
        metavar=("W", "H"),
        help="image size per backbone (default 160x120 for ResNet-18, 128x96 for MobileNet)",
    )
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--steps", type=int, default=10, help="timed steps per repeat")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--num-bins", type=int, default=24)
    parser.add_argument(
        "--orientation",
        choices=("soft_classification", "regression"),
        default="soft_classification",
        help="orientation head: N**3 bin logits (default) or a 4-value quaternion",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--round-trip-count", type=int, default=10000)
    parser.add_argument("--round-trip-only", action="store_true")
    parser.add_argument("--no-round-trip", action="store_true")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")

    if not args.no_round_trip:
        for num_bins in (24, 10):
            for decoding in ("volume_weighted", "plain"):
                e = round_trip(num_bins, args.round_trip_count, decoding)
                print(
                    f"round trip N={num_bins:2d} {decoding:15s} over {e.numel()} rotations: "
                    f"mean {e.mean():.4f} median {e.median():.4f} max {e.max():.4f} deg"
                )
    if args.round_trip_only:
        return

    backbones = args.backbone or ["resnet18", "mobilenet_v3_small"]
    defaults = {"mobilenet_v3_small": (128, 96), "resnet18_half": (128, 96)}
    sizes = args.size or [defaults.get(b, (160, 120)) for b in backbones]
    if len(sizes) == 1 and len(backbones) > 1:
        sizes = sizes * len(backbones)
    if len(sizes) != len(backbones):
        parser.error(f"give one --size per --backbone ({len(backbones)} backbones, {len(sizes)} sizes)")
    head = f"N={args.num_bins} bins" if args.orientation == "soft_classification" else "regression"
    configurations = {
        f"{backbone} {width}x{height} batch {args.batch} ({head})": make_training_step(
            backbone, width, height, args.batch, args.num_bins, args.orientation
        )
        for backbone, (width, height) in zip(backbones, sizes, strict=True)
    }
    load_before = os.getloadavg()[0]
    rates = interleaved_images_per_second(configurations, args.batch, args.steps, args.warmup, args.repeats)
    for name, values in rates.items():
        print(
            f"train {name}: median {statistics.median(values):6.1f} img/s "
            f"(min {min(values):.1f}, max {max(values):.1f}; {args.repeats} interleaved repeats x {args.steps} steps)"
        )
    print(f"load average (1 min) before {load_before:.2f}, after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
