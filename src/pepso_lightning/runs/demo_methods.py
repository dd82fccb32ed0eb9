"""The methods ``pepso demo`` trains: each model family (URSONet, keypoints + PnP) without and with PE-PSO.

``--model ursonet`` (the default) trains URSONet by the CPU recipe, conventionally and with PE-PSO
(Eq. 5 fitness); ``--model keypoints`` trains :class:`~pepso_lightning.pose.KeypointPoseNet` the same
two ways; ``--model both`` trains all four, on the same data, seed and epochs, for one table. The
keypoint model reads the slack through the same coupling as the recipe's URSONet (``"input"``) and its
swarm scores particles by its training loss (the heatmap loss: it has no position and orientation
terms for Eq. 5).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pepso_lightning.runs.recipe import CpuRecipe, model_kwargs, pso_kwargs

__all__ = ["DEMO_MODELS", "DemoMethod", "KEYPOINT_RECIPE", "demo_methods", "keypoint_model_kwargs"]

#: What ``--model`` accepts.
DEMO_MODELS = ("ursonet", "keypoints", "both")

#: The keypoint model's settings beside the recipe's backbone, image size and schedule: Simple
#: Baselines' Adam at 1e-3, heatmaps at stride 4, a deconvolution head narrowed to 64 channels (from
#: 256) for a 2-core CPU. Sigma 3 cells, not 1.5: on 240 images at 128x96 (7 epochs, validation
#: split) sigma 1.5 stayed on the all-zero plateau of the heatmap loss (keypoint error 35-40 px,
#: 8-17% of the images posed), sigma 3 left it in 2 epochs (8.4 px, all posed). RANSAC's inlier
#: threshold 3 px, not the class default 8: on the validation split of the demo's set, with the
#: model the demo trained (16 epochs), 3 px gave a mean orientation error of 22.9 deg and a position
#: error of 1.28 m, 8 px 29.8 deg and 1.56 m (1.5 px: 25.1 deg, 1.11 m, 12% of the images unposed).
KEYPOINT_RECIPE: dict[str, Any] = dict(
    heatmap_stride=4,
    head_channels=64,
    heatmap_sigma=3.0,
    lr=1e-3,
    min_keypoint_confidence=0.1,
    min_keypoints=6,
    pnp_reprojection_px=3.0,
)


@dataclass(frozen=True)
class DemoMethod:
    """One trained row of the demo's table.

    ``name`` is its results folder and row; ``keypoints``: it needs the data's keypoints;
    ``make_model(num_keypoints)`` builds the model, ``callbacks()`` its slack callbacks.
    """

    name: str
    label: str
    keypoints: bool
    make_model: Callable[[int], Any]
    callbacks: Callable[[], list[Any]]


def keypoint_model_kwargs(recipe: CpuRecipe, num_keypoints: int) -> dict[str, Any]:
    """``KeypointPoseNet(**keypoint_model_kwargs(recipe, K))`` is the demo's keypoint model."""
    return dict(
        num_keypoints=num_keypoints,
        backbone=recipe.backbone,
        image_size=recipe.image_size,
        lr_scheduler="cosine" if recipe.lr_scheduler != "none" else "none",
        **KEYPOINT_RECIPE,
    )


def demo_methods(recipe: CpuRecipe, model: str) -> list[DemoMethod]:
    """The methods of ``--model`` (:data:`DEMO_MODELS`), in the table's order."""
    if model not in DEMO_MODELS:
        raise ValueError(f"model={model!r}: expected one of {DEMO_MODELS}")
    from pepso_lightning import PSOSlackCallback
    from pepso_lightning.pose import KeypointPoseNet, URSONet

    swarm = f"(w = {recipe.omega:g}, w_damp = {recipe.omega_damp:g})"
    ursonet = [
        DemoMethod("conventional", "the conventional method", False, lambda _: URSONet(**model_kwargs(recipe)), list),
        DemoMethod(
            "pe-pso",
            f"PE-PSO {swarm}",
            False,
            lambda _: URSONet(**model_kwargs(recipe)),
            lambda: [PSOSlackCallback(**pso_kwargs(recipe))],
        ),
    ]
    keypoint_pso = {**pso_kwargs(recipe), "fitness_keys": ("loss",)}
    keypoints = [
        DemoMethod(
            "keypoints",
            "keypoints + PnP, conventionally",
            True,
            lambda k: KeypointPoseNet(**keypoint_model_kwargs(recipe, k)),
            list,
        ),
        DemoMethod(
            "keypoints-pe-pso",
            f"keypoints + PnP with PE-PSO {swarm}",
            True,
            lambda k: KeypointPoseNet(**keypoint_model_kwargs(recipe, k)),
            lambda: [PSOSlackCallback(**keypoint_pso)],
        ),
    ]
    return {"ursonet": ursonet, "keypoints": keypoints, "both": ursonet + keypoints}[model]
