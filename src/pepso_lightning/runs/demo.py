"""The demo (``pepso demo``): PE-PSO against the conventional method on a fresh machine, with no data.

Renders (or reuses) a small synthetic Soyuz set, trains the conventional method and PE-PSO with the
same seed and budget, tests both, and prints a table beside a constant-guess baseline (mean training
position, mean training attitude). Writes the table, per-epoch error plots, the slack
trajectories, each method's final checkpoint and test predictions, and a gallery of test images
(best, median and worst by ESA score) into a results folder, named at the end.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pepso_lightning.runs.baseline import constant_guess
from pepso_lightning.runs.figures import figure, plot_slack
from pepso_lightning.runs.layout import (
    DEMO_ERRORS_FIGURE,
    DEMO_GALLERY_DIR,
    DEMO_GALLERY_PAGE,
    DEMO_RESULTS_FILE,
    DEMO_RESULTS_PAGE,
    DEMO_SLACK_FIGURE,
    FINAL_CHECKPOINT,
    PREDICTIONS_DIR,
    pso_history_path,
)
from pepso_lightning.runs.recipe import CpuRecipe, model_kwargs, pso_kwargs, trainer_kwargs

__all__ = ["DemoConfig", "run_demo"]


@dataclass(frozen=True)
class DemoConfig(CpuRecipe):
    """The CPU recipe (:class:`~pepso_lightning.runs.recipe.CpuRecipe`) and the demo's own options."""

    progress: bool = True


