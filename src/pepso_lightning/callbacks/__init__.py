"""Slack-writing Lightning callbacks: PE-PSO (:class:`PSOSlackCallback`), its random-slack control
(:class:`RandomSlackCallback`) and its control matched to the swarm (:class:`ShuffledSwarmSlackCallback`),
with the batch contract they share (:mod:`.contract`).
They know nothing of spacecraft: they write one slack value per sample into a dict batch and read
the step's losses back."""

from pepso_lightning.callbacks.pso_slack import PSOSlackCallback
from pepso_lightning.callbacks.random_slack import RandomSlackCallback
from pepso_lightning.callbacks.shuffled_swarm import ShuffledSwarmSlackCallback

__all__ = ["PSOSlackCallback", "RandomSlackCallback", "ShuffledSwarmSlackCallback"]
