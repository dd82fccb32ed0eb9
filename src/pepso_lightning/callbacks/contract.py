"""The batch contract shared by the slack-producing callbacks (PE-PSO and its random-slack control).

A callback writes one float32 slack value per sample into a dict batch under a key; the model
reads it there. A model may declare the key it reads, as an attribute ``slack_key`` (``None``: it
reads no slack) or as ``hparams["slack_key"]``; :func:`check_slack_contract` holds a callback's
key against that declaration so that a mismatch cannot turn the method off silently.
"""

from __future__ import annotations

from collections.abc import Mapping, MutableMapping
from typing import Any

import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor

_UNDECLARED = object()


def declared_slack_key(model: Any) -> Any:
    """The key ``model`` says it reads (a str, or None for no slack), or ``_UNDECLARED``."""
    declared = getattr(model, "slack_key", _UNDECLARED)
    if declared is _UNDECLARED:
        hparams = getattr(model, "hparams", {})
        if isinstance(hparams, Mapping) and "slack_key" in hparams:
            declared = hparams["slack_key"]
    return declared


def check_slack_contract(model: Any, slack_key: str, owner: str) -> None:
    """Raises when ``model`` reads its slack under another key; warns when it reads none."""
    declared = declared_slack_key(model)
    if declared is _UNDECLARED:
        return  # the model declares nothing: nothing to check
    name = type(model).__name__
    if declared is None:
        rank_zero_warn(
            f"{owner}: {name} declares that it reads no slack (slack_key None, e.g. URSONet with "
            f"slack_mode='none'); the slack batch[{slack_key!r}] has no effect on training."
        )
    elif declared != slack_key:
        raise ValueError(
            f"{owner} writes the slack to batch[{slack_key!r}] but {name} reads batch[{declared!r}]; the "
            f"slack would be silently ignored. Pass {owner}(slack_key={declared!r}) or give the model "
            f"slack_key={slack_key!r}."
        )


def require_dict_batch(batch: Any, slack_key: str, owner: str) -> MutableMapping[str, Any]:
    if not isinstance(batch, MutableMapping):
        raise TypeError(
            f"{owner} writes the slack into the batch, so training batches must be dicts (mutable "
            f"mappings); got {type(batch).__name__}. Return dicts from your Dataset (or collate_fn), e.g. "
            f"{{'image': x, 'target': y}}, and read batch[{slack_key!r}] in training_step."
        )
    return batch


def batch_size(batch: Mapping[str, Any]) -> int | None:
    """The leading size of the batch's first tensor with a dimension."""
    for value in batch.values():
        if isinstance(value, Tensor) and value.dim() > 0:
            return int(value.shape[0])
    return None


def write_slack(batch: MutableMapping[str, Any], slack: Tensor, slack_key: str, fallback: torch.device) -> None:
    """``batch[slack_key] = slack`` as float32 on the device of the batch's first tensor.

    float32 whatever the batch's dtype: bfloat16 would round values in +-20 to steps of 0.125; a
    model that needs another dtype casts it.
    """
    like = next((v for v in batch.values() if isinstance(v, Tensor)), None)
    batch[slack_key] = slack.to(device=like.device if like is not None else fallback, dtype=torch.float32, copy=True)
