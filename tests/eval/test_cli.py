"""The `scout` command's own entry points, as the README lists them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from common.testing import REPO_ROOT


def _scout(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "scout", *args], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=timeout_s)


def test_sim_snapshot_writes_pngs(tmp_path: Path) -> None:
    out = tmp_path / "snap"
    proc = _scout("sim", "snapshot", "--scenario", "simple", "--out", str(out), "--renderer", "tiny",
                  "--width", "160", "--height", "120")
    assert proc.returncode == 0, proc.stderr
    names = {p.name for p in out.glob("*.png")}
    assert {"simple_front_rgb.png", "simple_front_depth.png", "simple_front_seg.png"} <= names


def test_sim_without_a_tool_and_a_bad_scenario_exit_2(tmp_path: Path) -> None:
    assert _scout("sim").returncode == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("room: {width_m: -1}\n")
    proc = _scout("run", "--scenario", str(bad), "--port", "0", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert str(bad) in proc.stderr  # the message names the file
