"""The callback's per-batch hooks inside a real fit: no tensor value read on the host, at most 10
dispatches for a move and 10 for a score (the goal of the swarm's rounds: one draw per epoch, fused
operations on rows), all of them in ``on_train_batch_start`` (the score of a step is told there, before
the next move), and the swarm seen from outside with every finished step's score."""

from __future__ import annotations

import pytest
import torch
from host_reads import DispatchCount, HostReadProbe
from lightning.pytorch.callbacks import Callback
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


class CountedPSO(PSOSlackCallback):
    """The real callback, counting the aten dispatches of each call of its two per-batch hooks."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.counts: dict[str, list[int]] = {"on_train_batch_start": [], "on_train_batch_end": []}
        self.ops: dict[str, list[str]] = {}

    def _counted(self, hook, *args):
        with DispatchCount() as count:
            hook(*args)
        self.counts[hook.__name__].append(len(count.ops))
        self.ops[hook.__name__] = count.ops

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._counted(super().on_train_batch_start, trainer, pl_module, batch, batch_idx)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._counted(super().on_train_batch_end, trainer, pl_module, outputs, batch, batch_idx)


DISPATCH_GOAL = 10  # for each of the two parts of a step: the move and the score


@pytest.mark.parametrize(
    ("fitness_keys", "accumulate"),
    [
        (("loss", "loss_a", "loss_b"), 1),  # three terms as Eq. 5, one of them per-sample (a mean more)
        (("loss", "loss_a"), 2),  # the loss scaled back by the accumulation
    ],
)
def test_a_step_makes_at_most_10_dispatches_to_move_and_10_to_score_all_at_the_batch_start(
    tmp_path, fitness_keys, accumulate
):
    torch.manual_seed(0)
    # Bounds that the particles hit: the clip and the mirror run; three epochs: particles move.
    pso = CountedPSO(fitness_keys=fitness_keys, lower=-0.5, upper=0.5, seed=0, history_file=None)
    make_trainer([pso], tmp_path, max_epochs=3, accumulate_grad_batches=accumulate).fit(RecordingModel(), loader(n=24))
    starts, ends = pso.counts["on_train_batch_start"], pso.counts["on_train_batch_end"]
    assert len(starts) == len(ends) == 6 * 3
    assert ends == [0] * 18  # the end of a step keeps its losses and does no tensor work
    first_of_epoch = starts[0::6]  # nothing to score yet: the epoch's end scored the previous epoch's last step
    later = [n for i, n in enumerate(starts) if i % 6]
    assert 5 <= min(first_of_epoch) and max(first_of_epoch) <= DISPATCH_GOAL, (first_of_epoch, pso.ops)
    assert min(later) > max(first_of_epoch), (later, pso.ops)  # the probe sees the score's work too
    assert max(later) <= 2 * DISPATCH_GOAL, (later, pso.ops)


class SeenAfterEachStep(Callback):
    """Another callback, after PSOSlackCallback: what the swarm says at the end of every step."""

    def __init__(self, pso: PSOSlackCallback) -> None:
        self.pso = pso
        self.fitness: list[float] = []
        self.saved_fitness: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        # A checkpoint written now (ModelCheckpoint(every_n_train_steps=...) saves in this hook) first.
        self.saved_fitness.append(float(self.pso.state_dict()["swarm"]["round_fitness"][batch_idx]))
        swarm = self.pso.swarm
        assert swarm is not None
        self.fitness.append(float(swarm.round_fitness[batch_idx]))


def test_the_swarm_and_its_state_after_a_step_hold_that_steps_score(tmp_path):
    torch.manual_seed(0)
    pso = PSOSlackCallback(seed=0, history_file=None)
    seen = SeenAfterEachStep(pso)
    model = RecordingModel(extra_outputs=False)
    make_trainer([pso, seen], tmp_path, max_epochs=2).fit(model, loader(n=24))
    losses = [loss for _, _, loss in model.step_losses]
    assert seen.saved_fitness == pytest.approx(losses, rel=1e-6)
    assert seen.fitness == pytest.approx(losses, rel=1e-6)
