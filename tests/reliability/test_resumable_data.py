"""The training loader resumes in the middle of an epoch, and a mid-epoch resume of a real run
(URSONet + SpacecraftDataModule + PSOSlackCallback, in process) trains on the same batches as the
uninterrupted run; with a plain DataLoader it does not (the gap this closes)."""

from __future__ import annotations

import warnings
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from torch.utils.data import DataLoader

from pepso_lightning import PSOSlackCallback
from pepso_lightning.data import SeededEpochSampler, SpacecraftDataModule
from pepso_lightning.data.loader import ResumableDataLoader
from pepso_lightning.pose import URSONet
from pepso_lightning.runs.checkpoint import AtomicCheckpointIO
from support import quiet_trainer, tiny_ursonet


def datamodule(root: Path, **kwargs) -> SpacecraftDataModule:
    options = dict(image_size=(64, 48), batch_size=4, augment=True, seed=0)
    options.update(kwargs)
    return SpacecraftDataModule(root, **options)


def epoch_batches(loader, epoch: int, stop: int | None = None) -> list[dict]:
    loader.sampler.set_epoch(epoch)
    if stop is None:
        return list(loader)
    iterator = iter(loader)
    return [next(iterator) for _ in range(stop)]  # then left unfinished, as a killed run leaves it


