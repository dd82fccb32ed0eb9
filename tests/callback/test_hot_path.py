"""The callback's per-batch hooks read no tensor value on the host inside a real fit."""

from __future__ import annotations

import torch
from host_reads import HostReadProbe
from toys import RecordingModel, loader, make_trainer

from pepso_lightning import PSOSlackCallback


class ProbedPSO(PSOSlackCallback):
    """The real callback with a host-read probe around its two per-batch hooks."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.reads: list[tuple[int, str, tuple[str, str]]] = []
        self.probed_steps = 0

    def _probed(self, hook, trainer, *args):
        with HostReadProbe() as probe:
            hook(trainer, *args)
        self.reads += [(trainer.current_epoch, hook.__name__, read) for read in probe.reads]
        self.probed_steps += 1

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._probed(super().on_train_batch_start, trainer, pl_module, batch, batch_idx)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._probed(super().on_train_batch_end, trainer, pl_module, outputs, batch, batch_idx)


def test_per_batch_hooks_make_no_host_reads_in_a_fit(tmp_path):
    torch.manual_seed(0)
    # Eq. 5 with three keys, gradient accumulation and bounds that the particles hit: every branch
    # of the per-step path runs; three epochs so that particles move towards finite bests.
    pso = ProbedPSO(fitness_keys=("loss", "loss_a", "loss_b"), lower=-0.5, upper=0.5, seed=0)
    make_trainer([pso], tmp_path, max_epochs=3, accumulate_grad_batches=2).fit(RecordingModel(), loader(n=24))
    assert pso.probed_steps == 2 * 6 * 3
    assert pso.reads == []


def test_the_raise_policy_is_the_one_documented_read_per_step(tmp_path):
    torch.manual_seed(0)
    pso = ProbedPSO(on_nonfinite="raise", seed=0)
    make_trainer([pso], tmp_path, max_epochs=1).fit(RecordingModel(), loader(n=8))
    assert [hook for _, hook, _ in pso.reads] == ["on_train_batch_end"] * 2  # one per step, at the end
