"""The CPU recipe: the data, model, PSO and budget that learn in minutes on a 2-core CPU, read from
its one source, the packaged LightningCLI config ``configs/soyuz_cpu.yaml``.

Read by ``pepso demo`` (:class:`~pepso_lightning.demo.DemoConfig` adds its own options) and by the
``cpu`` and ``mechanism`` study presets (:func:`hydra_overrides`), so that tuning it tunes both.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

__all__ = ["CpuRecipe", "EQ5_FITNESS_KEYS", "hydra_overrides", "model_kwargs", "pso_kwargs", "trainer_kwargs"]


RECIPE_CONFIG = "soyuz_cpu.yaml"


def _recipe_file() -> dict[str, Any]:
    """The packaged LightningCLI config :data:`RECIPE_CONFIG` (``pepso fit -c soyuz_cpu``), parsed."""
    from importlib.resources import files

    import yaml

    return yaml.safe_load((files("pepso_lightning.configs") / RECIPE_CONFIG).read_text())


_FILE = _recipe_file()
_MODEL, _DATA, _TRAINER = _FILE["model"], _FILE["data"], _FILE["trainer"]
_PSO = next(c["init_args"] for c in _TRAINER["callbacks"] if c["class_path"].endswith("PSOSlackCallback"))


@dataclass(frozen=True)
class CpuRecipe:
    """The CPU recipe: data, model, PSO and budget that learn in minutes on a 2-core CPU (the demo's,
    the ``cpu`` study presets'). The defaults are read from the packaged ``configs/soyuz_cpu.yaml``
    (``conf/soyuz_cpu.yaml`` in the repository), which says why each value is what it is."""

    n_images: int = int(_DATA["synthetic_n"])
    image_size: tuple[int, int] = (int(_MODEL["image_size"][0]), int(_MODEL["image_size"][1]))
    max_angle_deg: float = float(_DATA["synthetic_max_angle_deg"])
    depth_range: tuple[float, float] = (
        float(_DATA["synthetic_depth_range"][0]),
        float(_DATA["synthetic_depth_range"][1]),
    )
    variant: str = str(_DATA["synthetic_variant"])
    backbone: str = str(_MODEL["backbone"])
    bottleneck_batch_norm: bool = bool(_MODEL["bottleneck_batch_norm"])
    num_bins: int = int(_MODEL["num_bins"])
    beta: float = float(_MODEL["beta"])
    position_weight: float = float(_MODEL["position_weight"])
    orientation_weight: float = float(_MODEL["orientation_weight"])
    lr: float = float(_MODEL["lr"])
    lr_scheduler: Literal["none", "cosine", "step"] = _MODEL["lr_scheduler"]
    batch_size: int = int(_DATA["batch_size"])
    max_epochs: int = int(_TRAINER["max_epochs"])
    limit_train_batches: int | float | None = _TRAINER.get("limit_train_batches")
    omega: float = float(_PSO["omega"])
    omega_damp: float = float(_PSO["omega_damp"])
    seed: int = int(_FILE["seed_everything"])


#: Eq. 5 of the paper: a particle's fitness is the mean of the total, position and orientation losses.
EQ5_FITNESS_KEYS = tuple(_PSO["fitness_keys"])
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
    recipe = recipe if recipe is not None else CpuRecipe()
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
        elif f.name in _MODEL_FIELDS:
            out.append(f"model.{f.name}={'null' if value is None else value}")
    return tuple(out)
