"""Small datasets shared by the data tests (rendered once per session, 64x48 pixels)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pepso_lightning.data import render_dataset


@pytest.fixture(scope="session")
def easy_dataset(tmp_path_factory) -> Path:
    return render_dataset(
        tmp_path_factory.mktemp("synth") / "easy", 20, variant="easy", size=(64, 48), seed=7, workers=1, progress=False
    )


@pytest.fixture(scope="session")
def hard_dataset(tmp_path_factory) -> Path:
    return render_dataset(
        tmp_path_factory.mktemp("synth") / "hard", 8, variant="hard", size=(64, 48), seed=8, workers=1, progress=False
    )


def write_urso_folder(
    root: Path,
    rows: list[str],
    header: str = "x,y,z,q1,q2,q3,q4",
    size=(16, 12),
    images: bool = True,
    camera: bool = True,
) -> Path:
    """A hand-made URSO folder: gt.csv with ``rows``, one small PNG per row, a camera.json."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "gt.csv").write_text("\n".join([header, *rows]) + "\n")
    if images:
        for i in range(len(rows)):
            cv2.imwrite(str(root / f"{i}_rgb.png"), np.full((size[1], size[0], 3), 10 * i, np.uint8))
    if camera:
        (root / "camera.json").write_text(
            json.dumps({"width": size[0], "height": size[1], "fx": 8.0, "fy": 8.0, "cx": 7.5, "cy": 5.5})
        )
    return root


GOOD_ROWS = [
    "0.5,-0.25,12,0,0,0,1",
    "-1,2,20,0.5,0.5,0.5,0.5",
    "0,0,30,0.6,0,0,-0.8",
    "1,1,15,0,0.6,0.8,0",
]
