"""The one way this package writes a file: atomically.

Every file is written to a temporary file beside its target (``.<name>.XXXX.tmp``, mode as a plain
``open`` would give) and renamed onto it with ``os.replace``, so that a kill at any point leaves the
target as it was or complete and new, never partial; a failed write removes its temporary file.
:func:`atomic_path` is the primitive (for writers that want a path, such as the ONNX exporter or
``numpy.lib.format.open_memmap``); the others write bytes, text, JSON or a ``torch.save``.
What a run folder holds, and under which names, is :mod:`pepso_lightning.runs.layout`'s business.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = [
    "TEMP_SUFFIX",
    "atomic_path",
    "atomic_torch_save",
    "default_file_mode",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]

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


@contextmanager
def atomic_path(path: str | os.PathLike[str], *, fsync: bool = False, remove_stale: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed onto ``path`` when the block ends
    without an exception, removed when it raises.

    ``fsync`` flushes the file and the rename to the disk (survives a power loss, not only a kill);
    ``remove_stale`` also removes temporary files of ``path`` that an earlier killed write left.

    >>> folder = Path(tempfile.mkdtemp())
    >>> with atomic_path(folder / "a.txt") as tmp:
    ...     _ = tmp.write_text("done")
    >>> (folder / "a.txt").read_text(), sorted(p.name for p in folder.iterdir())
    ('done', ['a.txt'])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=_temp_prefix(path), suffix=TEMP_SUFFIX)
    default_file_mode(fd)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(path.parent)
    if remove_stale:
        for stale in path.parent.glob(f"{_temp_prefix(path)}*{TEMP_SUFFIX}"):
            stale.unlink(missing_ok=True)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, *, fsync: bool = False) -> Path:
    """Writes ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Writes ``text`` (UTF-8, newlines as given) to ``path`` atomically; returns the path."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """JSON (sorted keys, indent 2) with non-finite numbers written as null, atomically.

    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = write_json_atomic(folder / "r.json", {"b": float("nan"), "a": [1.5, float("inf")]})
    >>> (folder / "r.json").read_text()
    '{\\n  "a": [\\n    1.5,\\n    null\\n  ],\\n  "b": null\\n}\\n'
    """
    return write_text_atomic(path, json.dumps(_finite(obj), indent=2, sort_keys=True) + "\n")


def atomic_torch_save(obj: Any, path: str | os.PathLike[str], fsync: bool = True) -> Path:
    """``torch.save(obj, path)`` atomically, fsync-ed by default; temporary files of ``path`` left by a
    killed write (``.<name>.*.tmp``) are removed.

    >>> import torch
    >>> folder = Path(tempfile.mkdtemp())
    >>> atomic_torch_save({"w": torch.ones(2)}, folder / "a.ckpt").name
    'a.ckpt'
    >>> torch.load(folder / "a.ckpt", weights_only=True)["w"].tolist(), sorted(p.name for p in folder.iterdir())
    ([1.0, 1.0], ['a.ckpt'])
    """
    import torch

    with atomic_path(path, fsync=fsync, remove_stale=True) as tmp, open(tmp, "wb") as f:
        torch.save(obj, f)
    return Path(path)
