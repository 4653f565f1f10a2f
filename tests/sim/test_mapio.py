"""ROS map_server PGM + YAML round trip and reading."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from common.messages import OccupancyMap
from services.sim.mapio import MapError, load_ros_map, save_ros_map


def test_round_trip(tmp_path: Path) -> None:
    g = np.zeros((3, 4), dtype=np.int8)
    g[0, 0] = 100  # lowest y row, first column
    g[2, 3] = -1
    m = OccupancyMap(resolution_m=0.05, origin_x_m=-1.0, origin_y_m=-2.0, grid=g)
    save_ros_map(m, tmp_path / "room.yaml")
    meta = yaml.safe_load((tmp_path / "room.yaml").read_text())
    assert meta["image"] == "room.pgm" and meta["origin"] == [-1.0, -2.0, 0.0]
    raw = (tmp_path / "room.pgm").read_bytes()
    pixels = np.frombuffer(raw[-12:], dtype=np.uint8).reshape(3, 4)
    assert pixels[2, 0] == 0 and pixels[0, 3] == 205 and pixels[1, 1] == 254  # image row 0 = top of the map
    back = load_ros_map(tmp_path / "room.yaml")
    assert np.array_equal(back.grid, g)
    assert (back.resolution_m, back.origin_x_m, back.origin_y_m) == (0.05, -1.0, -2.0)


def test_ascii_pgm_and_thresholds(tmp_path: Path) -> None:
    # P2 with 255 (free), 0 (occupied) and 128 (p = 0.498: between the thresholds -> unknown).
    (tmp_path / "m.pgm").write_text("P2\n# c\n3 1\n255\n255 0 128\n")
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    assert load_ros_map(tmp_path / "m.yaml").grid.tolist() == [[0, 100, -1]]


@pytest.mark.parametrize(("text", "needle"), [("image: x.pgm\norigin: [0, 0, 0]\n", "resolution: missing"),
                                             ("image: x.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "not found"),
                                             ("[1, 2", "not valid YAML")])
def test_bad_map_files(tmp_path: Path, text: str, needle: str) -> None:
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(MapError, match=needle):
        load_ros_map(tmp_path / "bad.yaml")
