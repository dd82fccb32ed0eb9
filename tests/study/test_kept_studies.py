"""Every study kept in ``studies/`` rebuilds its report byte for byte from its kept runs: the command its
README names (``pepso study --preset P ... --report-only``), run on a copy, writes the same
``report.md`` and ``summary.json`` as are committed (the figures are left out: their bytes follow
the matplotlib version, not the runs)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]

#: (folder under studies/, the study's preset and seeds as its README's rebuild command gives them)
KEPT = (
    ("table1", ["--preset", "cpu"]),
    ("mechanism", ["--preset", "mechanism", "--seeds", *map(str, range(57))]),
    ("eq6-pilot", ["--preset", "eq6-pilot", "--seeds", *map(str, range(1000, 1008))]),
    ("eq6", ["--preset", "eq6"]),
)


@pytest.mark.slow
@pytest.mark.parametrize(("folder", "preset"), KEPT, ids=[k[0] for k in KEPT])
def test_a_kept_study_rebuilds_its_report_byte_for_byte(tmp_path, folder, preset):
    kept = ROOT / "studies" / folder
    copy = tmp_path / folder
    shutil.copytree(kept, copy, ignore=shutil.ignore_patterns("figures"))
    (copy / "report.md").unlink()  # written again, not left in place
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PEPSO_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run(
        [sys.executable, "-m", "pepso_lightning.cli", "study", *preset, "--out", str(copy), "--report-only"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (copy / "report.md").read_bytes() == (kept / "report.md").read_bytes()
    assert (copy / "summary.json").read_bytes() == (kept / "summary.json").read_bytes()
    assert not (tmp_path / "cache").exists()  # read from the runs: nothing rendered, nothing trained
