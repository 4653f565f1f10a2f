"""Render a scene from a few views to PNGs (RGB, colourised depth, segmentation), so a person can look at it.

``python -m services.sim.snapshot --scenario challenging --out DIR`` (the launcher exposes it as
``scout sim snapshot``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from common.messages import BasePose
from services.sim.scenario import ScenarioError, load_scenario
from services.sim.world import World


def colorize_depth(depth_m: np.ndarray, *, max_m: float | None = None) -> np.ndarray:
    """Near = warm, far = cool; no return (0) = black. Returns (H, W, 3) uint8."""
    valid = depth_m > 0
    top = max_m or (float(depth_m[valid].max()) if valid.any() else 1.0)
    t = np.clip(depth_m / top, 0.0, 1.0)
    # A short blue-cyan-yellow-red ramp, reversed so that near is red.
    stops = np.array([[180, 20, 20], [250, 200, 40], [60, 200, 200], [30, 40, 150]], dtype=float)
    x = t * (len(stops) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(stops) - 2)
    f = (x - i)[..., None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    rgb[~valid] = 0
    return rgb.astype(np.uint8)


def colorize_segmentation(seg: np.ndarray) -> np.ndarray:
    """A fixed colour per object id (golden-angle hues); -1 is dark grey."""
    ids = np.unique(seg)
    out = np.full((*seg.shape, 3), 40, dtype=np.uint8)
    for oid in ids[ids >= 0]:
        h = (oid * 0.618034) % 1.0
        c = np.array([abs(h * 6 - 3) - 1, 2 - abs(h * 6 - 2), 2 - abs(h * 6 - 4)])
        out[seg == oid] = (np.clip(c, 0, 1) * 200 + 55).astype(np.uint8)
    return out


def default_views(world: World) -> dict[str, BasePose]:
    """Front (the start pose), two obliques at 45 degrees and a close-up, aimed at the first furniture piece."""
    f = world.scenario.furniture[0]
    front_yaw = f.yaw_rad
    views: dict[str, BasePose] = {"start": world.start_pose}
    for name, dist_m, side_rad in (("front", 1.6, 0.0), ("left45", 1.5, -math.pi / 4), ("right45", 1.5, math.pi / 4),
                                   ("close", 0.9, 0.0)):
        a = front_yaw + side_rad
        x, y = f.x_m + dist_m * math.cos(a), f.y_m + dist_m * math.sin(a)
        views[name] = BasePose(x_m=x, y_m=y, yaw_rad=math.atan2(f.y_m - y, f.x_m - x))
    return views


def snapshot(*, scenario: str, out_dir: Path, renderer: str = "auto", width: int | None = None,
             height: int | None = None) -> list[Path]:
    """Write ``<view>_rgb.png``, ``<view>_depth.png`` and ``<view>_seg.png`` for each default view; returns paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(scenario)
    paths: list[Path] = []
    with World.from_scenario(sc, renderer=renderer, width=width, height=height) as world:  # type: ignore[arg-type]
        for name, pose in default_views(world).items():
            r = world.render(world.camera_pose_for(pose))
            for suffix, img in (("rgb", r.rgb), ("depth", colorize_depth(r.depth)),
                                ("seg", colorize_segmentation(r.segmentation))):
                path = out_dir / f"{sc.name}_{name}_{suffix}.png"
                Image.fromarray(img).save(path)
                paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    """CLI: ``--scenario NAME_OR_PATH --out DIR [--renderer auto|egl|tiny] [--width W --height H]``."""
    ap = argparse.ArgumentParser(prog="scout sim snapshot", description="render a scene to PNGs")
    ap.add_argument("--scenario", default="challenging")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--renderer", default="auto", choices=["auto", "egl", "tiny"])
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    args = ap.parse_args(argv)
    try:
        paths = snapshot(scenario=args.scenario, out_dir=args.out, renderer=args.renderer, width=args.width,
                         height=args.height)
    except ScenarioError as exc:
        print(f"snapshot: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
