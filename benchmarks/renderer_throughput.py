"""Renderer throughput: images/s of ``render_dataset`` (PNG writing included) at 320x240.

Runs the whole ``pepso synth`` pipeline (pose sampling, drawing, background, PNG encoding and
writing, gt.csv and split files, atomic rename) for the easy and hard variants on 1 and 2 worker
processes, several trials each, and prints the median and the best. Pool start-up is included,
so larger --n gives steadier numbers. The bar from ANCHORS.md section 5 (a throwaway prototype on a
2-core CPU): easy 580/s on one process and 890/s on two, hard 200/s on two.

Timings on a machine shared with other sessions are noisy: compare runs made side by side.

    python benchmarks/renderer_throughput.py [--n-easy 800] [--n-hard 400] [--trials 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from pepso_lightning.data.render import render_dataset


def measure(variant: str, workers: int, n: int, trials: int, size: tuple[int, int]) -> list[float]:
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        for trial in range(trials):
            out = Path(tmp) / f"{variant}-{workers}-{trial}"
            start = time.perf_counter()
            render_dataset(out, n, variant=variant, size=size, seed=trial, workers=workers, progress=False)
            rates.append(n / (time.perf_counter() - start))
    return rates


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-easy", type=int, default=800)
    p.add_argument("--n-hard", type=int, default=400)
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--size", default="320x240")
    args = p.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    print(f"renderer throughput at {size[0]}x{size[1]}, PNG writing included; cpu_count={os.cpu_count()}; "
          "shared machine: numbers are noisy")
    print(f"{'variant':8s} {'workers':>7s} {'n':>5s} {'median img/s':>13s} {'best img/s':>11s}  trials")
    for variant, n in (("easy", args.n_easy), ("hard", args.n_hard)):
        for workers in (1, 2):
            rates = measure(variant, workers, n, args.trials, size)
            print(f"{variant:8s} {workers:7d} {n:5d} {statistics.median(rates):13.0f} {max(rates):11.0f}  "
                  + " ".join(f"{r:.0f}" for r in rates), flush=True)


if __name__ == "__main__":
    main()
