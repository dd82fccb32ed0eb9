"""One command for a GPU machine: correctness on the device and the issue's figures, one JSON, one table.

Runs with the machine's own PyTorch and Lightning (no install; nothing here or in what it imports
needs Hydra or jsonargparse), from the repository root:

    PYTHONPATH=src python benchmarks/device_check.py --out $OUT/device_check.json      # GPU, <= 8 min on an H100
    PYTHONPATH=src python benchmarks/device_check.py --device cpu --quick --out dc.json # smoke run (default suite)

Checks, in order; each is isolated (a failing one is recorded with its error and the next runs), the
JSON is rewritten after each (a kill keeps what finished), and one that would not fit in what is
left of ``--budget`` seconds is skipped and says so:

* ``environment``: versions, the device, which optional packages are importable;
* ``fit_pso_32``, ``fit_pso_16_mixed``, ``fit_pso_bf16_mixed``: a short fit of the demo's URSONet
  with ``PSOSlackCallback`` on fixed batches and the paper's Eq. 5 fitness, with
  ``torch.cuda.set_sync_debug_mode("error")`` around its two per-batch hooks (a synchronisation
  fails the check, naming the line); on the CPU, a dispatch-level probe of host reads stands in.
  Also: the hooks' dispatch counts, and a finite swarm and loss at the end;
* ``fit_random_slack``: the same with ``RandomSlackCallback``;
* ``checkpoint_resume``: a checkpoint written on the device, resumed on the device: the swarm the
  callback restores equals the one saved, its generator restored (not reseeded);
* ``hook_share``: the hooks' time as a share of a training step of the paper's model (ResNet-50
  URSONet, batch 4, 640x480), with CUDA events (GPU time) and the host clock (goal <= 0.3%);
* ``paper_setup``: ``gpu_paper_setup.py``'s measurement (16-mixed, channels-last, loader workers,
  the decoded cache): images/s and the ratio to the paper's 6.76 images/s (goal >= 30x);
* ``pipeline_efficiency``: ``pipeline_efficiency.py``'s measurement, Lightning + data + PSO +
  logging over the bare step (goal >= 0.95);
* ``predict_onnx``: ``trainer.predict`` on the device from the checkpoint of ``checkpoint_resume``,
  then the ONNX export (``pepso_lightning.runs.export.export_onnx``, checked in onnxruntime
  against torch; it needs onnx and onnxscript, and runs on the CPU).

The exit status is 1 when a check failed, 0 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import platform
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, str(Path(__file__).resolve().parent))  # gpu_paper_setup, pipeline_efficiency

#: aten calls that make the host wait for a tensor's value (on a GPU, a synchronisation).
HOST_READS = frozenset({"_local_scalar_dense", "nonzero", "masked_select", "is_nonzero"})
EQ5 = ("loss", "loss_position", "loss_orientation")
HOOKS = ("on_train_batch_start", "on_train_batch_end")
PAPER_IMAGES_PER_S = 400_000 / 59_131.978  # Table 2, case 1 of Kamsing et al. (RTX 4070)
SHARE_GOAL_PERCENT = 0.3
#: A URSONet that trains in a fraction of a second per step on 64x48 images (the --quick model).
TINY_MODEL: dict[str, Any] = dict(
    backbone="mobilenet_v3_small", image_size=(64, 48), num_bins=6, head_width=32, bottleneck_width=8
)


@dataclass
class Context:
    """What the checks share: the device, the sizes of this mode, a scratch folder and results."""

    device: str
    quick: bool
    scratch: Path
    workers: int
    shared: dict[str, Any] = field(default_factory=dict)

    @property
    def accelerator(self) -> str:
        return "gpu" if self.device == "cuda" else "cpu"

    @property
    def fit_model(self) -> dict[str, Any]:
        """The demo's URSONet (its recipe's model settings), or the tiny one with --quick."""
        if self.quick:
            return {**TINY_MODEL, "lr": 0.01, "log_train_metrics": False}
        from pepso_lightning.runs.recipe import CpuRecipe, model_kwargs

        return model_kwargs(CpuRecipe.load())

    @property
    def fit_sizes(self) -> dict[str, int]:
        return (
            {"batch_size": 4, "batches": 3, "epochs": 2} if self.quick else {"batch_size": 8, "batches": 8, "epochs": 3}
        )


# ---------------------------------------------------------------------- probes
class DispatchProbe(TorchDispatchMode):
    """Counts the aten calls made while active and records those that read a value on the host."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0
        self.host_reads: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        name = func.overloadpacket.__name__
        if name in HOST_READS:
            self.host_reads.append(f"{name} at {_project_line()}")
        return func(*args, **(kwargs or {}))


