"""Argument types shared by the commands' parsers: each turns a bad value into argparse's one-line
``error: argument --x: ...`` naming the value and what was expected."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from pepso_lightning.data.render import check_depth_range, parse_size

__all__ = ["depth_range_argument", "positive_int", "quaternion_argument", "size_argument"]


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
