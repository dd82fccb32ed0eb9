"""pepso-lightning: PE-PSO for PyTorch Lightning pose models.

The PSO maths lives in :mod:`pepso_lightning.pso` (no Lightning import), the Lightning glue in
:mod:`pepso_lightning.callback` (its random-slack control in :mod:`pepso_lightning.random_slack`),
the spacecraft pose network in :mod:`pepso_lightning.pose` and the data in :mod:`pepso_lightning.data`.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0.dev0"

__all__ = ["PSOSlackCallback", "RandomSlackCallback", "__version__"]


def __getattr__(name: str) -> Any:
    # Lazy, so that `import pepso_lightning.data` (the renderer's worker processes) does not import Lightning.
    if name == "PSOSlackCallback":
        from pepso_lightning.callback import PSOSlackCallback

        return PSOSlackCallback
    if name == "RandomSlackCallback":
        from pepso_lightning.random_slack import RandomSlackCallback

        return RandomSlackCallback
    raise AttributeError(f"module 'pepso_lightning' has no attribute {name!r}")
