"""The snapshot CLI writes RGB, depth and segmentation PNGs for each view."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from services.sim.snapshot import colorize_depth, main


def test_snapshot_cli_writes_pngs(tmp_path: Path) -> None:
    assert main(["--scenario", "simple", "--out", str(tmp_path), "--renderer", "tiny", "--width", "160",
                 "--height", "120"]) == 0
    files = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(files) == 15 and "simple_front_rgb.png" in files and "simple_front_seg.png" in files
    img = np.asarray(Image.open(tmp_path / "simple_front_rgb.png"))
    assert img.shape == (120, 160, 3) and img.std() > 10


def test_snapshot_bad_scene_exit_code(tmp_path: Path) -> None:
    assert main(["--scenario", "nope", "--out", str(tmp_path)]) == 2


def test_colorize_depth_marks_no_return_black() -> None:
    out = colorize_depth(np.array([[0.0, 1.0, 2.0]], dtype=np.float32))
    assert out[0, 0].tolist() == [0, 0, 0]
    assert out[0, 1].tolist() != out[0, 2].tolist()
