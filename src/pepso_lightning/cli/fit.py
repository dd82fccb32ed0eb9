"""LightningCLI for the pose models (URSONet by default, ``KeypointPoseNet``, any LightningModule by
``--model CLASS_PATH``) and the spacecraft DataModule.

    pepso fit -c conf/soyuz.yaml
    lightning fit -c conf/soyuz.yaml --trainer.fast_dev_run=true
    pepso fit -c soyuz_cpu                       # a config shipped in the package, by name
    pepso fit -c soyuz_keypoints_cpu             # keypoints + PnP: the demo's keypoint recipe
    pepso predict -c soyuz_cpu --ckpt_path last.ckpt --predictions.overlays 8

``PSOSlackCallback`` is configured under ``trainer.callbacks`` like any Lightning callback; leave it
out for the conventional method. ``predict`` writes the poses in the dataset's own format through
:class:`~pepso_lightning.runs.predictions.PosePredictionWriter` (options ``--predictions.*``).
"""

from __future__ import annotations

import importlib
import inspect
import logging
import os
import shutil
import traceback
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger
from lightning.pytorch.utilities import rank_zero_warn

from pepso_lightning.data import SpacecraftDataModule
from pepso_lightning.errors import InputError, as_input_error
from pepso_lightning.runs.predictions import PosePredictionWriter

#: The DataModule's arguments that say which images are served, split how, in which convention:
#: ``predict``, ``validate`` and ``test`` with ``--ckpt_path`` take them from the checkpoint (Lightning
#: keeps the DataModule's ``save_hyperparameters`` there as ``datamodule_hyper_parameters``) where the
#: user leaves them at their defaults, and warn naming each one the user set otherwise. Not among them:
#: how the data load (workers, cache, batch size), what is predicted (``predict_split``), the image size
#: (linked to the model's, which the checkpoint gives), and what only training uses (augmentation, batches).
CHECKPOINT_DATA_ARGS = (
    "data_dir",
    "seed",
    "split",
    "split_fractions",
    "num_folds",
    "fold",
    "urso_y_up",
    "speedplus_domain",
    "synthetic_n",
    "synthetic_variant",
    "synthetic_size",
    "synthetic_max_angle_deg",
    "synthetic_seed",
    "synthetic_depth_range",
)
_CHECKPOINT_PATH_WORDS = ("last", "best", "hpc", "registry")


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


def _plain(value: Any) -> Any:
    """A value as the YAML configs write it, for comparing and naming: lists for tuples, str for paths."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return os.fspath(value) if isinstance(value, os.PathLike) else value


def data_from_checkpoint(given: Mapping[str, Any], saved: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The data arguments to run with, and the ones that differ from the checkpoint's, each as
    ``name=value (checkpoint: value)``: of :data:`CHECKPOINT_DATA_ARGS`, those ``given`` at their default
    take the checkpoint's (``saved``) value; the synthetic set's do not count where a folder is read.

    >>> data_from_checkpoint({"synthetic_n": 1200, "seed": 3}, {"synthetic_n": 24, "seed": 0})
    ({'synthetic_n': 24, 'seed': 3}, ['seed=3 (checkpoint: 0)'])
    """
    signature = inspect.signature(SpacecraftDataModule.__init__).parameters
    chosen = dict(given)
    for name in CHECKPOINT_DATA_ARGS:
        default = signature[name].default
        if name in saved and _plain(given.get(name, default)) == _plain(default):
            chosen[name] = saved[name]
    differing = [
        f"{name}={_plain(chosen.get(name, signature[name].default))!r} (checkpoint: {_plain(saved[name])!r})"
        for name in CHECKPOINT_DATA_ARGS
        if name in saved
        and _plain(chosen.get(name, signature[name].default)) != _plain(saved[name])
        and not (name.startswith("synthetic_") and chosen.get("data_dir") is not None)
    ]
    return chosen, differing


def check_checkpoint_path(ckpt: Any) -> None:
    """A ``--ckpt_path`` that names no file (and no word Lightning resolves, ``last``, ``best`` ...) is
    bad input."""
    if (
        ckpt
        and str(ckpt) not in _CHECKPOINT_PATH_WORDS
        and "://" not in str(ckpt)
        and not str(ckpt).startswith("registry:")
        and not Path(ckpt).is_file()
    ):
        raise InputError(
            f"--ckpt_path {ckpt}: file not found; expected a checkpoint file "
            "(e.g. lightning_logs/version_0/checkpoints/last.ckpt)"
        )


