"""``pepso synth``: render a synthetic Soyuz dataset in URSO layout."""

from __future__ import annotations

import argparse
import sys
import time

from pepso_lightning.cli.arguments import depth_range_argument, positive_int, quaternion_argument, size_argument
from pepso_lightning.errors import InputError


def build_parser(prog: str = "pepso synth") -> argparse.ArgumentParser:
    from pepso_lightning.data.render import DEPTH_RANGE, NOMINAL_ATTITUDE, SUN_MODES, VARIANTS

    p = argparse.ArgumentParser(
        prog=prog,
        description="Render a procedural Soyuz dataset in URSO layout (PNG images, gt.csv, split files, "
        "camera.json, dataset.json). The same seed and options give the same dataset for any --workers.",
    )
    p.add_argument("--out", required=True, help="output folder (must not exist or be empty, unless --overwrite)")
    p.add_argument("--n", type=positive_int, default=1000, help="number of images (default 1000)")
    p.add_argument(
        "--variant",
        choices=VARIANTS,
        default="easy",
        help="easy: star field; hard: Earth limb, blur and sensor noise (default easy)",
    )
    p.add_argument("--size", type=size_argument(), default=(320, 240), help="WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--max-angle",
        type=float,
        default=None,
        metavar="DEG",
        help="orientations within DEG of the nominal attitude (default: uniform over all rotations)",
    )
    p.add_argument(
        "--nominal",
        type=quaternion_argument,
        default=NOMINAL_ATTITUDE,
        metavar="X,Y,Z,W",
        help="nominal attitude for --max-angle, scalar-last body->camera quaternion (default: oblique view)",
    )
    p.add_argument(
        "--depth-range",
        type=depth_range_argument,
        default=DEPTH_RANGE,
        metavar="MIN,MAX",
        help="distance of the spacecraft along the optical axis, metres (default {},{})".format(*DEPTH_RANGE),
    )
    p.add_argument(
        "--sun",
        choices=SUN_MODES,
        default="camera_side",
        help="sun direction: camera_side (lit from the camera's side, default) or any",
    )
    p.add_argument("--workers", type=positive_int, default=None, help="processes (default: all cores)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None, prog: str = "pepso synth") -> int:
    args = build_parser(prog).parse_args(sys.argv[1:] if argv is None else argv)
    from pepso_lightning.data.render import RenderOptions, render_dataset

    start = time.perf_counter()
    try:
        options = RenderOptions(
            args.n,
            variant=args.variant,
            size=args.size,
            seed=args.seed,
            max_angle_deg=args.max_angle,
            nominal_attitude=args.nominal,
            sun=args.sun,
            depth_range=args.depth_range,
        )
        out = render_dataset(args.out, options, workers=args.workers, progress=not args.quiet, overwrite=args.overwrite)
    except (FileExistsError, ValueError) as err:
        raise InputError(str(err)) from None
    elapsed = time.perf_counter() - start
    print(
        f"wrote {args.n} {args.variant} images ({args.size[0]}x{args.size[1]}) to {out} "
        f"in {elapsed:.1f} s ({args.n / elapsed:.0f} images/s)"
    )
    return 0
