"""Parallel rendering survives a parent that has used OpenCV's thread pool (a forked child hung)."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_render_with_workers_after_opencv_threads_in_the_parent(tmp_path):
    script = textwrap.dedent(f"""
        import cv2, numpy as np
        from pepso_lightning.data.render import RenderOptions, render_dataset
        if __name__ == "__main__":
            cv2.setNumThreads(2)
            image = np.random.rand(600, 600, 3).astype(np.float32)
            cv2.warpPerspective(image, np.eye(3), (600, 600))  # starts OpenCV's worker threads here
            options = RenderOptions(12, variant="easy", size=(64, 48), seed=0)
            render_dataset({str(tmp_path / "set")!r}, options, workers=2, progress=False)
            print("rendered")
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "rendered" in run.stdout
    assert len(list((tmp_path / "set").rglob("*.png"))) + len(list((tmp_path / "set").rglob("*.jpg"))) >= 12
