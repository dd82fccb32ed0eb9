"""The CPU recipe: the data, model, PSO and budget that learn in minutes on a 2-core CPU.

Read by ``pepso demo`` (:class:`~pepso_lightning.demo.DemoConfig` adds its own options) and by the
``cpu`` and ``mechanism`` study presets (:func:`hydra_overrides`), so that tuning it tunes both.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass
from typing import Any, Literal

__all__ = ["CpuRecipe", "EQ5_FITNESS_KEYS", "hydra_overrides", "model_kwargs", "pso_kwargs", "trainer_kwargs"]


@dataclass(frozen=True)
class CpuRecipe:
    """The CPU recipe: data, model, PSO and budget that learn in minutes on a 2-core CPU (the demo's,
    the ``cpu`` study presets'). Defaults: measured to fit 10 minutes on a 2-core CPU."""

    n_images: int = 1200
    image_size: tuple[int, int] = (128, 96)
    max_angle_deg: float = 30.0
    # Near enough that the 7.4 m spacecraft spans up to 32-95 of the image's 128 pixels (fx = 64 px).
    depth_range: tuple[float, float] = (5.0, 15.0)
    variant: str = "easy"
    backbone: str = "resnet18_half"
    bottleneck_batch_norm: bool = True
    num_bins: int = 10
    # A kernel half as wide as URSONet's 6: at beta = 6 with 10 bins the soft targets of attitudes
    # within 30 deg barely differ (0.24 nats between the best constant guess and the floor) and the
    # test orientation error barely moved in this budget (19.2 deg, constant guess 21.6); at 3 it
    # learned (12.6 deg; docs/POSE.md).
    beta: float = 3.0
    position_weight: float = 1.0
    orientation_weight: float = 1.0
    lr: float = 2e-3
    lr_scheduler: Literal["none", "cosine", "step"] = "cosine"
    # Batch 8, not the paper's 4: about 1.6x the training images per second on a 2-core CPU
    # (measured 52-64 img/s at batch 4, 85-101 at batch 8, two threads).
    batch_size: int = 8
    max_epochs: int = 16
    limit_train_batches: int | float | None = None
    omega: float = 0.3
    omega_damp: float = 0.5
    seed: int = 0


#: Eq. 5 of the paper: a particle's fitness is the mean of the total, position and orientation losses.
EQ5_FITNESS_KEYS = ("loss", "loss_position", "loss_orientation")
_MODEL_FIELDS = (
    "backbone",
    "image_size",
    "num_bins",
    "beta",
    "bottleneck_batch_norm",
    "position_weight",
    "orientation_weight",
    "lr",
    "lr_scheduler",
)


def model_kwargs(recipe: CpuRecipe) -> dict[str, Any]:
    """``URSONet(**model_kwargs(recipe))`` is the recipe's model."""
    return {name: getattr(recipe, name) for name in _MODEL_FIELDS}


def pso_kwargs(recipe: CpuRecipe) -> dict[str, Any]:
    """``PSOSlackCallback(**pso_kwargs(recipe))`` is the recipe's PE-PSO (Eq. 5 fitness)."""
    return {"omega": recipe.omega, "omega_damp": recipe.omega_damp, "fitness_keys": EQ5_FITNESS_KEYS}


def trainer_kwargs(recipe: CpuRecipe, progress: bool = True) -> dict[str, Any]:
    """The recipe's ``Trainer`` arguments (CPU, deterministic, its budget; no checkpointing)."""
    return dict(
        accelerator="cpu",
        devices=1,
        max_epochs=recipe.max_epochs,
        deterministic=True,
        limit_train_batches=recipe.limit_train_batches,
        enable_progress_bar=progress,
        enable_model_summary=False,
        enable_checkpointing=False,
        log_every_n_steps=10,
    )


def hydra_overrides(recipe: CpuRecipe | None = None) -> tuple[str, ...]:
    """Hydra overrides (``pepso sweep``'s groups) that reproduce the recipe's model and data."""
    from pepso_lightning.pose import URSONet

    recipe = recipe if recipe is not None else CpuRecipe()
    model_args = set(inspect.signature(URSONet.__init__).parameters) - {"self"}
    out = []
    for f in dataclasses.fields(recipe):
        value = getattr(recipe, f.name)
        if f.name == "image_size":
            out.append(f"model.image_size=[{value[0]},{value[1]}]")
        elif f.name == "max_angle_deg":
            out.append(f"data.synthetic_max_angle_deg={value}")
        elif f.name == "depth_range":
            out.append(f"data.synthetic_depth_range=[{value[0]},{value[1]}]")
        elif f.name == "batch_size":
            out.append(f"data.batch_size={value}")
        elif f.name in model_args:
            out.append(f"model.{f.name}={'null' if value is None else value}")
    return tuple(out)
