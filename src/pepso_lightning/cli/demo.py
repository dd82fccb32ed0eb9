"""``pepso demo``: PE-PSO against the conventional method on a fresh machine, with no data
(:mod:`pepso_lightning.runs.demo` does the work)."""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from pathlib import Path

from pepso_lightning.cli.arguments import depth_range_argument, size_argument
from pepso_lightning.runs.demo import DemoConfig, run_demo


def main(argv: Sequence[str] | None = None, prog: str = "pepso demo") -> int:
    defaults = DemoConfig.load()
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0].split(" (")[0])
    parser.add_argument(
        "--out", type=Path, default=None, help="results folder (default: runs/demo-<date>-<time> in the current folder)"
    )
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="where the synthetic dataset is kept (default $PEPSO_CACHE or ~/.cache/pepso_lightning)",
    )
    parser.add_argument("--n", type=int, default=defaults.n_images, help="images to render")
    parser.add_argument(
        "--size",
        type=size_argument(minimum=16),
        default=defaults.image_size,
        help="image and model input WxH",
    )
    parser.add_argument(
        "--max-angle",
        type=float,
        default=defaults.max_angle_deg,
        help="attitudes within this many degrees of the nominal one",
    )
    parser.add_argument(
        "--depth-range",
        type=depth_range_argument,
        default=defaults.depth_range,
        metavar="MIN,MAX",
        help="distance of the spacecraft along the optical axis, metres",
    )
    parser.add_argument("--epochs", type=int, default=defaults.max_epochs, help="epochs per method")
    parser.add_argument("--limit-train-batches", type=int, default=None, help="batches per epoch (default: all)")
    parser.add_argument("--backbone", default=defaults.backbone)
    parser.add_argument("--omega", type=float, default=defaults.omega)
    parser.add_argument("--omega-damp", type=float, default=defaults.omega_damp)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(None if argv is None else list(argv))
    for name in ("n", "epochs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if not 0 < args.max_angle <= 180 or not math.isfinite(args.max_angle):
        parser.error(f"--max-angle must be in (0, 180], got {args.max_angle}")
    cfg = DemoConfig.load(
        n_images=args.n,
        image_size=args.size,
        max_angle_deg=args.max_angle,
        max_epochs=args.epochs,
        depth_range=args.depth_range,
        limit_train_batches=args.limit_train_batches,
        backbone=args.backbone,
        omega=args.omega,
        omega_damp=args.omega_damp,
        seed=args.seed,
        progress=not args.no_progress,
    )
    out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    run_demo(cfg, out, args.cache_dir)
    return 0
