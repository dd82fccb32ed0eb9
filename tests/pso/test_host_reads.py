"""The swarm's per-step path (ask, tell) reads no tensor value on the host."""

from __future__ import annotations

import torch
from host_reads import HostReadProbe

from pepso_lightning.pso import Swarm, SwarmConfig


def test_probe_sees_an_item_call():  # the probe itself can fail
    with HostReadProbe() as probe:
        torch.ones(2)[torch.tensor(1)].item()
    assert probe.reads


def test_ask_and_tell_make_no_host_reads():
    swarm = Swarm(6, 4, SwarmConfig(lower=-1.0, upper=1.0), seed=0)
    swarm.tell(torch.rand(6))  # a finite global best exists: every branch of Eq. 7 and the mirror is live
    with HostReadProbe() as probe:
        for k in range(6):  # one particle at a time, as the callback does, by int, slice and tensor
            swarm.ask(k)
            swarm.tell(torch.rand(()), k)
            swarm.ask(slice(k, k + 1))
            swarm.tell(torch.rand(1), slice(k, k + 1))
        swarm.tell(torch.tensor([float("nan"), 0.1]), torch.tensor([0, 1]))
        swarm.ask(torch.tensor([0, 1]))
        swarm.tell(torch.rand(6))
        swarm.ask()
    assert probe.reads == []
