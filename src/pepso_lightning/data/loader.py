"""A DataLoader that Lightning can resume in the middle of an epoch.

Lightning 2.x keeps the ``state_dict()`` of every training loader that has ``state_dict`` /
``load_state_dict`` in the checkpoint (the fit loop's ``"combined_loader"`` entry) and hands it back
to ``load_state_dict()`` on ``trainer.fit(ckpt_path=...)``, before the first batch is fetched. A
plain ``DataLoader`` has neither, so a mid-epoch resume restarts the epoch's data from its first
batch while ``batch_idx`` carries on: the batches after a resume are not the ones the
uninterrupted run trains on. :class:`ResumableDataLoader` records how many batches of the current
epoch it has handed out and, once restored, skips that many at the start of the next iteration.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from typing import Any

from torch.utils.data import BatchSampler, DataLoader

_STATE_VERSION = 1


class ResumableDataLoader(DataLoader):
    """``torch.utils.data.DataLoader`` (same arguments) with ``state_dict`` / ``load_state_dict``.

    The state is ``{"version", "epoch", "batches", "num_batches"}``: the sampler's epoch of the
    iteration in progress and the batches it has served. Restored, the next iteration whose
    sampler epoch equals the saved one (Lightning calls ``set_epoch`` before iterating) starts
    after ``batches`` batches; an epoch that was served in full, or another epoch, starts from
    the beginning (the latter with a warning). The data order must depend only on the sampler's
    seed and epoch (true of :class:`~pepso_lightning.data.SeededEpochSampler`).

    With a sampler that has ``skip_next`` (``SeededEpochSampler``) and the default batch sampler,
    the skipped batches are never loaded; otherwise (e.g. Lightning's ``DistributedSamplerWrapper``
    under DDP) they are loaded and dropped, which costs time but gives the same batches.

    >>> from torch.utils.data import Dataset
    >>> from pepso_lightning.data.dataset import SeededEpochSampler
    >>> class Ids(Dataset):  # serves the sample index of an (index, seed) key
    ...     def __len__(self): return 10
    ...     def __getitem__(self, key): return key[0]
    >>> loader = ResumableDataLoader(Ids(), batch_size=2, sampler=SeededEpochSampler(10, seed=1))
    >>> it = iter(loader); first = [next(it).tolist() for _ in range(2)]
    >>> state = loader.state_dict(); state["batches"]
    2
    >>> rest = [b.tolist() for b in it]
    >>> again = ResumableDataLoader(Ids(), batch_size=2, sampler=SeededEpochSampler(10, seed=1))
    >>> again.load_state_dict(state)
    >>> [b.tolist() for b in again] == rest
    True
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._iteration_epoch: int | None = None
        self._served = 0
        self._pending: tuple[int | None, int] | None = None

    def state_dict(self) -> dict[str, Any]:
        return {
            "version": _STATE_VERSION,
            "epoch": self._iteration_epoch,
            "batches": int(self._served),
            "num_batches": len(self),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        missing = [k for k in ("epoch", "batches") if k not in state_dict]
        if missing:
            raise KeyError(f"ResumableDataLoader state is missing {missing}; got keys {sorted(state_dict)}")
        if int(state_dict.get("version", 1)) > _STATE_VERSION:
            raise ValueError(f"ResumableDataLoader state version {state_dict['version']} is newer than this code")
        batches = int(state_dict["batches"])
        saved_total = state_dict.get("num_batches")
        if saved_total is not None and int(saved_total) != len(self):
            warnings.warn(
                f"ResumableDataLoader: the checkpoint's loader had {saved_total} batches per epoch, this one has "
                f"{len(self)}; the interrupted epoch restarts from its first batch",
                stacklevel=2,
            )
            self._pending = None
            return
        # An epoch served in full (an epoch-end checkpoint) leaves nothing to skip.
        self._pending = (state_dict["epoch"], batches) if 0 < batches < len(self) else None

    def __iter__(self) -> Any:  # a generator over the batches, not DataLoader's iterator class
        return self._iterate()

    def _sampler_epoch(self) -> int | None:
        epoch = getattr(self.sampler, "epoch", None)
        return int(epoch) if isinstance(epoch, int) else None

    def _iterate(self) -> Iterator[Any]:
        # A generator: its body runs at the first `next`, after Lightning's `set_epoch`.
        epoch = self._sampler_epoch()
        skip = 0
        if self._pending is not None:
            saved_epoch, batches = self._pending
            self._pending = None
            if saved_epoch is None or epoch is None or saved_epoch == epoch:
                skip = batches
            else:
                warnings.warn(
                    f"ResumableDataLoader: the restored position is in epoch {saved_epoch} but this "
                    f"iteration is epoch {epoch}; starting from its first batch",
                    stacklevel=2,
                )
        self._iteration_epoch, self._served = epoch, skip
        by_sampler = (
            skip > 0
            and callable(getattr(self.sampler, "skip_next", None))
            and type(self.batch_sampler) is BatchSampler
            and self.batch_size is not None
        )
        if by_sampler:
            self.sampler.skip_next(skip * int(self.batch_size or 0))  # type: ignore[attr-defined]
        iterator = super().__iter__()
        if skip and not by_sampler:
            for _ in range(skip):
                try:
                    next(iterator)
                except StopIteration:
                    return
        for batch in iterator:
            self._served += 1
            yield batch
