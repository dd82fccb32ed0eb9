from __future__ import annotations

from pathlib import Path

import pytest

from pepso_lightning.data import render_dataset


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """24 easy Soyuz images at 64x48 (split 20 / 2 / 2), rendered once per session."""
    return render_dataset(
        tmp_path_factory.mktemp("reliability") / "soyuz", n=24, size=(64, 48), seed=0, workers=1, progress=False
    )
