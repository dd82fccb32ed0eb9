from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pepso_lightning.data import render_dataset


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """24 easy Soyuz images at 64x48 (split 20 / 2 / 2), rendered once per session."""
    return render_dataset(tmp_path_factory.mktemp("reliability") / "soyuz", n=24, size=(64, 48), seed=0,
                          workers=1, progress=False)


@pytest.fixture
def one_thread():
    """On the shared 2-core machine a second intra-op thread only spins; tests train with one."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
