"""Study presets: which runs the study makes, and at what size.

``tiny`` is for tests (seconds). ``cpu`` takes the demo's model settings (read from
:class:`pepso_lightning.runs.recipe.CpuRecipe` when the preset is built, so that tuning the demo tunes the
study) with 8 epochs of 100 batches per run: about 50 minutes on 2 cores (:data:`CPU_BUDGET_NOTE`).
``paper`` is the paper's budget for a GPU.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pepso_lightning.study.scoring import check_study_score

__all__ = ["StudyPreset", "PRESETS", "get_preset", "CASE_LABELS", "CPU_BUDGET_NOTE"]

# Table 1 of the paper.
CASE_LABELS = {
    "c1": "1: conventional",
    "c2": "2: PE-PSO w=0.5, w_damp=0.5",
    "c3": "3: PE-PSO w=0.3, w_damp=0.5",
    "c4": "4: PE-PSO w=0.2, w_damp=0.5",
    "c5": "5: PE-PSO w=0.1, w_damp=0.5",
}

CPU_BUDGET_NOTE = """\
Measured by `pepso study --preset cpu` on the 2-core machine with the demo's model (resnet18_half,
128x96, batch 8): 41 runs (5 cases x 3 seeds x 2 initialisations, the hard pretraining, 2 methods x
5 folds) on 2 worker processes of one thread each took 5,711 run-seconds (grid runs median 135 s,
range 116-181 s; K-fold runs median 132 s) and 2,956 s = 49 min of wall time, rendering included
(2026-12-18; an earlier run of the same preset took 2,715 s). A more loaded machine takes longer;
the study resumes where it stopped.
(docs/RESULTS.md, docs/PERFORMANCE.md)"""


@dataclass(frozen=True)
class StudyPreset:
    """What the study runs. Overrides are Hydra override strings applied to every run.

    The grid is ``cases x seeds x inits``; ``inits`` holds ``"user"`` (the backbone as
    ``model.weights`` says: random, a torchvision weight name or a file) and ``"hard"`` (a
    checkpoint trained with the conventional method on the hard variant, then fine-tuned on the
    easy set by each case's run: the analogue of the paper's Soyuz_hard weights).
    """

    name: str
    cases: tuple[str, ...] = ("c1", "c2", "c3", "c4", "c5")
    seeds: tuple[int, ...] = (0, 1, 2)
    inits: tuple[str, ...] = ("user", "hard")
    n_images: int = 1200
    epochs: int = 8
    limit_train_batches: int | None = 100
    pretrain_epochs: int = 8
    kfold_cases: tuple[str, ...] = ("c1", "c3")
    kfold_folds: int = 5
    kfold_n_images: int = 1000
    kfold_epochs: int = 8
    kfold_seed: int = 0
    base_overrides: tuple[str, ...] = ()
    # The user's overrides (`pepso study ... -- KEY=VALUE`), applied last so that they win over the
    # preset's budget; model.weights goes to base_overrides instead (the hard-init runs keep theirs).
    user_overrides: tuple[str, ...] = ()
    jobs: int = 2
    torch_threads: int = 1
    # Eq. 5: the fitness is the mean of total, position and orientation losses.
    fitness_keys: tuple[str, ...] = ("loss", "loss_position", "loss_orientation")
    notes: str = ""
    #: None, or a scoring rule reported beside the ESA score (:mod:`pepso_lightning.study.scoring`).
    score: str | None = None

    def grid_training_batches(self) -> int:
        """The training batches of the grid runs and of the hard pretraining (the K-fold study aside),
        ``limit_train_batches`` an epoch: divided by a device's measured batches per second, the
        time the preset's main study takes on that device.

        >>> preset = StudyPreset(name="x", cases=("c1", "c3"), inits=("user",), epochs=2, limit_train_batches=10)
        >>> preset.grid_training_batches()  # 2 cases x 3 seeds x 1 init x 2 epochs x 10 batches
        120
        """
        if self.limit_train_batches is None:
            raise ValueError(
                f"preset {self.name!r} has limit_train_batches=None (every batch of the data): its batches "
                "per epoch follow the dataset, not the preset"
            )
        pretraining = self.pretrain_epochs if "hard" in self.inits else 0
        grid_epochs = len(self.cases) * len(self.seeds) * len(self.inits) * self.epochs
        return (grid_epochs + pretraining) * self.limit_train_batches

    def __post_init__(self) -> None:
        unknown = [c for c in (*self.cases, *self.kfold_cases) if c not in CASE_LABELS]
        if unknown:
            raise ValueError(f"cases must be among {sorted(CASE_LABELS)}, got {unknown}")
        if "c1" not in self.cases or "c1" not in self.kfold_cases:
            raise ValueError("cases and kfold_cases must include the conventional method 'c1' (the control)")
        bad = [i for i in self.inits if i not in ("user", "hard")]
        if bad or not self.inits:
            raise ValueError(f"inits must be a non-empty subset of ('user', 'hard'), got {self.inits}")
        check_seeds_and_counts(
            self, ("n_images", "epochs", "pretrain_epochs", "kfold_n_images", "kfold_epochs", "jobs", "torch_threads")
        )
        check_study_score(self.score)
        if self.kfold_folds < 2 and self.kfold_folds != 0:
            raise ValueError(f"kfold_folds must be 0 (no K-fold study) or >= 2, got {self.kfold_folds}")

    def replace(self, **changes: Any) -> StudyPreset:
        return dataclasses.replace(self, **changes)


def check_seeds_and_counts(preset: Any, counts: Sequence[str]) -> None:
    """What every preset (of either kind of study) needs: distinct seeds, at least one, and each of
    the fields ``counts`` (images, epochs, processes, ...) at least 1."""
    if not preset.seeds or len(set(preset.seeds)) != len(preset.seeds):
        raise ValueError(f"seeds must be distinct and non-empty, got {preset.seeds}")
    for name in counts:
        if int(getattr(preset, name)) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(preset, name)!r}")


def _demo_overrides() -> tuple[str, ...]:
    """Hydra overrides that reproduce the CPU recipe's model and data (whatever it holds now)."""
    from pepso_lightning.runs.recipe import hydra_overrides

    return hydra_overrides()