def _project_line() -> str:
    ours = [f for f in traceback.extract_stack() if "pepso_lightning" in f.filename]
    return f"{ours[-1].filename}:{ours[-1].lineno} {ours[-1].line}" if ours else "?"


class HookProbe:
    """Mixed into a slack callback: each per-batch hook runs under the sync-debug mode "error" (CUDA)
    and a :class:`DispatchProbe`, timed on the host and, on CUDA, with events around it."""

    def _setup_probe(self) -> None:
        self.dispatches: dict[str, list[int]] = {hook: [] for hook in HOOKS}
        self.host_reads: list[str] = []
        self.host_seconds: dict[str, list[float]] = {hook: [] for hook in HOOKS}
        self.events: list[tuple[Any, Any]] = []

    def _probed(self, hook: Callable[..., None], pl_module: Any, *args: Any) -> None:
        cuda = pl_module.device.type == "cuda"
        probe = DispatchProbe()
        before = after = None
        if cuda:
            before, after = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            before.record()
            torch.cuda.set_sync_debug_mode("error")
        start = time.perf_counter()
        try:
            with probe:
                hook(*args)
        finally:
            if cuda:
                torch.cuda.set_sync_debug_mode("default")
        self.host_seconds[hook.__name__].append(time.perf_counter() - start)
        if after is not None:
            after.record()
            self.events.append((before, after))
        self.dispatches[hook.__name__].append(probe.count)
        self.host_reads += [f"{hook.__name__}: {read}" for read in probe.host_reads]

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._probed(super().on_train_batch_start, pl_module, trainer, pl_module, batch, batch_idx)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._probed(super().on_train_batch_end, pl_module, trainer, pl_module, outputs, batch, batch_idx)


def probed(cls: type) -> type:
    """``cls`` (a slack callback) with :class:`HookProbe` around its per-batch hooks."""

    class Probed(HookProbe, cls):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._setup_probe()

    Probed.__name__ = cls.__name__  # the callback's state key keeps the class name
    Probed.__qualname__ = cls.__qualname__
    return Probed


def probe_summary(callback: Any) -> dict[str, Any]:
    return {
        "host_reads_in_hooks": callback.host_reads,
        "dispatches_per_hook_max": {hook: max(v) if v else None for hook, v in callback.dispatches.items()},
        "hook_host_ms_median": {hook: _median_ms(v) for hook, v in callback.host_seconds.items()},
    }