def assert_same_batches(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x["sample_id"] == y["sample_id"]
        for key in ("image", "position", "quaternion", "camera_matrix"):
            assert torch.equal(x[key], y[key]), key


@pytest.mark.parametrize("num_workers", [0, 2])
def test_loader_state_resumes_the_epoch_after_the_served_batches(tiny_dataset, num_workers):
    dm = datamodule(tiny_dataset, num_workers=num_workers)
    loader = dm.train_dataloader()
    assert isinstance(loader, ResumableDataLoader) and len(loader) == 5
    full = epoch_batches(dm.train_dataloader(), epoch=1)
    assert len(full) == 5
    epoch_batches(loader, epoch=1, stop=2)  # serve 2 batches of epoch 1, then "die"
    state = loader.state_dict()
    assert state == {"version": 1, "epoch": 1, "batches": 2, "num_batches": 5}
    # A new process: a new DataModule and loader restored from the state.
    restored = datamodule(tiny_dataset, num_workers=num_workers).train_dataloader()
    restored.load_state_dict(state)
    assert_same_batches(epoch_batches(restored, epoch=1), full[2:])
    assert_same_batches(epoch_batches(restored, epoch=2), epoch_batches(dm.train_dataloader(), epoch=2))


def test_under_lightnings_distributed_sampler_wrapper_the_served_batches_are_dropped(tiny_dataset):
    """Under DDP Lightning wraps our sampler (DistributedSamplerWrapper, one shard per rank): the loader
    cannot skip through the sampler and loads and drops the served batches instead; same batches."""
    from lightning.fabric.utilities.distributed import DistributedSamplerWrapper

    train = datamodule(tiny_dataset).dataset("train")

    def rank_loader(rank: int) -> ResumableDataLoader:
        sampler = DistributedSamplerWrapper(
            SeededEpochSampler(len(train), seed=0), num_replicas=2, rank=rank, shuffle=False
        )
        return ResumableDataLoader(train, batch_size=2, sampler=sampler)

    for rank in (0, 1):
        full = epoch_batches(rank_loader(rank), epoch=1)
        assert len(full) == 5  # 10 of the 20 samples per rank
        loader = rank_loader(rank)
        epoch_batches(loader, epoch=1, stop=3)
        restored = rank_loader(rank)
        restored.load_state_dict(loader.state_dict())
        assert_same_batches(epoch_batches(restored, epoch=1), full[3:])


def test_an_epoch_end_state_starts_the_next_epoch_from_its_first_batch(tiny_dataset):
    dm = datamodule(tiny_dataset)
    loader = dm.train_dataloader()
    epoch_batches(loader, epoch=0)
    assert loader.state_dict()["batches"] == 5
    restored = dm.train_dataloader()
    restored.load_state_dict(loader.state_dict())
    assert_same_batches(epoch_batches(restored, epoch=1), epoch_batches(dm.train_dataloader(), epoch=1))


def test_a_state_of_another_epoch_or_length_restarts_the_epoch_with_a_warning(tiny_dataset):
    dm = datamodule(tiny_dataset)
    restored = dm.train_dataloader()
    restored.load_state_dict({"version": 1, "epoch": 0, "batches": 2, "num_batches": 5})
    with pytest.warns(UserWarning, match="restored position is in epoch 0 but this iteration is epoch 3"):
        batches = epoch_batches(restored, epoch=3)
    assert_same_batches(batches, epoch_batches(dm.train_dataloader(), epoch=3))
    other = datamodule(tiny_dataset, batch_size=2).train_dataloader()  # 10 batches per epoch
    with pytest.warns(UserWarning, match="had 5 batches per epoch, this one has 10"):
        other.load_state_dict({"version": 1, "epoch": 0, "batches": 2, "num_batches": 5})
    assert len(epoch_batches(other, epoch=0)) == 10
    with pytest.raises(KeyError, match="missing \\['batches'\\]"):
        other.load_state_dict({"epoch": 0})


def test_a_datamodule_with_path_arguments_writes_checkpoints_that_load_with_weights_only(tiny_dataset, tmp_path):
    dm = datamodule(Path(tiny_dataset), cache="disk", cache_dir=tmp_path / "cache")
    assert dm.hparams.data_dir == str(tiny_dataset) and dm.hparams.cache_dir == str(tmp_path / "cache")
    assert isinstance(dm.data_dir, Path)
    # Lightning stores these as `datamodule_hyper_parameters`; fit(ckpt_path=...) loads with weights_only=True.
    torch.save({"datamodule_hyper_parameters": dict(dm.hparams)}, tmp_path / "x.ckpt")
    assert torch.load(tmp_path / "x.ckpt", weights_only=True)["datamodule_hyper_parameters"]["data_dir"] == str(
        tiny_dataset
    )


def test_a_model_with_a_path_weights_argument_keeps_a_str_in_its_hparams(tmp_path):
    backbone = tmp_path / "backbone.pt"
    torch.save(
        URSONet(backbone="resnet18_half", image_size=(64, 48), num_bins=4, head_width=8).net.backbone.state_dict(),
        backbone,
    )
    model = URSONet(backbone="resnet18_half", image_size=(64, 48), num_bins=4, head_width=8, weights=backbone)
    assert model.hparams.weights == str(backbone)
    torch.save({"hyper_parameters": dict(model.hparams)}, tmp_path / "x.ckpt")
    assert torch.load(tmp_path / "x.ckpt", weights_only=True)["hyper_parameters"]["weights"] == str(backbone)


# ------------------------------------------------------------------------------ in-process runs
class Crash(Exception):
    pass


class CrashAt(Callback):
    def __init__(self, step: int | None) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            raise Crash(f"crash after step {self.step}")


class Trace(Callback):
    def __init__(self) -> None:
        self.ids: dict[int, list[str]] = {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.ids[trainer.global_step] = list(batch["sample_id"])


def fit(root: Path, out: Path, *, crash_at: int | None = None, resume: bool = False, plain_loader: bool = False):
    pl.seed_everything(0, workers=True, verbose=False)
    model = tiny_ursonet()
    dm = datamodule(root)
    if plain_loader:  # the same batches from a plain DataLoader: what Lightning cannot resume

        def plain() -> DataLoader:
            train = dm.dataset("train")
            return DataLoader(train, batch_size=4, sampler=SeededEpochSampler(len(train), seed=0))

        dm.train_dataloader = plain
    pso = PSOSlackCallback(
        omega=0.5, fitness_keys=("loss", "loss_position", "loss_orientation"), seed=3, history_file=None
    )
    trace = Trace()
    trainer = quiet_trainer(
        max_epochs=2,
        enable_checkpointing=True,
        limit_val_batches=0,
        default_root_dir=str(out),
        plugins=[AtomicCheckpointIO(fsync=False)],
        callbacks=[
            pso,
            trace,
            CrashAt(crash_at),
            ModelCheckpoint(dirpath=out / "ckpt", every_n_train_steps=3, save_top_k=-1, save_last=True),
        ],
    )
    try:
        trainer.fit(model, datamodule=dm, ckpt_path=str(out / "ckpt" / "last.ckpt") if resume else None)
    except Crash:
        return None
    return model, pso, trace


def test_mid_epoch_resume_of_a_real_run_trains_on_the_same_batches(tiny_dataset, tmp_path):
    model, pso, trace = fit(tiny_dataset, tmp_path / "reference")
    assert fit(tiny_dataset, tmp_path / "run", crash_at=8) is None  # last checkpoint: step 6, epoch 1 batch 1
    assert torch.load(tmp_path / "run" / "ckpt" / "last.ckpt", weights_only=True)["global_step"] == 6
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed_model, resumed_pso, resumed_trace = fit(tiny_dataset, tmp_path / "run", resume=True)
    assert not [w for w in caught if "not resumable" in str(w.message)]
    assert sorted(resumed_trace.ids) == [6, 7, 8, 9]
    assert all(resumed_trace.ids[s] == trace.ids[s] for s in resumed_trace.ids)
    for key, value in model.state_dict().items():
        assert torch.equal(value, resumed_model.state_dict()[key]), key
    a, b = pso.swarm.state_dict(), resumed_pso.swarm.state_dict()
    for key, value in a.items():
        assert torch.equal(value, b[key]) if isinstance(value, torch.Tensor) else value == b[key], key


def test_without_a_resumable_loader_lightning_restarts_the_epoch_data(tiny_dataset, tmp_path):
    """The control: the same resume with a plain DataLoader warns and trains on other batches."""
    _, _, trace = fit(tiny_dataset, tmp_path / "reference", plain_loader=True)
    assert fit(tiny_dataset, tmp_path / "run", crash_at=8, plain_loader=True) is None
    with pytest.warns(UserWarning, match="not resumable"):
        _, _, resumed_trace = fit(tiny_dataset, tmp_path / "run", resume=True, plain_loader=True)
    # Steps 6.. of epoch 1 got the epoch's first batches again instead of batches 1..4.
    assert resumed_trace.ids[6] == trace.ids[5] != trace.ids[6]