# The sizes of the presets that do not keep StudyPreset's defaults (the cpu preset's), one row each:
# images, epochs and batches per epoch of a grid run; epochs of the hard pretraining; folds, images
# and epochs of the K-fold study; worker processes and torch threads per run.
_SIZE_FIELDS = (
    "n_images",
    "epochs",
    "limit_train_batches",
    "pretrain_epochs",
    "kfold_folds",
    "kfold_n_images",
    "kfold_epochs",
    "jobs",
    "torch_threads",
)
_SIZES: dict[str, tuple[int, ...]] = {
    "tiny": (40, 2, 3, 1, 2, 24, 1, 1, 1),
    # The paper: ResNet-50 at 640x480, 100 epochs of 1000 batches of 4, 5000 images (split 80/10/10
    # by the renderer; the paper 4000/500/500), K = 10 over 1000 samples for 30 epochs.
    "paper": (5000, 100, 1000, 100, 10, 1000, 30, 1, 4),
}


def _sizes(name: str) -> dict[str, Any]:
    return dict(zip(_SIZE_FIELDS, _SIZES[name], strict=True))


def _tiny() -> StudyPreset:
    tiny_model = (
        "model.backbone=mobilenet_v3_small",
        "model.image_size=[64,48]",
        "model.num_bins=4",
        "model.head_width=32",
        "model.bottleneck_width=8",
        "trainer.limit_val_batches=2",
        "trainer.limit_test_batches=2",
    )
    notes = "for tests: seconds, meaningless numbers"
    return StudyPreset(
        name="tiny", cases=("c1", "c3"), seeds=(0, 1), base_overrides=tiny_model, notes=notes, **_sizes("tiny")
    )


def _cpu() -> StudyPreset:
    return StudyPreset(name="cpu", base_overrides=_demo_overrides(), notes=CPU_BUDGET_NOTE)


#: The paper preset's starting weights: a COCO detector's ResNet-50 body (pose/weights.py loads it).
PAPER_WEIGHTS = "MaskRCNN_ResNet50_FPN_Weights.COCO_V1"


def _paper() -> StudyPreset:
    # Table 1 cases over 3 seeds (the paper: one run each), from COCO weights as the paper and URSONet
    # start: Mask R-CNN's COCO-trained ResNet-50 body (fetched by torchvision on first use).
    return StudyPreset(
        name="paper",
        base_overrides=("model=resnet50", "trainer=gpu", f"model.weights={PAPER_WEIGHTS}", "data.num_workers=4"),
        notes="the paper's budget; needs a GPU (trainer=gpu, 16-mixed)",
        **_sizes("paper"),
    )


PRESETS = {"tiny": _tiny, "cpu": _cpu, "paper": _paper}


def get_preset(name: str) -> StudyPreset:
    """The named preset (``tiny``, ``cpu`` or ``paper``), built now."""
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]()
