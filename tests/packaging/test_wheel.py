"""The wheel, installed into a fresh environment, runs the README's commands from an empty folder
(no checkout: the configs must come from the package)."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
TINY_FIT = ["--data.synthetic_n=24", "--data.synthetic_size=[64,48]", "--model.image_size=[64,48]"]
TINY_SWEEP = ["data.synthetic_n=24", "data.synthetic_size=[64,48]", "model.image_size=[64,48]"]


def running_site_packages() -> list[str]:
    """The site-packages folders the running interpreter imports from (a virtual environment's, the
    base interpreter's where the environment includes them, the user's), not the checkout's src/."""
    return [p for p in sys.path if p and Path(p).name in ("site-packages", "dist-packages") and Path(p).is_dir()]


def environment_with_these_packages(venv: Path) -> Path:
    """A fresh virtual environment whose packages (torch, Lightning, ...) are the running
    environment's, through a .pth file naming its site-packages; its python.

    Not ``venv --system-site-packages``: that reaches the base interpreter's packages, which are not
    this environment's when the tests run from a virtual environment (then ``lightning`` is missing).
    A .pth file's folders come after the environment's own site-packages, so the wheel installed into
    it is what imports; the .pth files inside those folders (e.g. the checkout's editable install)
    are not run.
    """
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.strip()
    (Path(purelib) / "running_environment.pth").write_text("".join(f"{p}\n" for p in running_site_packages()))
    return python


@pytest.mark.slow
def test_wheel_runs_the_readme_commands_from_an_empty_folder(tmp_path):
    dist = tmp_path / "dist"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(dist), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = dist.glob("pepso_lightning-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for packaged in (
        "pepso_lightning/configs/soyuz.yaml",
        "pepso_lightning/configs/soyuz_cpu.yaml",
        "pepso_lightning/configs/soyuz_keypoints_cpu.yaml",
        "pepso_lightning/configs/hydra/config.yaml",
        "pepso_lightning/configs/hydra/experiment/optuna_omega.yaml",
    ):
        assert packaged in names, packaged
    venv = tmp_path / "venv"
    python = environment_with_these_packages(venv)
    install = subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {
        **os.environ,
        "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}",
        "PEPSO_CACHE": str(tmp_path / "cache"),
        "PYTHONPATH": "",
    }

    def run(*command: str) -> str:
        proc = subprocess.run(list(command), cwd=empty, env=env, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, f"{command}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
        return proc.stdout + proc.stderr

    where = run(str(python), "-c", "import pepso_lightning, lightning; print(pepso_lightning.__file__)")
    assert str(venv) in where  # the wheel, not the checkout; Lightning from the running environment
    assert (venv / "bin" / "lightning").is_file()  # the wheel's console scripts, run by the venv's python
    assert "usage: pepso <command>" in run("pepso", "--help")
    assert "backbone: resnet18_half" in run("pepso", "config", "soyuz_cpu")
    # No network here: the paper config's COCO weights would be downloaded, so start from random ones.
    run("lightning", "fit", "-c", "soyuz", "--trainer.fast_dev_run=true", "--model.weights=null", *TINY_FIT)
    run(
        "pepso",
        "fit",
        "-c",
        "soyuz_cpu",
        "--trainer.max_epochs=1",
        "--trainer.limit_train_batches=2",
        "--trainer.limit_val_batches=1",
        "--trainer.enable_progress_bar=false",
        *TINY_FIT,
    )
    ckpt = empty / "lightning_logs" / "version_0" / "checkpoints" / "last.ckpt"  # the README's path
    out = run(
        "pepso",
        "predict",
        "-c",
        "soyuz_cpu",
        f"--ckpt_path={ckpt}",
        "--predictions.overlays=1",
        "--trainer.enable_progress_bar=false",
        *TINY_FIT,
    )
    assert "predictions.csv" in out
    run("pepso", "sweep", "trainer.fast_dev_run=true", *TINY_SWEEP)
    run(
        "pepso",
        "demo",
        "--n",
        "40",
        "--size",
        "64x48",
        "--epochs",
        "1",
        "--limit-train-batches",
        "2",
        "--out",
        "demo",
        "--no-progress",
    )
    assert (empty / "demo" / "gallery.png").is_file()
    run("pepso", "export", str(empty / "demo" / "pe-pso" / "final.ckpt"), "--out", "model.onnx")
    assert (empty / "model.onnx").is_file()
    run("pepso", "study", "--preset", "tiny", "--out", "study", "--print-commands")
