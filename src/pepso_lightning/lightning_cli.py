"""LightningCLI for the URSONet pose model and the spacecraft DataModule.

    pepso fit -c conf/soyuz.yaml
    lightning fit -c conf/soyuz.yaml --trainer.fast_dev_run=true
    pepso fit -c conf/soyuz_cpu.yaml --print_config

``PSOSlackCallback`` is configured under ``trainer.callbacks`` like any Lightning callback; leave it
out for the conventional method.
"""

from __future__ import annotations

from collections.abc import Sequence

from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from pepso_lightning.data import SpacecraftDataModule
from pepso_lightning.pose import URSONet


class PepsoCLI(LightningCLI):
    """LightningCLI whose data follow the model's input size (``model.image_size`` -> ``data.image_size``)."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.link_arguments("model.image_size", "data.image_size")


def main(argv: Sequence[str] | None = None) -> int:
    PepsoCLI(
        URSONet,
        SpacecraftDataModule,
        args=None if argv is None else list(argv),
        save_config_kwargs={"overwrite": True},
        # Checkpoints are written beside their target and renamed: a kill mid-write keeps the previous one.
        trainer_defaults={"plugins": [{"class_path": "pepso_lightning.checkpoint.AtomicCheckpointIO"}]},
        parser_kwargs={"parser_mode": "omegaconf"},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
