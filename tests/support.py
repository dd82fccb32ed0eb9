"""What many tests build: a tiny URSONet and a quiet Trainer (importable as ``support`` from any test)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import lightning.pytorch as pl

from pepso_lightning.pose import URSONet

#: A URSONet that trains in a fraction of a second per step on 64x48 images.
TINY_URSONET: dict[str, Any] = dict(
    backbone="mobilenet_v3_small",
    image_size=(64, 48),
    num_bins=6,
    head_width=32,
    bottleneck_width=8,
    lr=0.01,
    log_train_metrics=False,
)


def tiny_ursonet(cls: type[URSONet] = URSONet, **changes: Any) -> URSONet:
    """``cls(**TINY_URSONET)`` with ``changes``."""
    return cls(**{**TINY_URSONET, **changes})


def quiet_trainer(callbacks: Sequence[pl.Callback] = (), **changes: Any) -> pl.Trainer:
    """A CPU Trainer that logs, checkpoints and prints nothing (no progress bar, no summary, no
    sanity check) and is deterministic; ``changes`` override any of that."""
    settings: dict[str, Any] = dict(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        deterministic=True,
    )
    settings.update(changes)
    return pl.Trainer(callbacks=list(callbacks), **settings)
