"""Figures shared by the demo and the study."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

__all__ = ["plot_slack"]


def plot_slack(history_path: Path, path: Path, particles: Sequence[float] = (0.25, 0.5, 0.75)) -> None:
    """The paper's Figure 5: slack values of a few particles over the epochs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    history = torch.load(history_path, weights_only=True)
    positions = history["positions"]  # [E, N, D]
    epochs, n, d = positions.shape
    chosen = sorted({min(n - 1, int(f * n)) for f in particles})
    columns = min(d, 4)  # a grid, not one long row, for batch sizes above 4
    rows = math.ceil(d / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.4 * columns, 3.0 * rows), squeeze=False)
    for ax in axes.flat[d:]:
        ax.set_visible(False)
    for i, ax in enumerate(axes.flat[:d]):
        for k in chosen:
            ax.plot(history["epoch"].tolist(), positions[:, k, i].tolist(), marker="o", ms=3, label=f"batch {k}")
        ax.set_title(f"slack element {i + 1}", fontsize=10)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