#: The pose models a checkpoint that names no class can be of, told apart by the arguments its
#: hyper-parameters give (URSONet's num_bins, KeypointPoseNet's num_keypoints ...).
POSE_MODELS = ("pepso_lightning.pose.URSONet", "pepso_lightning.pose.KeypointPoseNet")
#: The model of a config whose ``model:`` names no class_path (conf/soyuz.yaml, soyuz_cpu.yaml).
DEFAULT_MODEL = POSE_MODELS[0]


def _not_taken(class_path: str, hparams: Mapping[str, Any]) -> list[str]:
    """The keys of ``hparams`` that the class at ``class_path`` does not take as arguments (all of
    them when there is no such class)."""
    module, _, name = class_path.rpartition(".")
    try:
        init = inspect.signature(getattr(importlib.import_module(module), name).__init__).parameters
    except (ImportError, AttributeError, ValueError, TypeError):
        return sorted(hparams)
    if any(p.kind is p.VAR_KEYWORD for p in init.values()):
        return []
    return sorted(set(hparams) - set(init))


def checkpoint_model_class(ckpt: Path | str, hparams: Mapping[str, Any], configured: str) -> str:
    """The class path to load the hyper-parameters ``hparams`` of a checkpoint that names no class
    into: ``configured`` when it takes them all, else the one pose model of :data:`POSE_MODELS` that
    does; bad input when none does.

    >>> checkpoint_model_class("k.ckpt", {"num_keypoints": 12, "heatmap_stride": 4}, "pepso_lightning.pose.URSONet")
    'pepso_lightning.pose.KeypointPoseNet'
    """
    unknown = _not_taken(configured, hparams)
    if not unknown:
        return configured
    fitting = [path for path in POSE_MODELS if not _not_taken(path, hparams)]
    if len(fitting) == 1:
        return fitting[0]
    raise InputError(
        f"--ckpt_path {ckpt}: its hyper-parameters {unknown} are no arguments of the configured {configured}, "
        f"and no pose model ({', '.join(POSE_MODELS)}) takes all of them; name the checkpoint's model with "
        "--model CLASS_PATH or -c the config it was trained with"
    )


