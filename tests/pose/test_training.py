"""Behaviour: a short training run on the generated blob data lowers both pose errors."""

import lightning.pytorch as pl
import pytest
import torch
from torch.utils.data import DataLoader

from pepso_lightning.pose import URSONet, orientation_error_deg, position_error


def _errors(model: URSONet, data) -> tuple[float, float]:
    was_training = model.training
    model.eval()
    batch = next(iter(DataLoader(data, batch_size=len(data))))
    pose = model.predict_pose(batch["image"])
    model.train(was_training)
    return (
        float(position_error(pose["position"], batch["position"]).mean()),
        float(orientation_error_deg(pose["quaternion"], batch["quaternion"]).mean()),
    )


def _fit(blob_dataset_factory, callbacks=(), slack_mode="input", steps=40):
    pl.seed_everything(0, verbose=False)
    data = blob_dataset_factory(64, seed=0)
    model = URSONet(
        backbone="resnet18_half", image_size=(64, 48), num_bins=10, head_width=256, lr=0.01, slack_mode=slack_mode
    )
    before = _errors(model, data)
    seen_slack = []

    class Spy(pl.Callback):
        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
            seen_slack.append(batch.get("pso_slack"))

    trainer = pl.Trainer(
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        deterministic=True,
        callbacks=[*callbacks, Spy()],
    )
    loader = DataLoader(data, batch_size=16, shuffle=True, generator=torch.Generator().manual_seed(0))
    trainer.fit(model, loader)
    return before, _errors(model, data), seen_slack, model


def test_training_without_pso_lowers_position_and_orientation_errors(blob_dataset_factory):
    (pos0, ori0), (pos1, ori1), seen, _ = _fit(blob_dataset_factory)
    assert all(s is None for s in seen)  # conventional method: no slack anywhere
    assert pos1 < 0.5 * pos0, (pos0, pos1)
    assert ori1 < 0.75 * ori0, (ori0, ori1)


def test_training_is_deterministic(blob_dataset_factory):
    a = _fit(blob_dataset_factory, steps=6)[1]
    b = _fit(blob_dataset_factory, steps=6)[1]
    assert a == b


@pytest.mark.parametrize("slack_mode", ["input", "loss_weight"])
def test_training_with_pso_slack_callback(blob_dataset_factory, slack_mode):
    from pepso_lightning.callbacks.pso_slack import PSOSlackCallback

    callback = PSOSlackCallback(
        omega=0.3, omega_damp=0.5, fitness_keys=("loss", "loss_position", "loss_orientation"), seed=0, history_file=None
    )
    (pos0, ori0), (pos1, ori1), seen, model = _fit(blob_dataset_factory, [callback], slack_mode)
    assert all(isinstance(s, torch.Tensor) and s.shape == (16,) and s.dtype == torch.float32 for s in seen)
    assert all((s.abs() <= 20.0).all() for s in seen)
    assert len({tuple(s.tolist()) for s in seen}) > 1  # the swarm moved
    assert pos1 < 0.5 * pos0, (pos0, pos1)
    assert ori1 < 0.75 * ori0, (ori0, ori1)
