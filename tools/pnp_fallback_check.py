"""The demo's keypoint checkpoints tested with and without the PnP fallback threshold, side by side.

    python tools/pnp_fallback_check.py runs/demo-seeds --fallback 8

``RESULTS`` is what ``pepso demo --model keypoints --seeds ...`` (or ``--model both``) wrote
(``seed<N>/results.json`` and each keypoint method's ``final.ckpt``; other families' rows are skipped).
The fallback acts in PnP only, after training, so the two rows of a method are the same weights on the
same test images: they differ in that one setting. For each seed, method and test domain it prints the
share of images posed, the share of posed images more than 90 deg off and the ESA score (over the posed
images), without and with the fallback.

Run it with the torch thread count the demo ran with (the demo takes torch's default, 2 on a 2-core
machine): the heatmaps' last bits follow the thread count, and on a borderline frame they decide
RANSAC's inliers. On the demo's seed 0 (2026-12-25) the keypoint model's test ESA with the fallback
was 0.3600 with 2 threads, as the demo printed, and 0.3465 with OMP_NUM_THREADS=1 (the same test
loss; RANSAC posed some borderline frames otherwise).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

DOMAINS = ("test", "test_lightbox_like", "test_sunlamp_like")


def test_metrics(checkpoint: Path, datamodule: Any, fallback_px: float | None) -> dict[str, float]:
    """``checkpoint`` tested on ``datamodule``'s test splits with ``pnp_fallback_reprojection_px=fallback_px``."""
    import lightning.pytorch as pl

    from pepso_lightning.pose import KeypointPoseNet

    model = KeypointPoseNet.load_from_checkpoint(
        checkpoint, weights=None, map_location="cpu", pnp_fallback_reprojection_px=fallback_px
    )
    from pepso_lightning.runs.experiment import _test  # the demo's own test: the split and each domain

    trainer = pl.Trainer(
        accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    return _test(trainer, model, datamodule)


def main() -> None:
    from pepso_lightning.pose import KeypointPoseNet
    from pepso_lightning.runs.demo import _datamodules
    from pepso_lightning.runs.recipe import DemoConfig

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="the folder pepso demo --seeds wrote (seed<N>/ inside)")
    parser.add_argument("--fallback", type=float, default=8.0, help="the fallback threshold in px (default: 8)")
    args = parser.parse_args()
    seeds = sorted(args.results.glob("seed*/results.json"))
    if not seeds:
        raise SystemExit(f"{args.results}: no seed<N>/results.json; expected the folder of pepso demo --seeds")
    print("| seed | method | domain | fallback | posed | > 90 deg off | ESA score | test loss |")
    print("| ---: | --- | --- | --- | ---: | ---: | ---: | ---: |")
    for path in seeds:
        summary = json.loads(path.read_text())
        recorded: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in summary["config"].items()}
        cfg = DemoConfig(**recorded)
        datamodule = _datamodules(cfg, Path(summary["dataset"]))(True)
        for method, run in summary["runs"].items():
            if method not in KeypointPoseNet.demo_rows:  # --model both: URSONet's rows have no PnP
                continue
            checkpoint = Path(run["checkpoint"])
            for fallback in (None, args.fallback):
                m = test_metrics(checkpoint, datamodule, fallback)
                label = "off" if fallback is None else f"{fallback:g} px"
                for domain in DOMAINS:
                    print(
                        f"| {cfg.seed} | {method} | {domain} | {label} | {m[f'{domain}/pose_found_rate']:.4f} | "
                        f"{m[f'{domain}/orientation_flip_rate']:.4f} | {m[f'{domain}/esa_score']:.4f} | "
                        f"{m[f'{domain}/loss']:.6g} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