class _HoldBack(logging.Filter):
    """Keeps the records of the loggers it filters until released."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def filter(self, record: logging.LogRecord) -> bool:
        self.records.append(record)
        return False


class CommandRun:
    """One ``pepso fit|validate|test|predict``: Lightning's INFO lines (the seed, the accelerators, the
    tips) are held back until the run starts, so that bad input found before it is the only line
    printed; and what the run created (its log folder) is removed when it fails on bad input.
    Records of a run that never started are printed when it fails otherwise (a bug), dropped on bad input.
    """

    def __init__(self) -> None:
        self._hold = _HoldBack()
        self._loggers: list[logging.Logger] = []
        self.new_folders: list[Path] = []
        self.new_parents: list[Path] = []

    def __enter__(self) -> CommandRun:
        from lightning_utilities.core import rank_zero

        names = {
            "lightning.fabric.utilities.seed",
            "lightning.fabric.utilities.rank_zero",
            "lightning.pytorch.utilities.rank_zero",
            rank_zero.log.name,
        }
        self._loggers = [logging.getLogger(name) for name in sorted(names)]
        for logger in self._loggers:
            logger.addFilter(self._hold)
        return self

    def release(self) -> None:
        """The run starts: the held records are printed, later ones go straight through."""
        for logger in self._loggers:
            logger.removeFilter(self._hold)
        self._loggers = []
        records, self._hold.records = self._hold.records, []
        for record in records:
            logging.getLogger(record.name).handle(record)

    def started(self, trainer: Trainer) -> None:
        """Releases the held records and notes the log folders the run will create."""
        self.release()
        folders = {Path(lg.log_dir) for lg in trainer.loggers if lg.log_dir is not None}
        self.new_folders = sorted(f for f in folders if not f.exists())
        self.new_parents = sorted({f.parent for f in folders if not f.parent.exists()})

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        if error is not None and as_input_error(error) is not None:
            self._hold.records = []
            for folder in self.new_folders:  # made by this run: its logs and config.yaml
                shutil.rmtree(folder, ignore_errors=True)
            for parent in self.new_parents:  # lightning_logs/, if this run made it and left nothing else
                if parent.is_dir() and not any(parent.iterdir()):
                    parent.rmdir()
        self.release()


class PepsoCLI(LightningCLI):
    """LightningCLI whose data follow the model's input size (``model.image_size`` -> ``data.image_size``),
    whose ``validate``/``test``/``predict`` read the data the checkpoint was trained on unless told
    otherwise, whose ``predict`` writes the poses (``--predictions.*``), whose bad input is found before
    the Trainer is built, and whose check runs leave nothing behind.

    Args:
        command_run: the :class:`CommandRun` told when the run starts (a fresh one by default).
    """

    def __init__(self, *args: Any, command_run: CommandRun | None = None, **kwargs: Any) -> None:
        self.command_run = command_run if command_run is not None else CommandRun()
        self._checkpoint_records: dict[str, dict[str, Any]] = {}
        super().__init__(*args, **kwargs)

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        # Any LightningModule by class_path; a config whose model has no class_path is URSONet's
        # arguments (conf/soyuz.yaml), and keypoints + PnP is `class_path: pepso_lightning.pose.KeypointPoseNet`.
        parser.set_defaults({"model": {"class_path": DEFAULT_MODEL}})
        parser.link_arguments("model.init_args.image_size", "data.image_size")

    def _prepare_subcommand_parser(self, klass: type, subcommand: str, **kwargs: Any) -> LightningArgumentParser:
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand == "predict":  # only predict gets the writer (and its options)
            parser.add_lightning_class_args(PosePredictionWriter, "predictions")
        return parser

    def _parse_ckpt_path(self) -> None:
        # Lightning's own reads the checkpoint's hyper-parameters into the model's arguments; a module
        # made outside the CLI (the demo's, a script's) records no class, and jsonargparse reads its
        # hyper-parameters as the default class's, URSONet's. Here the class is named: the checkpoint's,
        # else the configured one when it takes them, else the one pose model that does.
        subcommand = self.config.get("subcommand")
        ckpt = subcommand and self.config[subcommand].get("ckpt_path")
        if not ckpt or not Path(ckpt).is_file():
            return
        hparams = dict(self._checkpoint_record(ckpt).get("hyper_parameters") or {})
        hparams.pop("_instantiator", None)
        if not hparams:
            return
        if "_class_path" in hparams:  # made by LightningCLI in subclass mode
            model = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
        else:
            configured = self.config[subcommand].model.class_path
            model = {"class_path": checkpoint_model_class(ckpt, hparams, configured), "init_args": hparams}
            if model["class_path"] != configured:
                rank_zero_warn(
                    f"--ckpt_path {ckpt}: a {model['class_path']} checkpoint (its hyper-parameters are that "
                    f"model's arguments), not the configured {configured}: {subcommand} with {model['class_path']}"
                )
        self.config = self.parser.parse_object({subcommand: {"model": model}}, self.config)

    def before_instantiate_classes(self) -> None:
        config = self.config[str(self.subcommand)]
        ckpt = config.get("ckpt_path")
        check_checkpoint_path(ckpt)
        if self.subcommand in ("validate", "test", "predict") and ckpt and Path(ckpt).is_file():
            self._data_from_checkpoint(config, Path(ckpt))

    def _checkpoint_record(self, ckpt: str | Path) -> dict[str, Any]:
        """The checkpoint's hyper-parameters (the model's and the DataModule's), read from the file once:
        the model's class and the data both come from them."""
        key = os.fspath(ckpt)
        if key not in self._checkpoint_records:
            import torch

            saved = torch.load(key, weights_only=True, map_location="cpu")
            self._checkpoint_records[key] = {
                name: saved.get(name) for name in ("hyper_parameters", "datamodule_hyper_parameters")
            }
        return self._checkpoint_records[key]

    def _data_from_checkpoint(self, config: Any, ckpt: Path) -> None:
        saved = self._checkpoint_record(ckpt).get("datamodule_hyper_parameters") or {}
        data = config.get("data")
        if not saved or data is None:
            return
        chosen, differing = data_from_checkpoint({k: data.get(k) for k in CHECKPOINT_DATA_ARGS if k in data}, saved)
        for name in CHECKPOINT_DATA_ARGS:
            if name in chosen and name in data:
                data[name] = chosen[name]
        if differing:
            rank_zero_warn(
                f"--ckpt_path {ckpt}: {self.subcommand} on other data than the checkpoint was trained on: "
                f"{', '.join(differing)}; leave them out to use the checkpoint's"
            )

    def instantiate_classes(self) -> None:
        try:
            super().instantiate_classes()
        except (ValueError, TypeError) as error:
            cause = _constructor_error(error)
            # Bad input already (the dataset errors too), a failed download or a bug: as raised.
            if isinstance(cause, InputError) or not isinstance(cause, (ValueError, TypeError)):
                raise cause from None
            # A value a constructor refuses (its message names the argument): bad input, one line.
            raise InputError(" ".join(str(cause).split())) from error

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        # A wrong data folder is reported before the trainer exists (its banners, its log folder).
        if isinstance(self.datamodule, SpacecraftDataModule) and self.datamodule.data_dir is not None:
            self.datamodule.setup()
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
        callbacks = trainer.callbacks  # type: ignore[attr-defined]  # set by Lightning's callback connector
        if getattr(trainer, "fast_dev_run", False):
            # Lightning says checkpointing is off for fast_dev_run, yet ModelCheckpoint(save_last=True)
            # still writes last.ckpt at the end of training: a check run keeps no checkpoint.
            callbacks = [c for c in callbacks if not isinstance(c, ModelCheckpoint)]
        if any(isinstance(c, PosePredictionWriter) and c.output_dir is not None for c in callbacks):
            # Predictions written where the user said: no log folder (of a config.yaml alone) besides.
            callbacks = [c for c in callbacks if not isinstance(c, SaveConfigCallback)]
            trainer.loggers = []
        trainer.callbacks = callbacks  # type: ignore[attr-defined]
        return trainer

    def before_fit(self) -> None:
        self.command_run.started(self.trainer)

    def before_validate(self) -> None:
        self.command_run.started(self.trainer)

    def before_test(self) -> None:
        self.command_run.started(self.trainer)

    def before_predict(self) -> None:
        self.command_run.started(self.trainer)


