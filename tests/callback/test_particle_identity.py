"""Batches that carry an identity (`batch["pso_particle"]`) get the particle of that number."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import DataLoader
from toys import DictData, RecordingModel, ShuffledFixedBatches, make_trainer

from pepso_lightning import PSOSlackCallback
from pepso_lightning.pso import Swarm
from pepso_lightning.seeds import derive_seed

BATCH = 4


def fixed_batches(n: int) -> ShuffledFixedBatches:
    """Batch j is always samples [4j, 4j+4); the order of the batches is reshuffled every pass."""
    return ShuffledFixedBatches([list(range(j * BATCH, (j + 1) * BATCH)) for j in range(n // BATCH)])


class WithIdentity(DictData):
    def __getitem__(self, i):
        return {**super().__getitem__(i), "pso_particle": i // BATCH}  # collated into a CPU tensor [B]


def int_identity(samples):
    batch = torch.utils.data.default_collate(samples)
    batch["pso_particle"] = int(batch["pso_particle"][0])  # a Python int: no host read at all
    return batch


class Recording(RecordingModel):
    def training_step(self, batch, batch_idx):
        ident = batch["pso_particle"]
        self.identities = getattr(self, "identities", []) + [int(ident if isinstance(ident, int) else ident[0])]
        return super().training_step(batch, batch_idx)


def fit(tmp_path, collate=None, **pso):
    torch.manual_seed(0)
    model = Recording()
    callback = PSOSlackCallback(seed=5, **pso)
    data = DataLoader(WithIdentity(24), batch_sampler=fixed_batches(24), collate_fn=collate)
    make_trainer([callback], tmp_path, max_epochs=3).fit(model, data)
    return model, callback


@pytest.mark.parametrize("collate", [None, int_identity], ids=["tensor identity", "int identity"])
def test_each_batch_gets_the_particle_of_its_identity(tmp_path, collate):
    model, pso = fit(tmp_path, collate)
    steps = [(e, k, ident) for (e, k, _), ident in zip(model.seen_slack, model.identities, strict=True)]
    assert any(k != ident for _, k, ident in steps)  # the order was shuffled: batch index != identity
    history = pso.history()
    initial = Swarm(6, BATCH, pso.config, seed=derive_seed(5, "swarm")).position
    for (epoch, _, ident), (_, _, slack), (_, _, loss) in zip(steps, model.seen_slack, model.step_losses, strict=True):
        if epoch == 0:
            assert torch.equal(slack, initial[ident])  # epoch 0: each particle at its start
        assert torch.equal(slack, history["positions"][epoch][ident])  # the slack is that particle's position
        assert history["fitness"][epoch][ident].item() == pytest.approx(loss, rel=1e-6)  # and it was scored


def test_particle_key_none_uses_the_batch_index(tmp_path):
    model, pso = fit(tmp_path, particle_key=None)
    history = pso.history()
    for epoch, k, slack in model.seen_slack:
        assert torch.equal(slack, history["positions"][epoch][k])


@pytest.mark.parametrize(
    ("value", "error", "message"),
    [
        (torch.tensor([0, 0, 1, 1]), ValueError, r"names several particles \[0, 1\]"),
        (7, IndexError, r"= 7 is not a particle of a swarm of 6"),
        (torch.tensor([0.0] * BATCH), TypeError, "must be a Python int or a CPU integer tensor"),
        ("2", TypeError, "must be a Python int"),
    ],
)
def test_bad_identities_are_named(tmp_path, value, error, message):
    def collate(samples):
        batch = torch.utils.data.default_collate(samples)
        batch["pso_particle"] = value
        return batch

    with pytest.raises(error, match=r"batch 0: batch\['pso_particle'\]" + ".*" + message):
        fit(tmp_path, collate)
