"""A checkpoint write that is killed or fails leaves the previous checkpoint whole and loadable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import textwrap

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO
from toys import DictData, RecordingModel, loader, make_trainer

from pepso_lightning import PSOSlackCallback
from pepso_lightning.runs.checkpoint import AtomicCheckpointIO, atomic_torch_save
from pepso_lightning.runs.experiment import fit_and_test


class FailingWriter:
    """Stands in for torch.save: writes half of the real bytes, then fails like a full disk."""

    def __init__(self, real):
        self.real = real

    def __call__(self, obj, f, *args, **kwargs):
        import io

        buffer = io.BytesIO()
        self.real(obj, buffer)
        f.write(buffer.getvalue()[: len(buffer.getvalue()) // 2])
        raise OSError(28, "No space left on device")


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temp(tmp_path, monkeypatch):
    path = tmp_path / "last.ckpt"
    atomic_torch_save({"step": 1, "w": torch.arange(1000.0)}, path)
    monkeypatch.setattr(torch, "save", FailingWriter(torch.save))
    with pytest.raises(OSError, match="No space left"):
        atomic_torch_save({"step": 2, "w": torch.zeros(1000)}, path)
    monkeypatch.undo()
    assert torch.load(path, weights_only=True)["step"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


KILLED_WRITER = textwrap.dedent("""
    import io, os, signal, sys, torch
    from pepso_lightning.runs.checkpoint import AtomicCheckpointIO
    real = torch.save
    def half_then_die(obj, f, *args, **kwargs):
        buffer = io.BytesIO(); real(obj, buffer); data = buffer.getvalue()
        f.write(data[: len(data) // 2]); f.flush(); os.fsync(f.fileno())
        os.kill(os.getpid(), signal.SIGKILL)
    torch.save = half_then_die
    AtomicCheckpointIO().save_checkpoint({"step": 2, "w": torch.zeros(100000)}, sys.argv[1])
""")


def test_sigkill_in_the_middle_of_a_write_keeps_the_previous_checkpoint(tmp_path):
    path = tmp_path / "last.ckpt"
    AtomicCheckpointIO().save_checkpoint({"step": 1, "w": torch.arange(100000.0)}, path)
    before = path.read_bytes()
    proc = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    (temp,) = tmp_path.glob(".last.ckpt.*.tmp")  # the killed write got half-way, into its temp file
    assert 0 < temp.stat().st_size < len(before)
    assert path.read_bytes() == before and torch.load(path, weights_only=True)["step"] == 1
    AtomicCheckpointIO().save_checkpoint({"step": 3}, path)  # the next save removes the leftover
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]
    assert torch.load(path, weights_only=True) == {"step": 3}


def test_lightnings_default_writer_stages_in_the_system_temp_folder(tmp_path, monkeypatch):
    """Why AtomicCheckpointIO exists: TorchCheckpointIO's temp file is not beside the target, so its final
    move is a copy (not atomic) whenever the system temp folder is on another file system."""
    folders = []
    real_mkstemp = tempfile.mkstemp

    def spy(*args, **kwargs):
        folders.append(kwargs.get("dir"))
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", spy)
    TorchCheckpointIO().save_checkpoint({"a": 1}, tmp_path / "ckpt" / "x.ckpt")
    AtomicCheckpointIO(fsync=False).save_checkpoint({"a": 1}, tmp_path / "ckpt" / "y.ckpt")
    assert folders == [None, tmp_path / "ckpt"]  # None: tempfile.gettempdir()


def test_trainer_with_atomic_io_resumes_from_its_last_checkpoint(tmp_path):
    torch.manual_seed(0)
    ckpt = ModelCheckpoint(dirpath=tmp_path / "ckpt", every_n_train_steps=2, save_last=True)
    trainer = make_trainer(
        [PSOSlackCallback(seed=0), ckpt],
        tmp_path,
        max_epochs=2,
        enable_checkpointing=True,
        plugins=[AtomicCheckpointIO()],
    )
    trainer.fit(RecordingModel(), loader(n=16))
    assert not list((tmp_path / "ckpt").glob(".*"))
    last = torch.load(tmp_path / "ckpt" / "last.ckpt", weights_only=True)
    assert last["global_step"] == 8
    resumed = make_trainer([PSOSlackCallback(seed=0)], tmp_path, max_epochs=3, plugins=[AtomicCheckpointIO()])
    resumed.fit(RecordingModel(), loader(n=16), ckpt_path=str(tmp_path / "ckpt" / "last.ckpt"))
    assert resumed.global_step == 12


class ProbeIO(Callback):
    def on_train_start(self, trainer, pl_module):
        self.io = trainer.strategy.checkpoint_io


def test_the_run_layer_writes_checkpoints_atomically(tmp_path):
    probe = ProbeIO()
    dm = pl.LightningDataModule.from_datasets(train_dataset=DictData(16), batch_size=4)
    fit_and_test(
        RecordingModel,
        dm,
        out_dir=tmp_path,
        callbacks=[probe, PSOSlackCallback(seed=0)],
        test=False,
        trainer_kwargs=dict(max_epochs=1, accelerator="cpu", enable_progress_bar=False, enable_model_summary=False),
    )
    assert isinstance(probe.io, AtomicCheckpointIO)
    (checkpoint,) = (tmp_path / "logs" / "checkpoints").glob("*.ckpt")
    assert torch.load(checkpoint, weights_only=True)["global_step"] == 4
    own = TorchCheckpointIO()  # a CheckpointIO the caller passes is kept
    fit_and_test(
        RecordingModel,
        dm,
        out_dir=tmp_path / "own",
        callbacks=[probe, PSOSlackCallback(seed=0)],
        test=False,
        trainer_kwargs=dict(max_epochs=1, accelerator="cpu", enable_progress_bar=False, plugins=[own]),
    )
    assert probe.io is own


def test_atomic_writes_get_the_mode_of_a_plain_write(tmp_path):
    """mkstemp makes 0o600 files; the atomic writers give results the usual 0o666 & ~umask."""

    from pepso_lightning.files import atomic_torch_save, write_text_atomic

    umask = os.umask(0o022)
    try:
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
        write_text_atomic(tmp_path / "a.txt", "x")
        atomic_torch_save({"w": 1}, tmp_path / "a.ckpt", fsync=False)
        for path in (tmp_path / "a.txt", tmp_path / "a.ckpt"):
            assert (path.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777) == 0o644, path
    finally:
        os.umask(umask)
