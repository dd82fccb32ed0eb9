"""A training run killed with SIGKILL at seven points and resumed each time from ``last.ckpt`` ends with
exactly the weights, optimiser state and swarm of the uninterrupted run (URSONet + SpacecraftDataModule
+ PSOSlackCallback, CPU, deterministic, in subprocesses: ``train_run.py``).

The tiny set has 20 training images, batch 4: 5 steps per epoch, 3 epochs = 15 steps. Checkpoints are
written every 3 steps and at each epoch end (after validation), both to ``last.ckpt``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).with_name("train_run.py")


def load_script():
    """train_run.py as a module (its helpers; the tests folder is not on sys.path)."""
    spec = importlib.util.spec_from_file_location("reliability_train_run", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# (kill point, global step of the last.ckpt the next run resumes from). With validation once per
# epoch, Lightning writes the epoch-end checkpoint in on_train_epoch_end, after every other callback.
KILLS = [
    ("batch_end:4", 3),  # mid-epoch 0: step 4 done, its checkpoint not written -> back to step 3
    ("epoch_end:0", 3),  # at the epoch boundary: PSO epoch end done, epoch checkpoint not yet written
    ("batch_start:5", 5),  # first batch of epoch 1 fetched, swarm moved: back to the epoch-0 end checkpoint
    ("batch_start:7", 6),  # mid-epoch 1, before the optimiser step of the 8th batch
    ("validation:10", 9),  # during epoch 1's validation, before its epoch-end checkpoint
    ("save:12", 10),  # half-way through writing last.ckpt at step 12: the epoch-1 one stays
    ("batch_end:14", 12),  # mid-epoch 2, one step before the end
]


def run(out: Path, data: Path, *args: str, expect_kill: bool = False) -> None:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(out), str(data), *args], capture_output=True, text=True, timeout=600, env=env
    )
    if expect_kill:
        assert proc.returncode == -signal.SIGKILL, f"rc={proc.returncode}\n{proc.stdout[-2000:]}{proc.stderr[-3000:]}"
    else:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]


def steps(out: Path) -> dict[int, dict]:
    """The last record of each global step (a step redone after a kill replaces the killed one)."""
    records: dict[int, dict] = {}
    for line in (out / "steps.jsonl").read_text().splitlines():
        record = json.loads(line)
        records[record["step"]] = record
    return records


@pytest.mark.slow
def test_seven_sigkills_and_resumes_end_with_the_uninterrupted_run(tmp_path, tiny_dataset):
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    run(reference, tiny_dataset)
    last = killed / "ckpt" / "last.ckpt"
    for i, (kill, resume_step) in enumerate(KILLS):
        run(killed, tiny_dataset, "--kill", kill, *(["--resume"] if i else []), expect_kill=True)
        assert not (killed / "final.pt").exists()
        checkpoint = torch.load(last, weights_only=True)  # always complete and loadable
        assert checkpoint["global_step"] == resume_step, kill
        if kill.startswith("save:"):  # the killed write left only its temp file, beside last.ckpt
            assert list(last.parent.glob(".last.ckpt.*.tmp")), sorted(p.name for p in last.parent.iterdir())
    run(killed, tiny_dataset, "--resume")
    assert not list(last.parent.glob(".*.tmp"))  # the next save removed the killed write's temp file

    # Every step trained on the same samples with the same slack as in the uninterrupted run.
    ref_steps, killed_steps = steps(reference), steps(killed)
    assert sorted(ref_steps) == list(range(15))
    assert killed_steps == ref_steps
    assert_equal_tree = load_script().assert_equal_tree
    ref, got = (torch.load(p / "final.pt", weights_only=True) for p in (reference, killed))
    assert ref["global_step"] == got["global_step"] == 15
    assert_equal_tree(ref["model"], got["model"], "model")
    assert_equal_tree(ref["optimizer"], got["optimizer"], "optimizer")
    assert_equal_tree(ref["pso"], got["pso"], "pso")
    assert ref["pso"]["swarm"]["iteration"] == 3 and torch.isfinite(ref["pso"]["swarm"]["global_best_fitness"])