def format_table(rows: list[tuple[str, dict[str, float], float | None]]) -> str:
    """Markdown table: method, position error, orientation error, ESA score, fit time."""
    lines = [
        "| method | position error (m) | orientation error (deg) | ESA score | fit time (s) |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for name, m, seconds in rows:
        time_text = "-" if seconds is None else f"{seconds:.1f}"
        lines.append(
            f"| {name} | {m['test/position_error_m']:.3f} | {m['test/orientation_error_deg']:.2f} | "
            f"{m['test/esa_score']:.4f} | {time_text} |"
        )
    return "\n".join(lines)


def plot_epochs(results: Sequence[Any], path: Path) -> None:
    """Validation errors per epoch, one panel per error, one line per method."""
    keys = [
        ("val/position_error_m", "validation position error (m)"),
        ("val/orientation_error_deg", "validation orientation error (deg)"),
        ("val/esa_score", "validation ESA score"),
    ]
    with figure(path, ncols=len(keys), figsize=(4.2 * len(keys), 3.4)) as (_, axes):
        for ax, (key, label) in zip(axes, keys, strict=True):
            for result in results:
                points = [(r["epoch"], r[key]) for r in result.epochs if key in r]
                if points:
                    ax.plot(*zip(*points, strict=True), marker="o", ms=3, label=result.name)
            ax.set_xlabel("epoch")
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
        axes[0].legend()


GALLERY_PICKS = ("best", "median", "worst")


def gallery_picks(predictions: Sequence[Any]) -> list[tuple[str, Any]]:
    """The best, median and worst predictions by ESA score (lower is better).

    >>> from types import SimpleNamespace as P
    >>> [(k, p.esa_score) for k, p in gallery_picks([P(esa_score=s) for s in (0.3, 0.1, 0.9, 0.5, 0.2)])]
    [('best', 0.1), ('median', 0.3), ('worst', 0.9)]
    """
    ranked = sorted(predictions, key=lambda p: p.esa_score)
    return list(zip(GALLERY_PICKS, (ranked[0], ranked[(len(ranked) - 1) // 2], ranked[-1]), strict=True))


def write_gallery(
    picks: dict[str, list[tuple[str, Any]]],
    camera_matrix: Any,
    image_size: tuple[int, int],
    out_dir: Path,
    width: int = 384,
) -> Path:
    """One overlay PNG per pick in ``out_dir/gallery/`` and all of them on one page, ``gallery.png``
    (a row per method: best, median, worst)."""
    import cv2

    from pepso_lightning.data.mesh import soyuz_mesh
    from pepso_lightning.runs.predictions import render_prediction, write_png

    folder = out_dir / DEMO_GALLERY_DIR
    triangles = soyuz_mesh().triangles
    path = out_dir / DEMO_GALLERY_PAGE
    size = (4.0 * len(GALLERY_PICKS), 3.3 * len(picks))
    with figure(path, dpi=110, nrows=len(picks), ncols=len(GALLERY_PICKS), figsize=size, squeeze=False) as (_, axes):
        for row, (method, chosen) in enumerate(picks.items()):
            for col, (label, p) in enumerate(chosen):
                image = render_prediction(p, camera_matrix, image_size, triangles, None, axis_length=2.0, width=width)
                write_png(folder / f"{method}_{label}_{Path(p.image_name).stem}.png", image)
                ax = axes[row][col]
                ax.imshow(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
                ax.set_title(f"{method}, {label}: ESA {p.esa_score:.3f}", fontsize=10)
                ax.axis("off")
    return path


def predict_test_split(checkpoint: Path, datamodule: Any, out_dir: Path, progress: bool) -> list[Any]:
    """Loads ``checkpoint`` and writes its test-split predictions (``out_dir/predictions.csv``,
    ``errors.csv``); returns them."""
    import lightning.pytorch as pl

    from pepso_lightning.pose import URSONet
    from pepso_lightning.runs.predictions import PosePredictionWriter

    model = URSONet.load_from_checkpoint(checkpoint, weights=None, map_location="cpu")
    writer = PosePredictionWriter(output_dir=out_dir, verbose=False)
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=progress,
        enable_model_summary=False,
        callbacks=[writer],
    )
    trainer.predict(model, datamodule=datamodule, return_predictions=False)
    return writer.predictions


def _dataset(cfg: DemoConfig, cache_dir: Path | None) -> Path:
    from pepso_lightning.data.synthetic import synthetic_dataset

    print(
        f"[1/4] dataset: {cfg.n_images} synthetic Soyuz images ({cfg.variant}, {cfg.image_size[0]}x"
        f"{cfg.image_size[1]}, {cfg.depth_range[0]:g}-{cfg.depth_range[1]:g} m away, attitudes within "
        f"{cfg.max_angle_deg:g} deg of the nominal one)",
        flush=True,
    )
    data_dir = synthetic_dataset(
        cfg.n_images,
        cfg.variant,
        cfg.image_size,
        cfg.max_angle_deg,
        cfg.seed,
        root=cache_dir,
        progress=cfg.progress,
        depth_range=cfg.depth_range,
    )
    print(f"      in {data_dir}", flush=True)
    return data_dir


def _train_both(cfg: DemoConfig, datamodule: Callable[[], Any], out_dir: Path) -> list[Any]:
    """The conventional method, then PE-PSO, same seed and budget; their RunResults."""
    from pepso_lightning import PSOSlackCallback
    from pepso_lightning.pose import URSONet
    from pepso_lightning.runs.experiment import fit_and_test

    methods = [
        ("conventional", "the conventional method", []),
        ("pe-pso", f"PE-PSO (w = {cfg.omega:g}, w_damp = {cfg.omega_damp:g})", [PSOSlackCallback(**pso_kwargs(cfg))]),
    ]
    runs = []
    for step, (name, label, callbacks) in enumerate(methods, start=2):
        print(f"[{step}/4] training {label}: {cfg.backbone}, {cfg.max_epochs} epochs, seed {cfg.seed}", flush=True)
        result = fit_and_test(
            lambda: URSONet(**model_kwargs(cfg)),
            datamodule(),
            out_dir=out_dir / name,
            seed=cfg.seed,
            callbacks=callbacks,
            trainer_kwargs=trainer_kwargs(cfg, cfg.progress),
            name=name,
            checkpoint_name=FINAL_CHECKPOINT,
        )
        runs.append(result)
        print(
            f"      test: position {result.test['test/position_error_m']:.3f} m, orientation "
            f"{result.test['test/orientation_error_deg']:.2f} deg, fit {result.fit_time_s:.0f} s",
            flush=True,
        )
    return runs


def _summary(
    cfg: DemoConfig,
    data_dir: Path,
    baseline: dict[str, float],
    runs: list[Any],
    picks: dict[str, list[tuple[str, Any]]],
    start: float,
) -> dict[str, Any]:
    def gallery(name: str) -> dict[str, Any]:
        return {
            label: {
                "image": p.image_name,
                "esa_score": p.esa_score,
                "position_error_m": p.position_error_m,
                "orientation_error_deg": p.orientation_error_deg,
            }
            for label, p in picks[name]
        }

    return {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
        "dataset": str(data_dir),
        "constant_guess": baseline,
        "runs": {
            r.name: {
                "test": r.test,
                "fit_time_s": r.fit_time_s,
                "gallery": gallery(r.name),
                "checkpoint": str(Path(r.out_dir) / FINAL_CHECKPOINT),
            }
            for r in runs
        },
        "wall_time_s": time.perf_counter() - start,
    }


def _results_page(table: str, summary: dict[str, Any]) -> str:
    gallery_rows = "\n".join(
        f"| {name} | " + " | ".join(f"{g['image']} ({g['esa_score']:.3f})" for g in run["gallery"].values()) + " |"
        for name, run in summary["runs"].items()
    )
    return (
        f"# pepso demo\n\n{table}\n\nDataset: `{summary['dataset']}`. Total wall time "
        f"{summary['wall_time_s']:.0f} s.\n\n"
        f"Each method's final checkpoint is `<method>/{FINAL_CHECKPOINT}`, its test predictions "
        f"`<method>/{PREDICTIONS_DIR}/predictions.csv` (URSO columns) and `errors.csv`.\n\n"
        f"`{DEMO_GALLERY_PAGE}` (one PNG each in `{DEMO_GALLERY_DIR}/`): test images by ESA score (image, score), "
        "the true pose in cyan, the predicted one in orange.\n\n"
        "| method | best | median | worst |\n| --- | --- | --- | --- |\n" + gallery_rows + "\n"
    )


def run_demo(cfg: DemoConfig, out_dir: Path, cache_dir: Path | None = None) -> dict[str, Any]:
    """Runs the whole demo; returns the table's numbers. Writes into ``out_dir``."""
    from pepso_lightning.data import SpacecraftDataModule
    from pepso_lightning.files import write_json_atomic, write_text_atomic

    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    data_dir = _dataset(cfg, cache_dir)

    def datamodule() -> SpacecraftDataModule:
        return SpacecraftDataModule(data_dir, image_size=cfg.image_size, batch_size=cfg.batch_size, seed=cfg.seed)

    baseline_dm = datamodule()
    baseline = constant_guess(baseline_dm)
    runs = _train_both(cfg, datamodule, out_dir)
    print("[4/4] table, figures, test predictions and gallery", flush=True)
    picks = {}
    for r in runs:
        predictions = predict_test_split(
            Path(r.out_dir) / FINAL_CHECKPOINT, baseline_dm, Path(r.out_dir) / PREDICTIONS_DIR, cfg.progress
        )
        picks[r.name] = gallery_picks(predictions)
    test_set = baseline_dm.dataset("test")
    write_gallery(picks, test_set.camera_matrix, test_set.image_size, out_dir)
    rows: list[tuple[str, dict[str, float], float | None]] = [("constant guess", baseline, None)]
    rows += [(r.name, r.test, r.fit_time_s) for r in runs]
    table = format_table(rows)
    plot_epochs(runs, out_dir / DEMO_ERRORS_FIGURE)
    history = pso_history_path(out_dir / "pe-pso")
    if history.is_file():
        plot_slack(history, out_dir / DEMO_SLACK_FIGURE)
    summary = _summary(cfg, data_dir, baseline, runs, picks, start)
    write_json_atomic(out_dir / DEMO_RESULTS_FILE, summary)
    write_text_atomic(out_dir / DEMO_RESULTS_PAGE, _results_page(table, summary))
    print()
    print(table)
    print(
        f"\nwall time {summary['wall_time_s']:.0f} s; results, plots, checkpoints (<method>/{FINAL_CHECKPOINT}), "
        f"test predictions and {DEMO_GALLERY_PAGE} in {out_dir.resolve()}"
    )
    return summary
