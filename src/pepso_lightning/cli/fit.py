"""LightningCLI for the URSONet pose model and the spacecraft DataModule.

    pepso fit -c conf/soyuz.yaml
    lightning fit -c conf/soyuz.yaml --trainer.fast_dev_run=true
    pepso fit -c soyuz_cpu                       # a config shipped in the package, by name
    pepso predict -c soyuz_cpu --ckpt_path last.ckpt --predictions.overlays 8

``PSOSlackCallback`` is configured under ``trainer.callbacks`` like any Lightning callback; leave it
out for the conventional method. ``predict`` writes the poses in the dataset's own format through
:class:`~pepso_lightning.runs.predictions.PosePredictionWriter` (options ``--predictions.*``).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from pepso_lightning.data import SpacecraftDataModule
from pepso_lightning.errors import InputError
from pepso_lightning.pose import URSONet
from pepso_lightning.runs.predictions import PosePredictionWriter


def default_loggers() -> list[dict[str, Any]]:
    """CSV (``metrics.csv``) and TensorBoard (event files for ``tensorboard --logdir lightning_logs``),
    both into ``lightning_logs/version_N``: the TensorBoard logger is given the CSV one's version
    when the trainer is built, so the two share one folder."""
    return [
        {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": ".", "name": "lightning_logs"}},
        {
            "class_path": "lightning.pytorch.loggers.TensorBoardLogger",
            "init_args": {"save_dir": ".", "name": "lightning_logs"},
        },
    ]


class PepsoCLI(LightningCLI):
    """LightningCLI whose data follow the model's input size (``model.image_size`` -> ``data.image_size``),
    whose ``predict`` writes the poses (``--predictions.*``), and whose check runs leave nothing behind."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.link_arguments("model.image_size", "data.image_size")

    def _prepare_subcommand_parser(self, klass: type, subcommand: str, **kwargs: Any) -> LightningArgumentParser:
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand == "predict":  # only predict gets the writer (and its options)
            parser.add_lightning_class_args(PosePredictionWriter, "predictions")
        return parser

    def instantiate_classes(self) -> None:
        try:
            super().instantiate_classes()
        except (ValueError, TypeError) as error:
            if isinstance(error, InputError):  # the dataset errors too
                raise
            # A value a constructor refuses (its message names the argument): bad input, one line.
            raise InputError(" ".join(str(error).split())) from error

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        trainer = super().instantiate_trainer(**kwargs)
        loggers = trainer.loggers
        tensorboard = [lg for lg in loggers if isinstance(lg, TensorBoardLogger)]
        csv = [lg for lg in loggers if isinstance(lg, CSVLogger)]
        if (
            len(tensorboard) == 1
            and len(csv) == 1
            and tensorboard[0]._version is None
            and Path(tensorboard[0].root_dir) == Path(csv[0].root_dir)
        ):
            # One folder for both: the TensorBoard logger takes the CSV logger's version.
            tensorboard[0]._version = csv[0].version
        if getattr(trainer, "fast_dev_run", False):
            # Lightning says checkpointing is off for fast_dev_run, yet ModelCheckpoint(save_last=True)
            # still writes last.ckpt at the end of training: a check run keeps no checkpoint.
            callbacks = trainer.callbacks  # type: ignore[attr-defined]  # set by Lightning's callback connector
            trainer.callbacks = [c for c in callbacks if not isinstance(c, ModelCheckpoint)]  # type: ignore[attr-defined]
        return trainer

    def _check_input(self) -> None:
        # A wrong data folder or checkpoint path is reported before the trainer makes its log folder.
        ckpt = self.config.get(str(self.subcommand), {}).get("ckpt_path")
        if (
            ckpt
            and str(ckpt) not in ("last", "best", "hpc", "registry")
            and "://" not in str(ckpt)
            and not str(ckpt).startswith("registry:")
            and not Path(ckpt).is_file()
        ):
            raise InputError(
                f"--ckpt_path {ckpt}: file not found; expected a checkpoint file "
                "(e.g. lightning_logs/version_0/checkpoints/last.ckpt)"
            )
        if isinstance(self.datamodule, SpacecraftDataModule) and self.datamodule.data_dir is not None:
            self.datamodule.setup()

    def before_fit(self) -> None:
        self._check_input()

    def before_validate(self) -> None:
        self._check_input()

    def before_test(self) -> None:
        self._check_input()

    def before_predict(self) -> None:
        self._check_input()


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Runs the CLI on ``argv`` (``[subcommand, ...]``; None = the command line)."""
    parser_kwargs: dict[str, Any] = {"parser_mode": "omegaconf"}
    if prog is not None:
        parser_kwargs["prog"] = prog
    # The console script hands LightningCLI the command line as ``args`` (to expand packaged config
    # names); LightningCLI warns whenever both are there, which here is every run.
    warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended to run from within Python")
    PepsoCLI(
        URSONet,
        SpacecraftDataModule,
        args=None if argv is None else [os.fspath(a) for a in expand_packaged_configs(list(argv))],
        save_config_kwargs={"overwrite": True},
        trainer_defaults={
            # Checkpoints are written beside their target and renamed: a kill mid-write keeps the previous one.
            "plugins": [{"class_path": "pepso_lightning.runs.checkpoint.AtomicCheckpointIO"}],
            "logger": default_loggers(),
        },
        parser_kwargs=parser_kwargs,
    )
    return 0


def expand_packaged_configs(args: list[str]) -> list[str]:
    """``-c NAME`` / ``--config NAME`` where NAME is not a file but a config shipped in the package
    (``soyuz``, ``soyuz_cpu``; see :mod:`pepso_lightning.configs`) becomes that config's path."""
    from pepso_lightning.configs import packaged_config_path

    out = list(args)
    for i, arg in enumerate(out[:-1]):
        if arg in ("-c", "--config"):
            value = out[i + 1]
            if not Path(value).exists():
                path = packaged_config_path(value)
                if path is not None:
                    out[i + 1] = str(path)
    for i, arg in enumerate(out):
        if arg.startswith("--config="):
            value = arg.split("=", 1)[1]
            if not Path(value).exists():
                path = packaged_config_path(value)
                if path is not None:
                    out[i] = f"--config={path}"
    return out
