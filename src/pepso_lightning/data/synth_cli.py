"""``pepso synth``: render a synthetic Soyuz dataset in URSO layout."""

from __future__ import annotations

import argparse
import sys
import time


def parse_size(text: str, minimum: int = 8) -> tuple[int, int]:
    """``"320x240"`` -> ``(320, 240)``, for argparse ``type=``; each side at least ``minimum`` pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 320x240") from None
    if w < minimum or h < minimum:
        raise argparse.ArgumentTypeError(f"{text!r}: expected each side >= {minimum} pixels")
    return w, h


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer")
    return value


def _quaternion(text: str) -> tuple[float, ...]:
    try:
        q = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 4 comma-separated numbers x,y,z,w") from None
    if len(q) != 4:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 4 comma-separated numbers x,y,z,w")
    norm = sum(v * v for v in q) ** 0.5
    if norm == 0:
        raise argparse.ArgumentTypeError(f"{text!r}: the zero quaternion is not a rotation")
    return tuple(v / norm for v in q)


def parse_depth_range(text: str) -> tuple[float, float]:
    """``"MIN,MAX"`` metres, e.g. ``"5,15"``."""
    from .render import check_depth_range

    try:
        return check_depth_range(text.split(","), "--depth-range")
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected MIN,MAX metres with 0 < MIN <= MAX, e.g. 5,15") from None


def build_parser() -> argparse.ArgumentParser:
    from .render import DEPTH_RANGE, NOMINAL_ATTITUDE, SUN_MODES, VARIANTS

    p = argparse.ArgumentParser(
        prog="pepso synth",
        description="Render a procedural Soyuz dataset in URSO layout (PNG images, gt.csv, split files, "
        "camera.json, dataset.json). The same seed and options give the same dataset for any --workers.",
    )
    p.add_argument("--out", required=True, help="output folder (must not exist or be empty, unless --overwrite)")
    p.add_argument("--n", type=_positive, default=1000, help="number of images (default 1000)")
    p.add_argument(
        "--variant",
        choices=VARIANTS,
        default="easy",
        help="easy: star field; hard: Earth limb, blur and sensor noise (default easy)",
    )
    p.add_argument("--size", type=parse_size, default=(320, 240), help="WIDTHxHEIGHT (default 320x240)")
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
        type=_quaternion,
        default=NOMINAL_ATTITUDE,
        metavar="X,Y,Z,W",
        help="nominal attitude for --max-angle, scalar-last body->camera quaternion (default: oblique view)",
    )
    p.add_argument(
        "--depth-range",
        type=parse_depth_range,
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
    p.add_argument("--workers", type=_positive, default=None, help="processes (default: all cores)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    from .render import render_dataset

    start = time.perf_counter()
    try:
        out = render_dataset(
            args.out,
            args.n,
            variant=args.variant,
            size=args.size,
            seed=args.seed,
            max_angle_deg=args.max_angle,
            nominal_attitude=args.nominal,
            sun=args.sun,
            workers=args.workers,
            progress=not args.quiet,
            overwrite=args.overwrite,
            depth_range=args.depth_range,
        )
    except (FileExistsError, ValueError) as err:
        print(f"pepso synth: error: {err}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - start
    print(
        f"wrote {args.n} {args.variant} images ({args.size[0]}x{args.size[1]}) to {out} "
        f"in {elapsed:.1f} s ({args.n / elapsed:.0f} images/s)"
    )
    return 0
