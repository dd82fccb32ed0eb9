"""What the commands' parsers share: argument types, each turning a bad value into argparse's
one-line ``error: argument --x: ...`` naming the value and what was expected, and the options that
several commands take (``--cache-dir``; the rendered scene's ``--size``, ``--max-angle`` and
``--depth-range``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from pepso_lightning.data.render import check_depth_range, parse_size

__all__ = [
    "add_cache_dir",
    "add_scene_arguments",
    "depth_range_argument",
    "options",
    "positive_int",
    "quaternion_argument",
    "size_argument",
]


def size_argument(minimum: int = 8) -> Callable[[str], tuple[int, int]]:
    """``type=`` for ``WIDTHxHEIGHT``, each side at least ``minimum`` pixels.

    >>> size_argument()("320x240")
    (320, 240)
    """

    def size(text: str) -> tuple[int, int]:
        try:
            return parse_size(text, minimum)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    return size


def positive_int(text: str) -> int:
    """``type=`` for an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive integer")
    return value


def quaternion_argument(text: str) -> tuple[float, ...]:
    """``type=`` for ``x,y,z,w`` (normalised)."""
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


def depth_range_argument(text: str) -> tuple[float, float]:
    """``type=`` for ``MIN,MAX`` metres, e.g. ``5,15``."""
    try:
        return check_depth_range(text.split(","), "--depth-range")
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected MIN,MAX metres with 0 < MIN <= MAX, e.g. 5,15") from None


def add_cache_dir(parser: argparse.ArgumentParser, kept: str) -> None:
    """``--cache-dir``: where the synthetic ``kept`` (e.g. "dataset is") are kept."""
    parser.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help=f"where the synthetic {kept} kept (default $PEPSO_CACHE or ~/.cache/pepso_lightning)",
    )


def add_scene_arguments(
    parser: argparse.ArgumentParser,
    *,
    size: tuple[int, int],
    size_help: str,
    max_angle_deg: float | None,
    max_angle_help: str,
    depth_range: Sequence[float],
    depth_range_help: str,
    minimum_size: int = 8,
    size_dest: str = "size",
) -> None:
    """``--size WxH``, ``--max-angle DEG`` and ``--depth-range MIN,MAX`` of a rendered scene, parsed
    into ``size`` (or ``size_dest``), ``max_angle_deg`` and ``depth_range``: the renderer's names."""
    parser.add_argument(
        "--size", dest=size_dest, type=size_argument(minimum_size), default=size, metavar="WxH", help=size_help
    )
    parser.add_argument(
        "--max-angle", dest="max_angle_deg", type=float, default=max_angle_deg, metavar="DEG", help=max_angle_help
    )
    parser.add_argument(
        "--depth-range",
        type=depth_range_argument,
        default=depth_range,
        metavar="MIN,MAX",
        help=depth_range_help,
    )


def options(args: argparse.Namespace, *leave_out: str) -> dict[str, Any]:
    """The parsed options as keyword arguments, without ``leave_out``: for a command whose options
    are named (``dest``) after the parameters of the call they go to."""
    return {name: value for name, value in vars(args).items() if name not in leave_out}
