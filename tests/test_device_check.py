"""benchmarks/device_check.py, the one command prepared for a GPU machine: its ``--device cpu --quick``
run (every check at tiny sizes, with Hydra, jsonargparse and omegaconf made unimportable as on that
machine), and its runner (a failing check is recorded and the next one runs; the time budget skips)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).parents[1]
SCRIPT = ROOT / "benchmarks" / "device_check.py"
ABSENT_ON_THE_GPU_MACHINE = ("hydra", "jsonargparse", "omegaconf")


def load_module():
    spec = importlib.util.spec_from_file_location("device_check", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["device_check"] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def test_the_quick_cpu_run_passes_every_check_without_hydra_or_jsonargparse(tmp_path):
    out = tmp_path / "device_check.json"
    # As on the GPU machine: these packages cannot be imported (None in sys.modules makes `import` fail).
    prelude = (
        "import runpy, sys; "
        f"[sys.modules.__setitem__(name, None) for name in {ABSENT_ON_THE_GPU_MACHINE!r}]; "
        f"sys.argv = [{str(SCRIPT)!r}, '--device', 'cpu', '--quick', '--out', {str(out)!r}]; "
        f"runpy.run_path({str(SCRIPT)!r}, run_name='__main__')"
    )
    path = os.pathsep.join(filter(None, [os.environ.get("PYTHONPATH"), str(ROOT / "src")]))  # as the device runs it
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(
        [sys.executable, "-c", prelude], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(out.read_text())
    names = [name for name, *_ in load_module().CHECKS]
    assert list(report["checks"]) == names
    assert {name: r["status"] for name, r in report["checks"].items()} == dict.fromkeys(names, "ok"), report
    for name in ("fit_pso_32", "fit_pso_16_mixed", "fit_pso_bf16_mixed"):
        result = report["checks"][name]
        assert result["host_reads_in_hooks"] == [] and result["swarm_finite"]
        # The start tells the last step's score and moves the next particle; the end only keeps losses.
        assert result["dispatches_per_hook_max"]["on_train_batch_start"] <= 20
        assert result["dispatches_per_hook_max"]["on_train_batch_end"] == 0
    assert report["checks"]["checkpoint_resume"]["fields_differing_from_saved"] == []
    table = proc.stdout.splitlines()
    assert table[0].startswith("device check on cpu") and all(any(line.startswith(n) for line in table) for n in names)


def test_a_failing_check_is_recorded_and_the_next_one_runs(tmp_path, monkeypatch):
    module = load_module()

    def broken(ctx):
        raise RuntimeError("the device said no")

    def slow(ctx):
        time.sleep(5)
        return {"status": "ok"}

    monkeypatch.setattr(
        module,
        "CHECKS",
        [
            ("broken", broken, 0, 0),
            ("fine", lambda ctx: module.verdict({"value": 1}), 0, 0),
            ("found_something", lambda ctx: module.verdict({}, "a host read"), 0, 0),
            ("slow", slow, 0, 0),
            ("too_long", lambda ctx: {"status": "ok"}, 10_000, 10_000),
        ],
    )
    ctx = module.Context(device="cpu", quick=True, scratch=tmp_path, workers=0)
    names = ["broken", "fine", "found_something", "slow", "too_long"]
    report = module.run_all(ctx, names, budget=1.5, out=tmp_path / "r.json", header={"device": "cpu", "mode": "quick"})
    checks = report["checks"]
    assert checks["broken"]["status"] == "failed" and checks["broken"]["error"] == "RuntimeError: the device said no"
    assert any("test_device_check.py" in line for line in checks["broken"]["where"]) is False  # only project frames
    assert checks["fine"] == {"value": 1, "status": "ok", "seconds": checks["fine"]["seconds"]}
    assert checks["found_something"]["status"] == "failed" and checks["found_something"]["problems"] == ["a host read"]
    assert checks["slow"]["status"] == "failed" and "CheckTimeout: stopped after" in checks["slow"]["error"]
    assert checks["slow"]["seconds"] < 4
    assert checks["too_long"]["status"] == "skipped" and "time budget" in checks["too_long"]["reason"]
    assert json.loads((tmp_path / "r.json").read_text())["checks"].keys() == checks.keys()  # written as it went


def test_the_dispatch_probe_sees_a_host_read_and_counts_dispatches():
    probe = load_module().DispatchProbe()
    with probe:
        x = torch.ones(3) * 2
        float(x.sum())
    assert probe.count >= 3 and probe.host_reads and probe.host_reads[0].startswith("_local_scalar_dense")


def test_only_names_unknown_checks(tmp_path, capsys):
    with pytest.raises(SystemExit):
        load_module().main(["--device", "cpu", "--out", str(tmp_path / "x.json"), "--only", "fit_pso_32,nope"])
    assert "--only: unknown check(s) ['nope']" in capsys.readouterr().err


def test_a_check_keeps_the_frames_of_the_package_and_the_benchmarks_by_where_they_lie():
    # A checkout named pepso-lightning holds these tests under a path containing "pepso": a test of
    # the file name kept the test's own frames too (the failing-check test above then failed).
    module = load_module()
    import pepso_lightning

    package = Path(pepso_lightning.__file__).parent
    assert module._is_project_frame(str(package / "pso" / "swarm.py"))
    assert module._is_project_frame(str(SCRIPT))
    assert not module._is_project_frame("/home/someone/pepso-lightning/tests/test_device_check.py")
    assert not module._is_project_frame(str(ROOT / "tests" / "test_device_check.py"))
    assert not module._is_project_frame("/usr/lib/python3/site-packages/torch/nn/modules/module.py")


def test_the_paper_study_is_sized_from_a_measured_rate():
    # By hand: the paper preset is 5 cases x 3 seeds x 2 initialisations of 100 epochs, plus the hard
    # pretraining's 100 epochs, each of 1000 batches of 4 images. At 40 images/s one epoch (4000 images)
    # takes 100 s, a run 100 x 100 s = 2.78 h, the grid 3100 epochs x 100 s = 86.1 h.
    assert load_module().paper_study_hours(40.0) == {
        "paper_epoch_s": 100.0,
        "paper_run_hours": 2.78,
        "paper_grid_hours": 86.1,
    }
