"""The batch contract between the callback and the model: the key, the dtype, where files go."""

from __future__ import annotations

import pytest
import torch
from lightning.pytorch.loggers import CSVLogger
from toys import DictData, RecordingModel, loader, make_trainer

from pepso_lightning import PSOSlackCallback


class Declares(RecordingModel):
    def __init__(self, key):
        super().__init__()
        self.slack_key = key


class DeclaresInHparams(RecordingModel):
    def __init__(self, slack_key: str = "slack"):
        super().__init__()
        self.save_hyperparameters()


@pytest.mark.parametrize("model", [Declares("slack"), DeclaresInHparams("slack")], ids=["attribute", "hparams"])
def test_a_model_reading_another_key_is_refused_naming_both(model, tmp_path):
    with pytest.raises(ValueError, match=r"writes the slack to batch\['pso_slack'\] but .* reads batch\['slack'\]"):
        make_trainer([PSOSlackCallback()], tmp_path, max_epochs=1).fit(model, loader(n=8))
    assert model.step_losses == []  # refused before the first step


def test_a_model_declaring_the_same_key_trains(tmp_path):
    model = Declares("pso_slack")
    make_trainer([PSOSlackCallback()], tmp_path, max_epochs=1).fit(model, loader(n=8))
    assert len(model.seen_slack) == 2


def test_a_model_that_reads_no_slack_is_warned_about(tmp_path):
    class Ignores(Declares):
        def training_step(self, batch, batch_idx):
            batch.setdefault("pso_slack", torch.zeros(len(batch["x"])))
            return super().training_step(batch, batch_idx)

    with pytest.warns(UserWarning, match="reads no slack .* has no effect"):
        make_trainer([PSOSlackCallback()], tmp_path, max_epochs=1).fit(Ignores(None), loader(n=8))


def test_ursonet_declares_its_key_and_none_without_slack():
    from pepso_lightning.pose import URSONet

    assert URSONet(backbone="resnet18_half", image_size=(64, 48), slack_key="s").slack_key == "s"
    assert URSONet(backbone="resnet18_half", image_size=(64, 48), slack_mode="none").slack_key is None


def test_slack_stays_float32_and_exact_beside_a_bfloat16_batch(tmp_path):
    class Bf16Data(DictData):
        def __getitem__(self, i):
            item = super().__getitem__(i)
            return {"x": item["x"].bfloat16(), "y": item["y"]}

    class Model(RecordingModel):
        def training_step(self, batch, batch_idx):
            batch["x"] = batch["x"].float()
            return super().training_step(batch, batch_idx)

    pso = PSOSlackCallback(seed=0)
    model = Model()
    make_trainer([pso], tmp_path, max_epochs=1).fit(model, loader(dataset=Bf16Data(8)))
    for _, k, slack in model.seen_slack:
        assert slack.dtype == torch.float32
        assert torch.equal(slack, pso.history()["positions"][0][k])  # bf16 would round 13.3 to 13.25


def test_history_goes_beside_the_logs_and_nowhere_without_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    make_trainer([PSOSlackCallback()], tmp_path / "plain", max_epochs=1).fit(RecordingModel(), loader(n=8))
    make_trainer(
        [PSOSlackCallback()], tmp_path / "check", fast_dev_run=True, logger=CSVLogger(tmp_path / "check", name="logs")
    ).fit(RecordingModel(), loader(n=8))
    assert list(tmp_path.rglob("pso_history.pt")) == []  # no logger, or a check run: nothing written
    make_trainer(
        [PSOSlackCallback()], tmp_path / "logged", max_epochs=1, logger=CSVLogger(tmp_path / "logged", name="logs")
    ).fit(RecordingModel(), loader(n=8))
    assert list(tmp_path.rglob("pso_history.pt")) == [tmp_path / "logged" / "logs" / "version_0" / "pso_history.pt"]
