"""Checkpoint files that a kill during the write cannot spoil.

Lightning's ``TorchCheckpointIO`` (2.6) serialises to memory and writes through an fsspec transaction:
the bytes go to a file from ``tempfile.mkstemp()`` in the *system* temp folder, which is then
``shutil.move``-d onto the target. That is a rename (atomic) only when the temp folder and the
checkpoint folder are on one file system; across file systems (a tmpfs ``/tmp``, a network or
scratch volume for the runs) the move is a copy into the target, and a kill during the copy
leaves a truncated ``last.ckpt``. Nothing is fsync-ed, and a killed write leaves its temp file in
``/tmp``. :class:`AtomicCheckpointIO` writes beside the target, fsyncs, renames with
``os.replace`` and fsyncs the folder, so the target always holds either the previous or the new
complete checkpoint.

    trainer = Trainer(plugins=[AtomicCheckpointIO()], callbacks=[ModelCheckpoint(save_last=True)])
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.utilities.types import _PATH
from lightning.pytorch.plugins.io import TorchCheckpointIO
from typing_extensions import override

__all__ = ["AtomicCheckpointIO", "atomic_torch_save", "default_file_mode"]

TEMP_SUFFIX = ".tmp"


def _temp_prefix(path: Path) -> str:
    return f".{path.name}."


def default_file_mode(fd: int) -> None:
    """Gives the file of ``fd`` the mode a plain ``open(path, "w")`` would (0o666 less the umask):
    ``tempfile.mkstemp`` makes it 0o600, which a rename would keep (results unreadable by others)."""
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.fchmod(fd, 0o666 & ~umask)
    except (AttributeError, OSError):  # pragma: no cover - Windows has no fchmod
        pass


def atomic_torch_save(obj: Any, path: str | os.PathLike[str], fsync: bool = True) -> Path:
    """``torch.save(obj, path)`` via a temp file in the same folder and ``os.replace``.

    A kill at any point leaves ``path`` as it was (absent, or the previous complete file) or
    complete and new; never partial. Temp files of ``path`` that an earlier killed write left
    behind (``.<name>.*.tmp``) are removed. With ``fsync`` the data and the rename are flushed to
    the disk, so that they survive a power loss as well.

    >>> import tempfile, torch
    >>> folder = Path(tempfile.mkdtemp())
    >>> atomic_torch_save({"w": torch.ones(2)}, folder / "a.ckpt").name
    'a.ckpt'
    >>> torch.load(folder / "a.ckpt", weights_only=True)["w"].tolist(), sorted(p.name for p in folder.iterdir())
    ([1.0, 1.0], ['a.ckpt'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temp_prefix(path), suffix=TEMP_SUFFIX)
    default_file_mode(fd)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(path.parent)
    for stale in path.parent.glob(f"{_temp_prefix(path)}*{TEMP_SUFFIX}"):
        stale.unlink(missing_ok=True)  # left by a write that was killed
    return path


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows: folders cannot be opened; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` whose local writes are atomic (temp file beside the target, fsync,
    ``os.replace``). Remote URLs (``s3://`` ...) go to Lightning's own writer unchanged.

    Args:
        fsync: flush file and folder to the disk before and after the rename (survives power
            loss, not only a killed process); ``False`` saves a few milliseconds per checkpoint.
    """

    def __init__(self, fsync: bool = True) -> None:
        super().__init__()
        self.fsync = bool(fsync)

    @override
    def save_checkpoint(self, checkpoint: dict[str, Any], path: _PATH, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__}.save_checkpoint takes no storage_options, got {storage_options!r}")
        if "://" in str(path) and not str(path).startswith("file://"):
            super().save_checkpoint(checkpoint, path)
            return
        atomic_torch_save(checkpoint, str(path).removeprefix("file://"), fsync=self.fsync)