def _median_ms(seconds: list[float]) -> float | None:
    return round(1e3 * sorted(seconds)[len(seconds) // 2], 4) if seconds else None


# ---------------------------------------------------------------------- data and fits
def dataset(ctx: Context, n_train: int, size: tuple[int, int]) -> Path:
    """A synthetic easy set (rendered once per size in the scratch folder) with >= n_train training images."""
    from pepso_lightning.data.synthetic import synthetic_dataset

    n = max(12, -(-n_train * 10 // 8) + 4)
    return synthetic_dataset(n, "easy", size, 30.0, 0, root=ctx.scratch / "data", progress=False)


def datamodule(ctx: Context, model_kwargs: dict[str, Any], batch_size: int, batches: int, workers: int = 0) -> Any:
    from pepso_lightning.data import SpacecraftDataModule

    size = tuple(model_kwargs["image_size"])
    root = dataset(ctx, batch_size * batches, size)
    return SpacecraftDataModule(
        root, image_size=size, batch_size=batch_size, train_batches="fixed", seed=0, num_workers=workers
    )


def short_fit(ctx: Context, callbacks: list[Any], precision: str = "32", **trainer_args: Any) -> tuple[Any, Any]:
    """The fit of the fit checks: the demo's model (or the tiny one) on fixed batches; returns (trainer, model)."""
    import lightning.pytorch as pl

    from pepso_lightning.pose import URSONet

    sizes = ctx.fit_sizes
    pl.seed_everything(0, verbose=False)
    model = URSONet(**ctx.fit_model)
    dm = datamodule(ctx, ctx.fit_model, sizes["batch_size"], sizes["batches"])
    ckpt_path = trainer_args.pop("ckpt_path", None)
    settings: dict[str, Any] = dict(
        accelerator=ctx.accelerator, devices=1, max_epochs=sizes["epochs"], limit_train_batches=sizes["batches"],
        limit_val_batches=0, num_sanity_val_steps=0, precision=precision, logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, default_root_dir=str(ctx.scratch / "fits"),
    )  # fmt: skip
    settings.update(trainer_args)
    trainer = pl.Trainer(callbacks=callbacks, **settings)
    trainer.fit(model, datamodule=dm, ckpt_path=ckpt_path)
    return trainer, model


def swarm_summary(pso: Any) -> dict[str, Any]:
    swarm = pso.swarm
    state = (swarm.position, swarm.velocity, swarm.best_position, swarm.global_best_position)
    finite = all(bool(torch.isfinite(t).all()) for t in state)
    return {
        "swarm": f"{swarm.num_particles} particles x {swarm.dim} on {swarm.device}",
        "swarm_finite": finite,
        "global_best_fitness": float(swarm.global_best_fitness),
        "epochs_done": swarm.iteration,
    }


def verdict(result: dict[str, Any], *problems: str) -> dict[str, Any]:
    """``status`` "ok", or "failed" with the problems found (a check that ran but found something)."""
    found = [p for p in problems if p]
    result["status"] = "failed" if found else "ok"
    if found:
        result["problems"] = found
    return result


# ---------------------------------------------------------------------- checks
def check_environment(ctx: Context) -> dict[str, Any]:
    import lightning

    optional = ("torchvision", "torchmetrics", "cv2", "onnx", "onnxscript", "onnxruntime", "hydra", "jsonargparse")
    result: dict[str, Any] = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "lightning": lightning.__version__,
        "cuda_available": torch.cuda.is_available(),
        "importable": {name: importlib.util.find_spec(name) is not None for name in optional},
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    if ctx.device == "cuda":
        props = torch.cuda.get_device_properties(0)
        result.update(
            device_name=props.name,
            memory_gib=round(props.total_memory / 2**30, 1),
            capability=f"{props.major}.{props.minor}",
            cuda=torch.version.cuda,
            cudnn=torch.backends.cudnn.version(),
            bf16_supported=torch.cuda.is_bf16_supported(),
        )
    return verdict(result)


PSO_DISPATCH_GOALS = {"on_train_batch_start": 20, "on_train_batch_end": 0}


def _fit_pso(ctx: Context, precision: str) -> dict[str, Any]:
    from pepso_lightning import PSOSlackCallback

    pso = probed(PSOSlackCallback)(omega=0.3, omega_damp=0.5, fitness_keys=EQ5, seed=0, history_file=None)
    trainer, _ = short_fit(ctx, [pso], precision=precision)
    result = {"precision": precision, **swarm_summary(pso), **probe_summary(pso)}
    loss = trainer.callback_metrics.get("train/loss")
    result["train_loss"] = None if loss is None else float(loss)
    # The batch start tells the previous step's score (<= 10 dispatches) and moves this batch's
    # particle (<= 10); the batch end only keeps the step's losses.
    over = [
        f"{hook} made {n} dispatches (goal <= {PSO_DISPATCH_GOALS[hook]})"
        for hook, n in result["dispatches_per_hook_max"].items()
        if n is not None and n > PSO_DISPATCH_GOALS[hook]
    ]
    return verdict(
        result,
        "host reads (synchronisations) inside the hooks" if result["host_reads_in_hooks"] else "",
        "" if result["swarm_finite"] else "a non-finite swarm",
        *over,
    )


def check_fit_pso_32(ctx: Context) -> dict[str, Any]:
    return _fit_pso(ctx, "32")


def check_fit_pso_16_mixed(ctx: Context) -> dict[str, Any]:
    return _fit_pso(ctx, "16-mixed")


def check_fit_pso_bf16_mixed(ctx: Context) -> dict[str, Any]:
    return _fit_pso(ctx, "bf16-mixed")


def check_fit_random_slack(ctx: Context) -> dict[str, Any]:
    from pepso_lightning import RandomSlackCallback

    callback = probed(RandomSlackCallback)(seed=0)
    short_fit(ctx, [callback])
    result = probe_summary(callback)
    return verdict(result, "host reads (synchronisations) inside the hooks" if result["host_reads_in_hooks"] else "")


def check_checkpoint_resume(ctx: Context) -> dict[str, Any]:
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import ModelCheckpoint

    from pepso_lightning import PSOSlackCallback

    class Snapshot(pl.Callback):
        """Placed after the PSO callback: the swarm it restored, as it is when training starts."""

        def __init__(self, pso: PSOSlackCallback) -> None:
            self.pso, self.state, self.device = pso, None, ""

        def on_train_start(self, trainer, pl_module):
            self.state, self.device = self.pso.swarm.state_dict(), str(self.pso.swarm.device)

    folder = ctx.scratch / "checkpoint"
    pso = PSOSlackCallback(fitness_keys=EQ5, seed=0, history_file=None)
    ckpt = ModelCheckpoint(dirpath=folder, save_last=True, save_top_k=0)
    short_fit(ctx, [pso, ckpt], enable_checkpointing=True)
    path = folder / "last.ckpt"
    saved = torch.load(path, map_location="cpu", weights_only=True)["callbacks"][pso.state_key]["swarm"]
    pso_resumed = PSOSlackCallback(fitness_keys=EQ5, seed=0, history_file=None)
    snapshot = Snapshot(pso_resumed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        short_fit(ctx, [pso_resumed, snapshot], max_epochs=ctx.fit_sizes["epochs"] + 1, ckpt_path=str(path))
    restored = snapshot.state
    assert restored is not None
    differing = [k for k, v in saved.items() if isinstance(v, torch.Tensor) and not torch.equal(v, restored[k])]
    reseeded = [str(w.message) for w in caught if "reseeded" in str(w.message)]
    ctx.shared["checkpoint"] = path
    result = {
        "checkpoint": str(path),
        "restored_on": snapshot.device,
        "fields_differing_from_saved": differing,
        "generator_reseeded": reseeded,
        "epochs_after_resume": pso_resumed.swarm.iteration,
    }
    return verdict(
        result,
        f"restored swarm differs from the saved one in {differing}" if differing else "",
        "the generator was reseeded instead of restored" if reseeded else "",
        "" if result["restored_on"].startswith(ctx.device) else f"the swarm was restored on {result['restored_on']}",
    )


def check_predict_onnx(ctx: Context) -> dict[str, Any]:
    import lightning.pytorch as pl

    from pepso_lightning.pose import URSONet

    path = ctx.shared.get("checkpoint")
    if path is None:
        return {"status": "skipped", "reason": "no checkpoint: checkpoint_resume did not finish"}
    model = URSONet.load_from_checkpoint(path, weights=None)
    sizes = ctx.fit_sizes
    dm = datamodule(ctx, ctx.fit_model, sizes["batch_size"], sizes["batches"])
    trainer = pl.Trainer(
        accelerator=ctx.accelerator, devices=1, logger=False, enable_progress_bar=False, limit_predict_batches=2
    )
    outputs: list[Any] = list(trainer.predict(model, datamodule=dm) or [])
    position = torch.cat([o["position"] for o in outputs])
    quaternion = torch.cat([o["quaternion"] for o in outputs])
    result: dict[str, Any] = {
        "predicted": int(position.shape[0]),
        "predictions_finite": bool(torch.isfinite(position).all() and torch.isfinite(quaternion).all()),
        "unit_quaternions": bool(torch.allclose(quaternion.norm(dim=1), torch.ones(len(quaternion)), atol=1e-4)),
    }
    if ctx.quick and not ctx.shared.get("onnx_in_quick"):
        result["onnx"] = "skipped with --quick (the export is tested in tests/export; --onnx runs it here)"
    else:
        result["onnx"] = onnx_export(path, ctx.scratch / "model.onnx")
    onnx_error = result["onnx"].get("error") if isinstance(result["onnx"], dict) else None
    return verdict(
        result,
        "" if result["predictions_finite"] else "non-finite predictions",
        "" if result["unit_quaternions"] else "predicted quaternions are not unit",
        f"ONNX export: {onnx_error}" if onnx_error else "",
    )


def onnx_export(checkpoint: Path, out: Path) -> dict[str, Any]:
    """``export_onnx`` of the checkpoint, checked in onnxruntime; its error, if any, kept beside the predictions."""
    from pepso_lightning.runs.export import export_onnx

    try:
        report = export_onnx(checkpoint, out, verify=True)
    except Exception as error:  # noqa: BLE001 - e.g. onnx or onnxscript missing on the machine
        return {"error": f"{type(error).__name__}: {error}"[:500]}
    return {k: report[k] for k in ("opset", "max_abs_diff", "max_angle_deg") if k in report}


def check_hook_share(ctx: Context) -> dict[str, Any]:
    import lightning.pytorch as pl

    from pepso_lightning import PSOSlackCallback
    from pepso_lightning.pose import URSONet

    kwargs = (
        {**TINY_MODEL, "log_train_metrics": False} if ctx.quick else {"backbone": "resnet50", "image_size": (640, 480)}
    )
    steps, skip = (6, 2) if ctx.quick else (40, 8)
    marks: list[tuple[float, Any]] = []

    class Marks(pl.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            event = None
            if pl_module.device.type == "cuda":
                event = torch.cuda.Event(enable_timing=True)
                event.record()
            marks.append((time.perf_counter(), event))

    pso = probed(PSOSlackCallback)(fitness_keys=EQ5, seed=0, history_file=None)
    pl.seed_everything(0, verbose=False)
    trainer = pl.Trainer(
        accelerator=ctx.accelerator, devices=1, max_epochs=1, limit_train_batches=steps, limit_val_batches=0,
        num_sanity_val_steps=0, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, callbacks=[Marks(), pso],
    )  # fmt: skip
    workers = 0 if ctx.quick else ctx.workers  # the step is the model's, not the PNG decoder's
    trainer.fit(URSONet(**kwargs), datamodule=datamodule(ctx, kwargs, 4, steps, workers))
    if ctx.device == "cuda":
        torch.cuda.synchronize()
    host_step = [b[0] - a[0] for a, b in zip(marks[skip:], marks[skip + 1 :], strict=False)]
    host_hooks = [s + e for s, e in zip(*(pso.host_seconds[h][skip:-1] for h in HOOKS), strict=False)]
    result: dict[str, Any] = {
        "model": f"{kwargs['backbone']} {kwargs['image_size'][0]}x{kwargs['image_size'][1]} batch 4",
        "steps_timed": len(host_step),
        "num_workers": workers,
        "host_step_ms": _median_ms(host_step),
        "host_hooks_ms": _median_ms(host_hooks),
    }
    result["host_share_percent"] = round(100 * result["host_hooks_ms"] / result["host_step_ms"], 4)
    if ctx.device == "cuda":
        gpu_step = [a[1].elapsed_time(b[1]) / 1e3 for a, b in zip(marks[skip:], marks[skip + 1 :], strict=False)]
        pairs = pso.events[2 * skip : -2]
        gpu_hooks = [pairs[i][0].elapsed_time(pairs[i][1]) + pairs[i + 1][0].elapsed_time(pairs[i + 1][1])
                     for i in range(0, len(pairs) - 1, 2)]  # fmt: skip
        result.update(gpu_step_ms=_median_ms(gpu_step), gpu_hooks_ms=_median_ms([g / 1e3 for g in gpu_hooks]))
        result["gpu_share_percent"] = round(100 * result["gpu_hooks_ms"] / result["gpu_step_ms"], 4)
    over = [k for k in ("host_share_percent", "gpu_share_percent") if result.get(k, 0) > SHARE_GOAL_PERCENT]
    return verdict(
        result, f"{', '.join(over)} above the goal of {SHARE_GOAL_PERCENT}%" if over and not ctx.quick else ""
    )


def check_paper_setup(ctx: Context) -> dict[str, Any]:
    from gpu_paper_setup import measure_paper_setup

    settings: dict[str, Any]
    if ctx.quick:
        settings = dict(steps=2, epochs=1, backbone="mobilenet_v3_small", size=(64, 48), precision="32")
        settings.update(channels_last=False, model_kwargs={k: TINY_MODEL[k] for k in ("num_bins", "head_width")})
    else:
        settings = dict(steps=100, epochs=2, backbone="resnet50", size=(640, 480), precision="16-mixed",
                        channels_last=True)  # fmt: skip
    workers = 0 if ctx.quick else ctx.workers
    result = measure_paper_setup(device=ctx.device, batch_size=4, cache="memory", num_workers=workers,
                                 cache_dir=str(ctx.scratch / "data"), **settings)  # fmt: skip
    result = {
        "settings": {**settings, "batch_size": 4, "cache": "memory", "num_workers": workers},
        "images_per_s_per_epoch": [round(r, 2) for r in result["per_epoch"]],
        "images_per_s": round(result["steady"], 2),
        "bare_images_per_s": round(result["bare"], 2),
        "efficiency": round(result["efficiency"], 4),
        "ratio_to_paper": round(result["ratio_to_paper"], 2),
        **paper_study_hours(result["steady"]),
    }
    return verdict(result)


def paper_study_hours(images_per_s: float, batch_size: int = 4) -> dict[str, float]:
    """What ``pepso study --preset paper`` would take at ``images_per_s`` (batches of ``batch_size``, the
    paper's 4): one epoch of a grid run in seconds, one grid run and the grid with its hard pretraining
    in hours (the K-fold study aside), from the preset's own sizes."""
    from pepso_lightning.study.presets import get_preset

    paper = get_preset("paper")
    assert paper.limit_train_batches is not None  # the paper preset fixes its batches per epoch
    epoch_s = paper.limit_train_batches * batch_size / images_per_s
    return {
        "paper_epoch_s": round(epoch_s, 1),
        "paper_run_hours": round(epoch_s * paper.epochs / 3600, 2),
        "paper_grid_hours": round(paper.grid_training_batches() * batch_size / images_per_s / 3600, 1),
    }


def check_pipeline_efficiency(ctx: Context) -> dict[str, Any]:
    from pipeline_efficiency import dataset_for, demo_model_kwargs, measure_efficiency

    kwargs = {**TINY_MODEL} if ctx.quick else demo_model_kwargs()
    steps, rounds, batch = (3, 1, 4) if ctx.quick else (40, 2, 8)
    root = dataset_for(steps * batch, tuple(kwargs["image_size"]), str(ctx.scratch / "data"))
    result = measure_efficiency(kwargs, root, batch_size=batch, steps=steps, rounds=rounds, device=ctx.device)
    return verdict(
        {
            "model": f"{kwargs['backbone']} {kwargs['image_size'][0]}x{kwargs['image_size'][1]} batch {batch}",
            "steps": steps,
            "rounds": rounds,
            "bare_images_per_s": [round(v, 2) for v in result["bare"]],
            "warm_images_per_s": [round(v, 2) for v in result["warm"]],
            "efficiency": round(result["efficiency"], 4),
        }
    )


#: (name, check, about how many seconds it takes on an H100, with --quick on a CPU)
CHECKS: list[tuple[str, Callable[[Context], dict[str, Any]], int, int]] = [
    ("environment", check_environment, 1, 1),
    ("fit_pso_32", check_fit_pso_32, 40, 5),
    ("fit_pso_16_mixed", check_fit_pso_16_mixed, 25, 5),
    ("fit_pso_bf16_mixed", check_fit_pso_bf16_mixed, 25, 5),
    ("fit_random_slack", check_fit_random_slack, 25, 5),
    ("checkpoint_resume", check_checkpoint_resume, 45, 8),
    ("hook_share", check_hook_share, 40, 4),
    ("paper_setup", check_paper_setup, 90, 5),
    ("pipeline_efficiency", check_pipeline_efficiency, 60, 5),
    ("predict_onnx", check_predict_onnx, 60, 3),  # last: the export runs on the CPU and takes the longest
]


# ---------------------------------------------------------------------- running and reporting
class CheckTimeout(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raises CheckTimeout in the main thread after ``seconds`` (where signals exist)."""
    import signal

    if not hasattr(signal, "setitimer"):
        yield
        return

    def expire(signum: int, frame: Any) -> None:
        raise CheckTimeout(f"stopped after {seconds:.0f} s, the rest of the time budget")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 0.001))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _is_project_frame(filename: str) -> bool:
    """A traceback frame of the package or of this benchmarks folder, by where the file lies (a name
    test would also keep every frame of a checkout whose path contains "pepso")."""
    import pepso_lightning

    path = Path(filename).resolve()
    roots = (Path(pepso_lightning.__file__).resolve().parent, Path(__file__).resolve().parent)
    return any(path.is_relative_to(root) for root in roots)


def run_check(ctx: Context, fn: Callable[[Context], dict[str, Any]], seconds_left: float) -> dict[str, Any]:
    start = time.monotonic()
    try:
        with time_limit(seconds_left):
            result = fn(ctx)
    except Exception as error:  # noqa: BLE001 - one failing check is recorded, the next one runs
        frames = traceback.extract_tb(error.__traceback__)
        ours = [f"{f.filename}:{f.lineno} {f.line}" for f in frames if _is_project_frame(f.filename)]
        result = {"status": "failed", "error": f"{type(error).__name__}: {error}"[:2000], "where": ours[-4:]}
    finally:
        if ctx.device == "cuda":
            torch.cuda.set_sync_debug_mode("default")
            torch.cuda.empty_cache()
    result["seconds"] = round(time.monotonic() - start, 1)
    return result


def run_all(ctx: Context, names: list[str], budget: float, out: Path, header: dict[str, Any]) -> dict[str, Any]:
    report: dict[str, Any] = {**header, "budget_s": budget, "checks": {}}
    start = time.monotonic()
    for name, fn, gpu_estimate, quick_estimate in CHECKS:
        if name not in names:
            continue
        left = budget - (time.monotonic() - start)
        estimate = quick_estimate if ctx.quick else gpu_estimate
        if left < estimate:
            result: dict[str, Any] = {
                "status": "skipped",
                "reason": f"time budget: {left:.0f} s left, needs ~{estimate} s",
            }
        else:
            print(f"[device_check] {name} ...", file=sys.stderr, flush=True)
            result = run_check(ctx, fn, left)
        report["checks"][name] = result
        report["total_s"] = round(time.monotonic() - start, 1)
        write_json(out, report)
    return report


def write_json(path: Path, report: dict[str, Any]) -> None:
    from pepso_lightning.files import write_text_atomic

    write_text_atomic(path, json.dumps(report, indent=2, default=str) + "\n")


def headline(name: str, result: dict[str, Any]) -> str:
    """The figure of a check for the table."""
    if result.get("status") == "skipped":
        return result.get("reason", "")
    if result.get("status") == "failed" and "error" in result:
        return result["error"].splitlines()[0][:110]
    figures = {
        "environment": lambda r: f"torch {r['torch']}, lightning {r['lightning']}, {r.get('device_name', 'cpu')}",
        "hook_share": lambda r: (
            f"hooks {r['host_share_percent']}% of a step (host)"
            + (f", {r['gpu_share_percent']}% (GPU)" if "gpu_share_percent" in r else "")
        ),
        "paper_setup": lambda r: f"{r['images_per_s']} img/s = {r['ratio_to_paper']}x the paper's 6.76",
        "pipeline_efficiency": lambda r: f"efficiency {r['efficiency']}",
        "checkpoint_resume": lambda r: f"restored on {r['restored_on']}, differing {r['fields_differing_from_saved']}",
        "predict_onnx": lambda r: f"{r['predicted']} predicted; onnx {r['onnx']}",
    }
    if name in figures:
        text = figures[name](result)
    else:
        reads = len(result.get("host_reads_in_hooks", []))
        text = f"dispatches {result.get('dispatches_per_hook_max')}, host reads {reads}"
    problems = result.get("problems")
    return (text + (f"; PROBLEMS: {problems}" if problems else ""))[:160]


def print_table(report: dict[str, Any]) -> None:
    print(
        f"device check on {report['device']} ({report['mode']}), {report.get('total_s', 0)} s of {report['budget_s']} s"
    )
    print(f"{'check':<22}{'status':<9}{'seconds':>8}  result")
    for name, result in report["checks"].items():
        print(f"{name:<22}{result['status']:<9}{result.get('seconds', 0):>8}  {headline(name, result)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="the JSON file to write")
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run of every check (seconds)")
    parser.add_argument("--budget", type=float, default=450.0, help="seconds for all checks (default 450)")
    parser.add_argument("--only", default=None, help="comma-separated check names (default: all)")
    parser.add_argument("--onnx", action="store_true", help="with --quick, run the ONNX export too")
    parser.add_argument("--workers", type=int, default=min(4, os.cpu_count() or 1), help="loader workers (paper_setup)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: 1 with --quick)")
    args = parser.parse_args(argv)
    names = [name for name, *_ in CHECKS]
    chosen = names if args.only is None else [n.strip() for n in args.only.split(",")]
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        parser.error(f"--only: unknown check(s) {unknown}; expected some of {names}")
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is visible (use --device cpu --quick for a smoke run)")
    torch.set_num_threads(args.threads or (1 if args.quick else torch.get_num_threads()))
    device_name = torch.cuda.get_device_name(0) if args.device == "cuda" else f"cpu ({platform.processor() or 'cpu'})"
    header = {"command": sys.argv, "device": device_name, "mode": "quick" if args.quick else "full",
              "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="device_check_") as scratch:
        ctx = Context(device=args.device, quick=args.quick, scratch=Path(scratch), workers=args.workers)
        ctx.shared["onnx_in_quick"] = args.onnx
        report = run_all(ctx, chosen, args.budget, args.out, header)
    print_table(report)
    return 1 if any(r["status"] == "failed" for r in report["checks"].values()) else 0


if __name__ == "__main__":
    sys.exit(main())
