"""Metric states reduce correctly across two real (gloo) processes."""

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from pepso_lightning.pose.metrics import pose_metric_collection


def _data(rank: int):
    generator = torch.Generator().manual_seed(10 + rank)
    count = 3 + 2 * rank  # unequal shares: a mean of per-rank means would be wrong
    q_pred = torch.nn.functional.normalize(torch.randn(count, 4, generator=generator), dim=1)
    q_true = torch.nn.functional.normalize(torch.randn(count, 4, generator=generator), dim=1)
    t_true = torch.rand(count, 3, generator=generator) + torch.tensor([0.0, 0.0, 5.0])
    t_pred = t_true + torch.randn(count, 3, generator=generator)
    return dict(position_pred=t_pred, position_true=t_true, quaternion_pred=q_pred, quaternion_true=q_true)


def _worker(rank: int, init_file: str, out_file: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=2)
    metrics = pose_metric_collection("val/")
    metrics.update(**_data(rank))
    values = {k: float(v) for k, v in metrics.compute().items()}
    if rank == 0:
        torch.save(values, out_file)
    dist.barrier()
    dist.destroy_process_group()


@pytest.mark.distributed
@pytest.mark.slow
def test_metrics_are_global_means_under_two_processes(tmp_path):
    out_file = str(tmp_path / "values.pt")
    mp.spawn(_worker, args=(str(tmp_path / "init"), out_file), nprocs=2, join=True)
    distributed = torch.load(out_file)
    merged = {k: torch.cat((_data(0)[k], _data(1)[k])) for k in _data(0)}
    single = pose_metric_collection("val/")
    single.update(**merged)
    for name, value in single.compute().items():
        assert distributed[name] == pytest.approx(float(value), rel=1e-6), name
