"""`pepso demo --model keypoints|both`: the keypoint family beside URSONet in one table."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pepso_lightning import PSOSlackCallback, cli
from pepso_lightning.pose import KeypointPoseNet, URSONet
from pepso_lightning.runs.demo import DemoConfig, format_table, gallery_picks
from pepso_lightning.runs.demo_methods import demo_methods


def test_the_methods_of_each_model_choice():
    recipe = DemoConfig.load(image_size=(64, 48), backbone="mobilenet_v3_small")
    names = {m: [d.name for d in demo_methods(recipe, m)] for m in ("ursonet", "keypoints", "both")}
    assert names == {
        "ursonet": ["conventional", "pe-pso"],
        "keypoints": ["keypoints", "keypoints-pe-pso"],
        "both": ["conventional", "pe-pso", "keypoints", "keypoints-pe-pso"],
    }
    conventional, pso, keypoints, keypoints_pso = demo_methods(recipe, "both")
    assert isinstance(conventional.make_model(0), URSONet) and not conventional.callbacks()
    model = keypoints.make_model(12)
    assert isinstance(model, KeypointPoseNet) and model.hparams.num_keypoints == 12 and keypoints.keypoints
    assert model.hparams.slack_mode == URSONet().hparams.slack_mode  # the same coupling as the recipe's URSONet
    # soyuz_keypoints_cpu.yaml's PnP: 3 px, then 8 px for the frames left unposed (docs/pnp_fallback/)
    assert (model.hparams.pnp_reprojection_px, model.hparams.pnp_fallback_reprojection_px) == (3.0, 8.0)
    (callback,) = keypoints_pso.callbacks()
    assert isinstance(callback, PSOSlackCallback) and callback.fitness_keys == ("loss",)  # no Eq. 5 terms
    assert pso.callbacks()[0].fitness_keys == ("loss", "loss_position", "loss_orientation")
    with pytest.raises(ValueError, match=r"model must be one of \('ursonet', 'keypoints'.*\), got 'pointnet'"):
        demo_methods(recipe, "pointnet")


def test_the_table_says_how_many_images_a_keypoint_model_posed():
    m = {"test/position_error_m": 1.0, "test/orientation_error_deg": 2.0, "test/esa_score": 0.5}
    table = format_table([("constant guess", m, None), ("keypoints", {**m, "test/pose_found_rate": 0.875}, 3.0)])
    assert "| method | position error (m) | orientation error (deg) | ESA score | images with a pose |" in table
    assert "| constant guess | 1.000 | 2.00 | 0.5000 | all | - |" in table
    assert "| keypoints | 1.000 | 2.00 | 0.5000 | 88% | 3.0 |" in table


def test_gallery_picks_leave_out_the_images_without_a_pose():
    from types import SimpleNamespace as P

    predictions = [P(esa_score=float("nan"), pose_found=False), P(esa_score=0.4, pose_found=True)]
    predictions += [P(esa_score=0.2, pose_found=True)]
    assert [p.esa_score for _, p in gallery_picks(predictions)] == [0.2, 0.2, 0.4]
    assert gallery_picks([P(esa_score=float("nan"), pose_found=False)]) == []


@pytest.mark.slow
def test_demo_with_keypoints_runs_end_to_end_at_toy_size(tmp_path, capsys):
    out = tmp_path / "demo"
    arguments = ["demo", "--model", "keypoints", "--n", "40", "--size", "64x48", "--epochs", "2"]
    arguments += [
        "--limit-train-batches",
        "3",
        "--out",
        str(out),
        "--cache-dir",
        str(tmp_path / "cache"),
        "--no-progress",
    ]
    assert cli.main(arguments) == 0
    printed = capsys.readouterr().out
    for row in ("| constant guess |", "| keypoints |", "| keypoints-pe-pso |", "images with a pose"):
        assert row in printed
    results = json.loads((out / "results.json").read_text())
    assert set(results["runs"]) == {"keypoints", "keypoints-pe-pso"}
    for name in ("keypoints", "keypoints-pe-pso"):
        model = KeypointPoseNet.load_from_checkpoint(out / name / "final.ckpt", weights=None, map_location="cpu")
        assert model.hparams.image_size == (64, 48) and not model.keypoints_3d.isnan().any()
        rows = list(csv.DictReader((out / name / "predictions" / "keypoints.csv").open()))
        assert rows and {r["pose_found"] for r in rows} <= {"0", "1"}
        assert 0 <= results["runs"][name]["test"]["test/pose_found_rate"] <= 1
    assert (out / "slack_trajectories.png").stat().st_size > 0


@pytest.mark.slow
def test_the_fallback_check_tests_each_keypoint_checkpoint_without_and_with_the_fallback(tmp_path, capsys):
    out = tmp_path / "seeds"
    arguments = ["demo", "--model", "both", "--n", "40", "--size", "64x48", "--epochs", "1", "--seeds", "0"]
    arguments += ["--limit-train-batches", "2", "--out", str(out), "--cache-dir", str(tmp_path / "cache")]
    assert cli.main([*arguments, "--no-progress"]) == 0
    capsys.readouterr()
    tool = Path(__file__).parents[2] / "tools" / "pnp_fallback_check.py"
    env = {**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())}  # the demo's thread count here
    printed = subprocess.run(
        [sys.executable, str(tool), str(out), "--fallback", "8"], capture_output=True, text=True, check=True, env=env
    ).stdout
    rows = [line.split(" | ") for line in printed.splitlines()[2:]]
    # URSONet's rows are skipped; each keypoint method: 3 domains, without and with the fallback
    assert [(r[1], r[3]) for r in rows[::3]] == [(m, f) for m in KeypointPoseNet.demo_rows for f in ("off", "8 px")]
    assert [r[2] for r in rows] == ["test", "test_lightbox_like", "test_sunlamp_like"] * 4
    demo = json.loads((out / "seed0" / "results.json").read_text())["runs"]
    for row in rows:
        if row[2] == "test" and row[3] == "8 px":  # the demo's own setting: its own numbers, to the digit
            assert float(row[4]) == round(demo[row[1]]["test"]["test/pose_found_rate"], 4)
            if row[6] != "nan":
                assert float(row[6]) == round(demo[row[1]]["test"]["test/esa_score"], 4)
    failed = subprocess.run([sys.executable, str(tool), str(tmp_path / "cache")], capture_output=True, text=True)
    assert failed.returncode != 0 and f"{tmp_path / 'cache'}: no seed<N>/results.json" in failed.stderr