def _constructor_error(error: BaseException) -> BaseException:
    """The constructor's own error under jsonargparse's wrapping: a subclass-mode model that refuses a
    value (or fails to load its weights) comes back as jsonargparse's ValueError "Does not validate
    against any of the Union subtypes ...", raised from the constructor's error."""
    while error.__cause__ is not None and _raised_in_jsonargparse(error):
        error = error.__cause__
    return error


def _raised_in_jsonargparse(error: BaseException) -> bool:
    frames = traceback.extract_tb(error.__traceback__)
    return bool(frames) and f"{os.sep}jsonargparse{os.sep}" in frames[-1].filename


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Runs the CLI on ``argv`` (``[subcommand, ...]``; None = the command line)."""
    parser_kwargs: dict[str, Any] = {"parser_mode": "omegaconf"}
    if prog is not None:
        parser_kwargs["prog"] = prog
    # The console script hands LightningCLI the command line as ``args`` (to expand packaged config
    # names); LightningCLI warns whenever both are there, which here is every run.
    warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended to run from within Python")
    with CommandRun() as run:
        _cli(argv, parser_kwargs, run)
    return 0


def _cli(argv: Sequence[str] | None, parser_kwargs: dict[str, Any], run: CommandRun) -> None:
    PepsoCLI(
        LightningModule,
        SpacecraftDataModule,
        subclass_mode_model=True,
        args=None if argv is None else [os.fspath(a) for a in expand_packaged_configs(list(argv))],
        save_config_kwargs={"overwrite": True},
        trainer_defaults={
            # Checkpoints are written beside their target and renamed: a kill mid-write keeps the previous one.
            "plugins": [{"class_path": "pepso_lightning.runs.checkpoint.AtomicCheckpointIO"}],
            "logger": default_loggers(),
        },
        parser_kwargs=parser_kwargs,
        command_run=run,
    )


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
